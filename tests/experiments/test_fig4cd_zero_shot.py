"""experiments/fig4cd_zero_shot.py and `mpjax pi eval --data` / `pi train
--match-motion`: a smoke run whose briefly trained PI beats the constant start on the
same windows, and one-line exits for bad input (no velocities, another place-cell
layout, windows longer than the data)."""

import importlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def robot_motion(robots: int, frames: int, seed: int = 0, dt: float = 0.1):
    """A quadruped-like stream: ~0.45 m/s forward, small lateral sway, smooth yaw
    rate; positions integrated by the constraint's midpoint rule."""
    rng = np.random.default_rng(seed)
    velocity = np.zeros((robots, frames, 3))
    position = np.zeros((robots, frames, 2))
    heading = np.zeros((robots, frames))
    heading[:, 0] = rng.uniform(-np.pi, np.pi, robots)
    yaw = np.zeros(robots)
    for t in range(frames):
        yaw = 0.8 * yaw + rng.normal(0, 0.4, robots)
        sway = 0.05 * (-1) ** t
        velocity[:, t] = np.stack(
            [0.45 + rng.normal(0, 0.03, robots), np.full(robots, sway), yaw], -1
        )
        if t + 1 < frames:
            mid = heading[:, t] + 0.5 * yaw * dt
            c, s = np.cos(mid), np.sin(mid)
            vx, vy = velocity[:, t, 0], velocity[:, t, 1]
            step = dt * np.stack([c * vx - s * vy, s * vx + c * vy], -1)
            position[:, t + 1] = position[:, t] + step
            heading[:, t + 1] = heading[:, t] + yaw * dt
    time = np.tile(np.arange(frames) * dt, (robots, 1))
    return {
        "frames": np.zeros((robots, frames, 8, 8, 3), np.uint8),
        "velocity": velocity.astype(np.float32),
        "position": position.astype(np.float32),
        "heading": heading.astype(np.float32),
        "time": time.astype(np.float32),
    }


def write_dataset(path: Path, robots: int = 6, frames: int = 80) -> Path:
    """The motion above in the dataset layout (one shard, 8 x 8 blank frames)."""
    from mpjax.sim import dataset

    path.mkdir(parents=True)
    dataset.write_shard(path, 0, robot_motion(robots, frames))
    meta = {
        "format": "mpjax-sim-dataset",
        "format_version": dataset.FORMAT_VERSION,
        "scene": {"name": "aliased"},
        "config": {"robots": robots, "resolution": 8, "steps": frames, "fps": 10.0},
        "fps": 10.0,
        "shards": [{"name": dataset.shard_name(0), "start": 0, "stop": frames}],
        "complete": True,
    }
    (path / "meta.json").write_text(json.dumps(meta))
    return path


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("robot") / "data")


@pytest.fixture(scope="module")
def no_velocity(tmp_path_factory, data) -> Path:
    path = tmp_path_factory.mktemp("novel") / "data"
    shutil.copytree(data, path)
    (path / "shard_00000" / "velocity.npy").unlink()
    return path


@pytest.fixture(scope="module")
def tiny_pi(tmp_path_factory) -> Path:
    """A 16-cell PI (another layout than the smoke size's 144 cells)."""
    from mpjax.pi.model import PIConfig
    from mpjax.pi.train import RunConfig, TrainSettings, train_run

    out = tmp_path_factory.mktemp("pi") / "run"
    run = RunConfig(
        train=TrainSettings(steps=2, batch_size=4, chunk_steps=2),
        model=PIConfig(n_hidden=8, n_place=16),
    )
    train_run(run, out, progress=False)
    return out


def _script():
    return importlib.import_module("experiments.fig4cd_zero_shot")


