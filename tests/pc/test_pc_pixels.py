"""Standardised pixels (mpjax.pc.pixels): the training split's statistics against
NumPy, the round trip through the model's units, L_img in standardised units, a linear
image output, legacy [0, 1] runs that still load and evaluate, and the evaluation's
baselines and scoring protocols."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pc_synthetic import tiny_train_config

from mpjax.errors import UserError
from mpjax.metrics.neighborhood import neighborhood_scores
from mpjax.pc import data as data_lib
from mpjax.pc import evaluate, pixels, step, train
from mpjax.pc import latents as latents_lib
from mpjax.pc import model as model_lib

ECFG = dataclasses.replace(
    evaluate.smoke_config(), ks=(2, 4, 8), probe_steps=20, figures=False
)


def train_frames(path, val_fraction):
    traj = data_lib.open_trajectories(path)
    robots, lo, hi = traj.split_robots("train", val_fraction)
    return np.concatenate(
        [traj.read(int(r), lo, hi - lo)["frames"] for r in robots]
    ).astype(np.float64)


def test_dataset_stats_equal_numpy_over_the_training_robots(tiny_dataset):
    traj = data_lib.open_trajectories(tiny_dataset)
    mean, std = pixels.dataset_stats(traj, 0.25)
    frames = train_frames(tiny_dataset, 0.25).reshape(-1, 3)
    np.testing.assert_allclose(mean, frames.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(std, frames.std(axis=0), rtol=1e-9)
    # the held-out robots are not in the statistics
    everything = np.concatenate(
        [traj.read(r, 0, traj.n_steps)["frames"] for r in range(traj.n_robots)]
    ).reshape(-1, 3)
    assert not np.allclose(mean, everything.mean(axis=0), rtol=1e-6)


def test_round_trip_and_units(tiny_dataset):
    frames = train_frames(tiny_dataset, 0.25)[:7].astype(np.uint8)
    mean, std = (100.0, 120.0, 90.0), (30.0, 40.0, 50.0)
    cfg = dataclasses.replace(model_lib.smoke_config(), pixel_mean=mean, pixel_std=std)
    x = np.asarray(model_lib.input_frames(jnp.asarray(frames), cfg))
    expected = (frames.astype(np.float64) - np.asarray(mean)) / np.asarray(std)
    np.testing.assert_allclose(x, expected, rtol=1e-6, atol=1e-6)
    back = np.asarray(model_lib.to_unit(jnp.asarray(x), cfg))
    np.testing.assert_allclose(back, frames / 255.0, atol=1e-6)
    np.testing.assert_allclose(model_lib.unit_scale(cfg), np.asarray(std) / 255.0)
    unit = dataclasses.replace(cfg, pixels="unit")
    np.testing.assert_allclose(
        np.asarray(model_lib.input_frames(jnp.asarray(frames), unit)), frames / 255.0
    )
    with pytest.raises(UserError, match="pixel_mean"):
        model_lib.input_frames(frames, model_lib.smoke_config())
    with pytest.raises(UserError, match="pixel_std must be > 0"):
        dataclasses.replace(cfg, pixel_std=(1.0, 0.0, 1.0)).validate()
    with pytest.raises(UserError, match="pixels must be one of"):
        dataclasses.replace(cfg, pixels="raw").validate()


def _loss_parts(cfg, tiny_dataset):
    traj = data_lib.open_trajectories(tiny_dataset)
    windows = data_lib.split_windows(traj, cfg.model.seq_len, "train", 0.25)
    batch = data_lib.read_batch(traj, windows, np.arange(4), cfg.model.seq_len)
    setup = step.program_setup(cfg, 10)
    state = step.init_train_state(
        jax.random.key(0), setup, step.hparams_from_config(cfg)
    )
    loss = jax.jit(
        lambda b: step.batch_losses(
            state.params,
            state.model_state,
            b,
            None,
            step.hparams_from_config(cfg),
            setup,
            True,
        )
    )
    _, (metrics, _, out) = loss(batch)
    return batch, metrics, out


def test_image_loss_is_the_mse_in_standardised_units(tiny_dataset):
    cfg = train.with_pixel_stats(tiny_train_config(), tiny_dataset)
    batch, metrics, out = _loss_parts(cfg, tiny_dataset)
    mean = np.asarray(cfg.model.pixel_mean)
    std = np.asarray(cfg.model.pixel_std)
    target = (batch["frames"][:, 1:].astype(np.float64) - mean) / std
    predicted = np.asarray(out.predicted, np.float64)
    per_window = np.square(predicted - target).mean(axis=(2, 3, 4)).sum(axis=1)
    np.testing.assert_allclose(metrics["img_term"], per_window.mean(), rtol=1e-5)
    # a linear output: an untrained decoder leaves [0, 1], a sigmoid never does
    assert predicted.min() < 0 or predicted.max() > 1
    unit = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, pixels="unit"))
    _, _, out_unit = _loss_parts(unit, tiny_dataset)
    assert 0 <= float(out_unit.predicted.min()) <= float(out_unit.predicted.max()) <= 1


def test_training_records_the_statistics(tiny_dataset, tmp_path):
    cfg = tiny_train_config(epochs=1, max_steps=2)
    train.train(cfg, tiny_dataset, tmp_path / "run", progress=False)
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    model = record["config"]["model"]
    traj = data_lib.open_trajectories(tiny_dataset)
    mean, std = pixels.dataset_stats(traj, cfg.val_fraction)
    assert model["pixels"] == "standardised"
    np.testing.assert_allclose(model["pixel_mean"], mean)
    np.testing.assert_allclose(model["pixel_std"], std)


@pytest.fixture(scope="module")
def legacy_run(tiny_dataset, tmp_path_factory):
    """A run trained on [0, 1] pixels whose config.json predates the pixel fields."""
    cfg = tiny_train_config(epochs=1)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, pixels="unit"))
    out = tmp_path_factory.mktemp("legacy") / "run"
    train.train(cfg, tiny_dataset, out, progress=False)
    record = json.loads((out / "config.json").read_text())
    for key in ("pixels", "pixel_mean", "pixel_std"):
        del record["config"]["model"][key]
    (out / "config.json").write_text(json.dumps(record))
    return out


def test_legacy_run_loads_in_unit_pixels_and_evaluates(legacy_run, tiny_dataset):
    tcfg, _, _ = train.load_run(legacy_run)
    assert tcfg.model.pixels == "unit"
    summary = evaluate.evaluate(legacy_run, tiny_dataset, cfg=ECFG, progress=False)
    traj = data_lib.open_trajectories(tiny_dataset)
    _, std = pixels.dataset_stats(traj, tcfg.val_fraction)
    assert summary["scoring"] == "last-step"
    # the standardised error is the [0, 1] error rescaled channel by channel
    ratio = summary["next_image_error_std"] / summary["next_image_error"]
    weights = (255.0 / np.asarray(std)) ** 2
    assert weights.min() * 0.999 <= ratio <= weights.max() * 1.001


def test_pixel_baseline_is_the_standardised_frames_score(legacy_run, tiny_dataset):
    summary = json.loads((legacy_run / "eval.json").read_text())
    tcfg, _, _ = train.load_run(legacy_run)
    traj = data_lib.open_trajectories(tiny_dataset)
    length = tcfg.model.seq_len
    windows = latents_lib.last_step_windows(
        traj, length, "val", tcfg.val_fraction, ECFG.max_frames
    )
    mean, std = pixels.dataset_stats(traj, tcfg.val_fraction)
    frames, positions = [], []
    for r, s in zip(windows.robot, windows.start, strict=True):
        item = traj.read(int(r), int(s) + length - 1, 1)
        frames.append((item["frames"][0].astype(np.float64) - mean) / std)
        positions.append(item["position"][0])
    frames = np.stack(frames).reshape(len(frames), -1)
    ks = summary["baselines"]["pixels"]["ks"]
    expected = neighborhood_scores(np.stack(positions).astype(np.float64), frames, ks)
    np.testing.assert_allclose(
        summary["baselines"]["pixels"]["H"], np.asarray(expected["H"]), rtol=1e-5
    )
    assert summary["baselines"]["pixels"]["n_frames"] == windows.robot.size
    untrained = summary["baselines"]["untrained"]
    assert untrained["n_frames"] == summary["n_frames"]
    assert np.isfinite(untrained["position_error_m"])
    assert summary["all_steps"]["n_frames"] < summary["n_frames"]  # stride 1 vs T


def test_step_variance_share():
    rng = np.random.default_rng(0)
    steps = np.tile(np.arange(1, 10), 50)
    offsets = rng.normal(size=(9, 6))
    assert latents_lib.step_variance_share(offsets[steps - 1], steps) == pytest.approx(
        1.0
    )
    noise = rng.normal(size=(steps.size, 6))
    assert latents_lib.step_variance_share(noise, steps) < 0.05
    mixed = offsets[steps - 1] + noise
    share = latents_lib.step_variance_share(mixed, steps)
    group = np.stack([mixed[steps == s].mean(0) for s in range(1, 10)])
    between = 50 * np.sum(np.square(group - mixed.mean(0)))
    assert share == pytest.approx(between / np.sum(np.square(mixed - mixed.mean(0))))
