"""Datasets: atomic shards, memory-mapped reading, windows/batches, corrupt-shard
errors, and a tiny end-to-end ``mpjax data generate --smoke`` with an interrupted,
resumed run."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from sim_checks import integrated_steps

from mpjax.cli import main
from mpjax.errors import UserError
from mpjax.io import atomic_write_json
from mpjax.sim import dataset as ds
from mpjax.sim import generate as gen
from mpjax.sim.scenes import build_scene


def _fake_dataset(root, robots=3, steps=25, chunk=10, res=8, seed=0):
    """A dataset folder written with the real writer, from synthetic arrays."""
    cfg = gen.GenerateConfig(robots=robots, steps=steps, chunk=chunk, resolution=res)
    rng = np.random.default_rng(seed)
    full = {
        "frames": rng.integers(0, 256, (robots, steps, res, res, 3), dtype=np.uint8),
        "velocity": rng.normal(size=(robots, steps, 3)).astype(np.float32),
        "position": rng.normal(size=(robots, steps, 2)).astype(np.float32),
        "heading": rng.normal(size=(robots, steps)).astype(np.float32),
        "time": np.broadcast_to(
            np.arange(steps, dtype=np.float32) / 10, (robots, steps)
        ).copy(),
    }
    shards = []
    for k in range(gen.n_shards(cfg)):
        lo, hi = k * chunk, min(steps, (k + 1) * chunk)
        ds.write_shard(root, k, {n: a[:, lo:hi] for n, a in full.items()})
        shards.append({"name": ds.shard_name(k), "start": lo, "stop": hi})
    scene = build_scene("aliased")
    atomic_write_json(root / "meta.json", gen._meta(cfg, scene, shards))
    return full


def test_round_trip_windows_and_batches(tmp_path):
    full = _fake_dataset(tmp_path)
    data = ds.open_dataset(tmp_path)
    assert (data.n_robots, data.n_steps, data.resolution) == (3, 25, (8, 8))
    assert isinstance(data.shards[0]["frames"], np.memmap)  # memory-mapped
    for name in ds.FIELDS:
        np.testing.assert_array_equal(data.array(name), full[name])
    # a window straddling the shard boundary at 10 and 20
    window = data.read(1, 8, 14)
    for name in ds.FIELDS:
        np.testing.assert_array_equal(window[name], full[name][1, 8:22])
    train = data.windows(length=10, split="train", val_fraction=0.3)
    val = data.windows(length=10, split="val", val_fraction=0.3)
    assert set(train[:, 0]) == {0, 1} and set(val[:, 0]) == {2}  # held-out robots
    assert len(train) == 2 * 16 and train[:, 1].max() == 15
    batches = list(data.iter_batches(7, batch_size=4, length=10))
    assert len(batches) == len(train) // 4
    assert batches[0]["frames"].shape == (4, 10, 8, 8, 3)
    assert batches[0]["velocity"].shape == (4, 10, 3)
    again = list(data.iter_batches(7, batch_size=4, length=10))
    np.testing.assert_array_equal(batches[0]["position"], again[0]["position"])
    other = next(data.iter_batches(8, batch_size=4, length=10))
    assert not np.array_equal(batches[0]["position"], other["position"])
    keyed = next(data.iter_batches(jax.random.key(3), batch_size=4, length=10))
    assert keyed["time"].shape == (4, 10)
    # consecutive frames inside each window
    np.testing.assert_allclose(np.diff(batches[0]["time"], axis=1), 0.1, atol=1e-6)


def test_corrupt_and_mismatched_shards_are_user_errors(tmp_path):
    _fake_dataset(tmp_path)
    frames = tmp_path / "shard_00001" / "frames.npy"
    good = frames.read_bytes()
    frames.write_bytes(good[: len(good) // 3])  # truncated
    with pytest.raises(UserError, match="shard_00001"):
        ds.open_dataset(tmp_path)
    frames.write_bytes(good)
    np.save(tmp_path / "shard_00002" / "velocity.npy", np.zeros((3, 5, 2), np.float32))
    with pytest.raises(UserError, match="shard_00002.*velocity"):
        ds.open_dataset(tmp_path)
    with pytest.raises(UserError, match="overwrite"):
        ds.write_shard(tmp_path, 0, ds.load_shard(tmp_path / "shard_00000"))
    (tmp_path / "meta.json").write_text("{not json")
    with pytest.raises(UserError, match="meta.json"):
        ds.open_dataset(tmp_path)
    with pytest.raises(UserError, match="no meta.json"):
        ds.open_dataset(tmp_path / "shard_00000")


def test_bad_config_is_a_user_error_before_jax(tmp_path):
    for change, word in (
        ({"robots": 0}, "robots"),
        ({"fps": 7.0}, "fps"),
        ({"resolution": 4}, "resolution"),
        ({"scene": "moon"}, "scene"),
    ):
        cfg = dataclasses.replace(gen.GenerateConfig(steps=2), **change)
        with pytest.raises(UserError, match=word):
            gen.generate(cfg, tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_generate_smoke_end_to_end_with_resume(tmp_path, capsys):
    full = tmp_path / "full"
    status = main(
        [
            "data",
            "generate",
            "--scene",
            "aliased",
            "--smoke",
            "--out",
            str(full),
            "--no-progress",
        ]
    )
    assert status == 0
    cfg = gen.smoke_config(gen.GenerateConfig(scene="aliased"))
    # interrupted after one shard, then resumed: the same bytes as the full run
    part = tmp_path / "part"
    gen.generate(cfg, part, progress=False, stop_after=1)
    meta = json.loads((part / "meta.json").read_text())
    assert [s["name"] for s in meta["shards"]] == ["shard_00000"] and not meta[
        "complete"
    ]
    gen.generate(cfg, part, progress=False)
    a, b = ds.open_dataset(full), ds.open_dataset(part)
    assert a.n_steps == cfg.steps and len(a.shards) == 2
    for name in ds.FIELDS:
        np.testing.assert_array_equal(a.array(name), b.array(name))
    frames = a.array("frames")
    assert frames.shape == (cfg.robots, cfg.steps, 16, 16, 3) and frames.std() > 1.0
    assert not np.array_equal(frames[:, 0], frames[:, -1])  # the robots moved
    # ego-motion integrates to the recorded displacement (the PC constraint's rule)
    pos, vel, hd = a.array("position"), a.array("velocity"), a.array("heading")
    step = integrated_steps(vel, hd, cfg.fps)
    err = np.abs(step - np.diff(pos, axis=1)).max()
    assert err < 0.02, err
    np.testing.assert_allclose(
        a.array("time")[0], np.arange(cfg.steps) / cfg.fps, atol=1e-6
    )
    # a different config in the same folder is rejected, nothing is overwritten
    before = (full / "shard_00000" / "frames.npy").read_bytes()
    with pytest.raises(UserError, match="different config"):
        gen.generate(dataclasses.replace(cfg, seed=1), full, progress=False)
    assert (full / "shard_00000" / "frames.npy").read_bytes() == before
    # show: contact sheet, trajectories, video
    out = tmp_path / "show"
    assert (
        main(["data", "show", str(full), "--out", str(out), "--video-frames", "6"]) == 0
    )
    assert (out / "contact_sheet.png").stat().st_size > 100
    assert (out / "trajectories.png").stat().st_size > 1000