def test_smoke_run_beats_the_constant_start(tmp_path, data, capsys):
    report = tmp_path / "report"
    argv = ["--smoke", "--scenes", "aliased", "--data", f"aliased={data}"]
    argv += ["--variants", "brain", "--no-match", "--window-steps", "12"]
    argv += ["--out", str(tmp_path / "work"), "--report", str(report), "--no-progress"]
    assert _script().main(argv) == 0
    text = (report / "report.md").read_text()
    assert "SMOKE" in text and "command" in text and "device" in text
    for name in ("error_curves.png", "trajectories.png", "motion.png"):
        assert name in text and (report / name).is_file()
    result = json.loads((report / "results.json").read_text())
    brain = result["summaries"]["aliased"]["brain (paper walk)"]
    assert brain["steps"] == 12 and brain["n_windows"] == 6 * 6
    pi = np.mean(brain["mean_cm"][4:])
    zero = np.mean(brain["zero_mean_cm"][4:])
    assert pi < 0.6 * zero, (brain["mean_cm"], brain["zero_mean_cm"])
    assert "constant start" in capsys.readouterr().out


def _run(args):
    return subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.mark.parametrize(
    "case, words",
    [
        ("no_velocity", "has no velocities"),
        ("layout", "has 16 place cells, expected 144 (another place-cell layout)"),
        ("long", "a window of 500 steps needs 501 frames, the dataset has 80"),
    ],
)
def test_script_bad_input_is_one_line(
    tmp_path, data, no_velocity, tiny_pi, case, words
):
    argv = [sys.executable, "-m", "experiments.fig4cd_zero_shot", "--smoke"]
    argv += ["--scenes", "aliased", "--out", str(tmp_path / "work")]
    dataset = no_velocity if case == "no_velocity" else data
    argv += ["--data", f"aliased={dataset}"]
    if case == "layout":
        argv += ["--pi", f"brain={tiny_pi}"]
    if case == "long":
        argv += ["--window-steps", "500"]
    result = _run(argv)
    assert result.returncode == 2, result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fig4cd_zero_shot: error: ")
    assert words in lines[0]
    assert not (tmp_path / "work").exists()


@pytest.mark.parametrize(
    "case, words",
    [
        ("no_velocity", "has no velocities"),
        ("layout", "has 16 place cells, expected 144"),
        ("long", "a window of 500 steps needs 501 frames, the dataset has 80"),
    ],
)
def test_cli_bad_input_is_one_line(data, no_velocity, tiny_pi, case, words):
    argv = ["mpjax", "pi", "eval", str(tiny_pi), "--data"]
    argv.append(str(no_velocity if case == "no_velocity" else data))
    if case == "layout":
        argv += ["--place-cells", "144"]
    if case == "long":
        argv += ["--window-steps", "500"]
    result = _run(argv)
    assert result.returncode == 2, result.stderr[-2000:]
    lines = [ln for ln in result.stderr.strip().splitlines() if "warp" not in ln]
    assert len(lines) == 1 and lines[0].startswith("mpjax: error: ")
    assert words in lines[0]


def test_cli_eval_and_match_motion(tmp_path, data, tiny_pi):
    """`pi eval --data` writes its curves; `pi train --match-motion` sets the walk
    from the data and records what it measured in config.json."""
    result = _run(["mpjax", "pi", "eval", str(tiny_pi), "--data", str(data)])
    assert result.returncode == 0, result.stderr[-2000:]
    record = json.loads((tiny_pi / "zero_shot_data.json").read_text())
    assert record["steps"] == 40 and record["n_windows"] == 6
    out = tmp_path / "matched"
    argv = ["mpjax", "pi", "train", "--smoke", "--steps", "4", "--chunk-steps", "4"]
    argv += ["--hidden", "8", "--place-cells", "16", "--no-progress"]
    result = _run([*argv, "--out", str(out), "--match-motion", str(data)])
    assert result.returncode == 0, result.stderr[-2000:]
    config = json.loads((out / "config.json").read_text())
    measured = config["motion_match"]["measured"]
    assert 0.4 < measured["speed_mean"] < 0.5
    assert config["trajectory"]["speed_scale"] == pytest.approx(
        measured["speed_mean"] / np.sqrt(np.pi / 2)
    )
    assert config["trajectory"]["dt"] == pytest.approx(0.1)
    assert config["trajectory"]["turn_std"] == measured["turn_robust_std"]
