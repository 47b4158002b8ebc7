"""Every benchmark script runs at its `--smoke` size on CPU and prints its table; bad
flags are one-line parser errors (exit 2); `gpu.sh` runs a script in smoke mode.

Each script runs as a user runs it (`python -m benchmarks.NAME --smoke`), in its own
process with XLA's backend optimisation off, which halves the CPU compiles.
"""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {
    **os.environ,
    "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": "--xla_backend_optimization_level=0",
}


def _run(*argv, env=ENV, timeout=300):
    return subprocess.run(
        argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def _has(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


SMOKE = [
    ("pi_step", ["--no-torch"], "| mpjax brain (fused gradient, decoder float32) |"),
    ("pi_sweep", [], "| 2 | one after another |"),
    ("pc_train", ["--no-torch"], "| mpjax (JAX) |"),
    ("nn_resnet", ["--no-torch"], "| mpjax (jit) |"),
    pytest.param(
        "pi_step",
        ["--torch-forms", "eager,compile"],
        "torch.compile default, trajectories pre-generated) |",
        marks=pytest.mark.skipif(not _has("torch"), reason="needs torch (bench extra)"),
    ),
    pytest.param(
        "sim",
        ["--no-gl"],
        "| camera (mjx.ray) | 1 |",
        marks=pytest.mark.skipif(not _has("mujoco"), reason="needs MuJoCo"),
    ),
]


@pytest.mark.parametrize("script, extra, row", SMOKE)
def test_smoke_run_prints_its_table(script, extra, row):
    result = _run(sys.executable, "-m", f"benchmarks.{script}", "--smoke", *extra)
    assert result.returncode == 0, result.stderr[-3000:]
    assert row in result.stdout
    assert "(cpu), jax " in result.stdout  # the device line


@pytest.mark.parametrize(
    "script, argv",
    [
        ("pi_step", ["--variants", "rate,nope"]),
        ("pi_sweep", ["--cells", "35"]),
        ("pc_train", ["--batch", "1"]),
        ("nn_resnet", ["--torch-forms", "eager,jit"]),
        ("pi_step", ["--torch-forms", "channels-last"]),
    ],
)
def test_bad_flags_are_one_line_errors(script, argv):
    result = _run(sys.executable, "-m", f"benchmarks.{script}", *argv, timeout=60)
    assert result.returncode == 2
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(f"python -m benchmarks.{script}: error: ")


def test_the_study_is_31_configurations_in_8_programs_of_3_seeds():
    pi_sweep = importlib.import_module("benchmarks.pi_sweep")
    programs = pi_sweep.study_programs(smoke=False)
    assert len(pi_sweep.study_configs()) == 31
    assert sorted(programs) == [
        (h, p) for h in (128, 256) for p in (400, 900, 1600, 3600)
    ]
    assert len(programs[(256, 3600)]) == 30
    assert sum(len(group) for group in programs.values()) == 93
    assert len(pi_sweep.study_programs(smoke=True)) == 2


def test_gpu_script_runs_a_benchmark_and_skips_what_the_budget_cannot(tmp_path):
    # the metrics benchmark's smoke check runs here, through gpu.sh
    env = {**ENV, "SMOKE": "1", "ONLY": "metrics pi_study"}
    result = _run("bash", "benchmarks/gpu.sh", str(tmp_path), "100", env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    log = (tmp_path / "metrics.md").read_text()
    assert log.startswith("`python3 -m benchmarks.metrics --smoke`")
    assert "| mpjax `count`" in log and "(cpu), jax " in log
    skipped = (tmp_path / "skipped.txt").read_text()
    assert "skipped pi_study:" in skipped  # its 240 s limit is over the budget
    assert not (tmp_path / "pi_step.md").exists()  # not in ONLY
