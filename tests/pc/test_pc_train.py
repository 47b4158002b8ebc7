"""Training: a tiny model learns, exact resume, the constrained head tracks the PI, CLI
errors. All runs share one architecture so the jitted init compiles once."""

import csv
import dataclasses
import json

import jax
import numpy as np
import pytest
from pc_synthetic import tiny_train_config

from mpjax import config as config_lib
from mpjax.cli import main
from mpjax.errors import UserError
from mpjax.io import load_npz
from mpjax.pc import data as data_lib
from mpjax.pc import model, train
from mpjax.pc.constraint import ConstraintConfig
from mpjax.pc.step import make_train_gathered, make_train_step, program_setup


def tiny_config(**changes) -> train.TrainConfig:
    return tiny_train_config(**changes)


# The learning run's optimiser: on this 8/16-channel toy in standardised pixel units
# SGD at the recipe's lr 0.1 diverges within two epochs and at 0.01-0.05 ends near
# the mean frame (0.90-0.98x of its error); Adam 3e-3 learns it (measured ~8x, ~0.86x)
LEARNS = dict(optimizer="adam", learning_rate=3e-3, weight_decay=0.0)


def rows(run):
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def plain_run(tiny_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("pc") / "plain"
    summary = train.train(tiny_config(**LEARNS), tiny_dataset, run, progress=False)
    return run, summary


def mean_frame_baseline(dataset, std, length=5):
    """Per-frame MSE of predicting the mean training frame, in standardised units."""
    traj = data_lib.open_trajectories(dataset)
    tr = data_lib.split_windows(traj, length, "train", 0.1)
    va = data_lib.split_windows(traj, length, "val", 0.1)
    mean = data_lib.read_batch(traj, tr, np.arange(tr.robot.size), length)["frames"]
    mean = mean.astype(np.float64).mean(axis=(0, 1))
    val = data_lib.read_batch(traj, va, np.arange(va.robot.size), length)["frames"]
    return float(np.mean(((val[:, 1:] - mean) / np.asarray(std)) ** 2))


def test_tiny_model_learns_next_frame(plain_run, tiny_dataset):
    run, summary = plain_run
    assert summary["steps"] == summary["total_steps"] == 6 * 15
    history = rows(run)
    assert [int(r["epoch"]) for r in history] == [1, 2, 3, 4, 5, 6]
    first, last = float(history[0]["train_img"]), float(history[-1]["train_img"])
    # stated factors: the training MSE falls 4x over the run (epoch means), and the
    # held-out robot's next-frame error is below 0.92x that of predicting the mean
    # training frame (measured: ~8x and ~0.86x)
    assert last < 0.25 * first, (first, last)
    std = json.loads((run / "config.json").read_text())["config"]["model"]["pixel_std"]
    baseline = mean_frame_baseline(tiny_dataset, std)
    assert float(history[-1]["val_img"]) < 0.92 * baseline, (history[-1], baseline)


def test_resume_equals_uninterrupted(plain_run, tiny_dataset, tmp_path):
    run, _ = plain_run
    split = tmp_path / "split"
    first = train.train(
        tiny_config(**LEARNS), tiny_dataset, split, progress=False, stop_after=17
    )
    assert first["steps"] == 17  # interrupted in epoch 2 (checkpoints at 14, 15, 17)
    train.train(tiny_config(**LEARNS), tiny_dataset, split, progress=False)
    a, b = load_npz(run / "checkpoint.npz"), load_npz(split / "checkpoint.npz")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for ra, rb in zip(rows(run), rows(split), strict=True):
        for k in ra:
            if k != "wall_s":
                assert ra[k] == rb[k], k


def test_a_scan_of_steps_equals_the_steps(tiny_dataset):
    """``make_train_gathered`` over 4 batches of window indices, gathering from the
    trajectories on the device, computes the 4 train steps on the host's batches: the
    same per-step losses and final weights at float32 tolerances. The attention's
    input bias is left out: its key part has a zero gradient (it cancels in the
    softmax), whose rounding Adam turns into full-size steps. (The config of the next
    test, whose program this compiles.)"""
    cfg = tiny_config(**LEARNS)
    traj = data_lib.open_trajectories(tiny_dataset)
    cfg = train.with_pixel_stats(train.with_scene_bounds(cfg, traj.meta), tiny_dataset)
    cfg, source, pi_cfg, place_cfg = train.prepare_source(cfg)
    windows = data_lib.split_windows(traj, 5, "train", cfg.val_fraction, 5)
    loader = data_lib.Loader(traj, windows, 5, cfg.batch_size)
    batches, slices = list(loader.epoch(0))[:4], loader.slices(0)[:4]
    setup = program_setup(cfg, 90, pi_cfg, place_cfg)
    hparams = train.hparams_from_config(cfg)
    init = train.make_init(cfg.model, cfg.optimizer)
    state, losses = init(jax.random.key(0, impl="rbg"), hparams), []
    for batch in batches:
        state, metrics = make_train_step(setup)(state, batch, source, hparams)
        losses.append(float(metrics["loss"]))
    robot, start = zip(
        *(data_lib.window_indices(windows, i) for i in slices), strict=True
    )
    scanned, metrics = make_train_gathered(setup, 5)(
        init(jax.random.key(0, impl="rbg"), hparams),
        data_lib.device_trajectories(traj),
        np.stack(robot),
        np.stack(start),
        source,
        hparams,
    )
    np.testing.assert_allclose(metrics["loss"], losses, rtol=1e-5)
    for (path, ref), got in zip(
        jax.tree_util.tree_leaves_with_path(state.params),
        jax.tree.leaves(scanned.params),
        strict=True,
    ):
        name = jax.tree_util.keystr(path)
        if "in_proj" not in name:
            np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5, err_msg=name)


def test_steps_per_call_keep_the_epochs_and_checkpoints(
    plain_run, tiny_dataset, tmp_path
):
    """Four steps per call (windows gathered on the device; single steps where an
    epoch end or checkpoint falls inside), interrupted and resumed, writes the
    one-step run's first two epoch rows: the same steps, and losses within 1 % (XLA
    fuses a loop body differently, and this toy amplifies float32 rounding: weights
    drift ~0.4 % in norm over 90 steps)."""
    run, _ = plain_run
    scanned = tmp_path / "scanned"
    cfg = tiny_config(**LEARNS)
    first = train.train(
        cfg, tiny_dataset, scanned, progress=False, stop_after=17, steps_per_call=4
    )
    assert first["steps"] == 17
    train.train(
        cfg, tiny_dataset, scanned, progress=False, stop_after=30, steps_per_call=4
    )
    assert int(load_npz(scanned / "checkpoint.npz")["step"]) == 30
    for ra, rb in zip(rows(run)[:2], rows(scanned), strict=True):
        assert (ra["epoch"], ra["step"]) == (rb["epoch"], rb["step"])
        for k in ("train_loss", "train_img", "val_img"):
            np.testing.assert_allclose(float(rb[k]), float(ra[k]), rtol=1e-2, err_msg=k)


@pytest.fixture(scope="module")
def pi_run(tmp_path_factory):
    """A briefly pretrained brain-inspired PI (its code must be peaked for the decoded
    head position to be meaningful)."""
    from mpjax.pi import model as pi_model
    from mpjax.pi import train as pi_train

    out = tmp_path_factory.mktemp("pi") / "brain"
    run = pi_train.RunConfig(
        train=pi_train.TrainSettings(
            variant="brain", steps=300, batch_size=64, chunk_steps=150
        ),
        model=pi_model.PIConfig(n_hidden=32, n_place=64),
    )
    pi_train.train_run(run, out, progress=False, log=lambda *a: None)
    return out


def test_constrained_head_tracks_the_pi_code(tiny_dataset, pi_run, tmp_path):
    cfg = tiny_config(
        constraint=train.constraint_lib.ConstraintConfig(
            kind="brain-pi", pi_run=str(pi_run)
        ),
        lambda_geo=1.0,
        epochs=4,
        val_fraction=0.0,  # train-split metrics only: saves the eval-step compile
        **{**LEARNS, "learning_rate": 1e-2},  # 3e-3: 0.18 -> 0.11 m in these 4 epochs
    )
    run = tmp_path / "brain"
    train.train(cfg, tiny_dataset, run, progress=False)
    history = rows(run)
    # decoded head position vs decoded PI code (PI units = m): falls below 0.1 m
    # (chance over the 1.2 m arena ~0.6 m; measured 0.16 -> 0.07) and the KL 5x
    first, last = (
        float(history[0]["train_head_error"]),
        float(history[-1]["train_head_error"]),
    )
    assert last < 0.1 and last < 0.6 * first, (first, last)
    assert float(history[-1]["train_geo"]) < 0.2 * float(history[0]["train_geo"])
    record = json.loads((run / "config.json").read_text())
    assert record["config"]["model"]["n_place"] == 64


def test_a_record_with_the_retired_conv_choice_still_loads():
    """``config.json`` of a run made while ResNetConfig had ``conv`` ("xla" or
    "matmul", the same model) reads as today's config; other unknown keys still fail."""
    cfg = tiny_config()
    record = config_lib.to_dict(cfg)
    record["model"]["encoder"]["conv"] = "matmul"
    record["model"]["encoder"]["conv_transpose_method"] = "dilated"
    record["model"]["encoder"]["bn_statistics"] = "two_pass"
    assert train.config_from_record(record) == cfg
    record["model"]["encoder"]["kernel"] = 3
    with pytest.raises(UserError, match="model.encoder.kernel"):
        train.config_from_record(record)


def test_causal_outputs_of_a_trained_model(plain_run):
    """Eval-mode BatchNorm: perturbing frame t leaves all outputs of steps < t fixed."""
    run, _ = plain_run
    cfg, state, _ = train.load_run(run)
    frames = jax.random.uniform(jax.random.key(3), (2, 5, 16, 16, 3))
    apply = jax.jit(
        lambda f: model.apply(state.params, state.model_state, f, cfg.model, False)[0]
    )
    base, moved = apply(frames), apply(frames.at[:, 2].set(0.0))
    np.testing.assert_array_equal(base.latent[:, :2], moved.latent[:, :2])
    np.testing.assert_array_equal(base.predicted[:, :2], moved.predicted[:, :2])
    assert float(abs(base.latent[:, 2] - moved.latent[:, 2]).max()) > 1e-5
    # per-step LayerNorm: undoing the last LN's affine map leaves every step's map
    # with zero mean and unit variance on its own
    ln = state.params["sequence"][f"block{cfg.model.num_blocks - 1}"]["ln2"]
    flat = np.asarray(base.latent).reshape(2, 5, -1)
    flat = (flat - np.asarray(ln["bias"])) / np.asarray(ln["scale"])
    np.testing.assert_allclose(flat.mean(-1), 0.0, atol=1e-3)
    np.testing.assert_allclose(flat.var(-1), 1.0, atol=1e-2)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--constraint", "gps"], "unknown constraint 'gps'"),
        (["--constraint", "brain-pi"], "needs --pi"),
        (["--geo-loss", "cosine"], "unknown geo loss 'cosine'"),
        (["--lambda", "-1"], "lambda must be >= 0"),
        (["--recipe", "lab"], "recipe must be one of"),
    ],
)
def test_cli_bad_values_exit_2(tiny_dataset, tmp_path, capsys, extra, message):
    status = main(
        [
            "pc",
            "train",
            "--data",
            str(tiny_dataset),
            "--out",
            str(tmp_path / "r"),
            *extra,
        ]
    )
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_cli_bad_files_exit_2(tmp_path, capsys):
    bad_toml = tmp_path / "c.toml"
    bad_toml.write_text("colour = 1\n")
    (tmp_path / "empty").mkdir()
    cases = [
        (
            [
                "pc",
                "train",
                "--data",
                str(tmp_path / "nope"),
                "--out",
                str(tmp_path / "r"),
            ],
            "dataset directory not found",
        ),
        (
            [
                "pc",
                "train",
                "--data",
                str(tmp_path),
                "--out",
                str(tmp_path / "r"),
                "--config",
                str(bad_toml),
            ],
            "unknown config key 'colour'",
        ),
        (["pc", "eval", str(tmp_path / "empty")], "not a PC run directory"),
    ]
    for argv, message in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err


def test_eval_writes_metrics_and_figures(plain_run, capsys):
    run, _ = plain_run
    assert main(["pc", "eval", str(run), "--smoke", "--ks", "2,4,8"]) == 0
    summary = json.loads((run / "eval.json").read_text())
    assert summary["ks"] == [2, 4, 8] and len(summary["H"]) == 3
    assert all(0.0 <= h <= 1.0 for h in summary["H"])
    # the held-out robot's latents are position-informative: better than random
    # neighbourhoods (LCMC > 0) and a probe better than predicting the mean position
    assert summary["LCMC_mean"] > 0.0
    assert summary["position_error_m"] < summary["position_baseline_m"]
    assert 0.0 < summary["next_image_error"] < 0.1
    for name in ("neighborhood", "predictions", "probe", "latent_pca"):
        assert (run / "figures" / f"{name}.png").stat().st_size > 1000
    # final-epoch averages (smoke: the last 2 epochs) from the run's snapshots
    snaps = sorted(p.name for p in (run / train.SNAPSHOTS).iterdir())
    assert snaps == [f"epoch_{e:04d}.npz" for e in range(1, 7)]
    per_epoch = json.loads((run / "epoch_metrics.json").read_text())
    assert [r["epoch"] for r in per_epoch] == [5, 6]
    final = summary["final_epochs"]
    assert final["map_epochs"] == final["position_epochs"] == [5, 6]
    # the last snapshot is the final checkpoint: the same metrics
    assert per_epoch[-1]["H_mean"] == pytest.approx(summary["H_mean"], rel=1e-6)
    for key in ("H_mean", "LCMC_mean", "next_image_error", "position_error_m"):
        expected = np.mean([r[key] for r in per_epoch])
        assert final[key] == pytest.approx(expected, rel=1e-9), key
    np.testing.assert_allclose(
        final["H"], np.mean([r["H"] for r in per_epoch], axis=0), rtol=1e-9
    )


def test_snapshots_keep_only_the_final_epochs(tiny_dataset, tmp_path):
    run = tmp_path / "snap"
    cfg = tiny_config(epochs=3, snapshot_epochs=2)
    train.train(cfg, tiny_dataset, run, progress=False)
    snaps = sorted(p.name for p in (run / train.SNAPSHOTS).iterdir())
    assert snaps == ["epoch_0002.npz", "epoch_0003.npz"]
    final = load_npz(run / "checkpoint.npz")
    last = load_npz(run / train.SNAPSHOTS / "epoch_0003.npz")
    for key, value in last.items():
        np.testing.assert_array_equal(value, final[key], err_msg=key)


def test_source_adapts_model_and_toml_config(pi_run, tiny_dataset, tmp_path):
    from mpjax.pc import cli as pc_cli

    cfg = tiny_config(
        geo_loss="mse-grid",
        model=dataclasses.replace(tiny_config().model, pos_hidden=16, n_place=9),
        constraint=train.constraint_lib.ConstraintConfig(
            kind="brain-pi", pi_run=str(pi_run)
        ),
    )
    adapted, source, pi_cfg, _ = train.prepare_source(cfg)
    assert adapted.model.n_place == 64 == source.start_code.shape[0]
    assert adapted.model.pos_hidden == pi_cfg.n_hidden == 32  # grid alignment to g_t
    toml = tmp_path / "pc.toml"
    toml.write_text(
        "lambda_geo = 0.3\nepochs = 7\n[model]\nnum_heads = 4\n"
        "[model.encoder]\nnum_stages = 4\nstem = 'cifar'\n"
        "[constraint]\nvelocity_scale = 0.5\n"
    )
    args = pc_cli_args(
        data=str(tiny_dataset), config=str(toml), constraint="oracle", lambda_geo=0.1
    )
    built = pc_cli.build_config(args)
    assert built.lambda_geo == 0.1  # explicit flag beats the file
    assert built.epochs == 7 and built.model.num_heads == 4
    assert built.model.encoder.num_stages == 4
    assert built.constraint.velocity_scale == 0.5 and built.constraint.kind == "oracle"
    # the experiments' builder is the same function: the same config for the same input
    from mpjax.pc import fit

    same = fit.train_config(tiny_dataset, constraint="oracle", lambda_geo=0.1)
    assert (
        same.snapshot_epochs
        == pc_cli.build_config(
            pc_cli_args(data=str(tiny_dataset), constraint="oracle", lambda_geo=0.1)
        ).snapshot_epochs
    )


def pc_cli_args(**changes):
    import argparse

    base = dict(
        recipe="simulation",
        smoke=False,
        config=None,
        geo_loss=None,
        lambda_geo=None,
        epochs=None,
        max_steps=None,
        batch_size=None,
        seed=None,
        constraint=None,
        pi=None,
        velocity_scale=None,
    )
    base.update(changes)
    return argparse.Namespace(**base)


def test_runs_differing_in_seed_and_rates_share_one_compiled_step(
    tiny_dataset, tmp_path
):
    """The step's static context drops the seed, the PCHparams values and the PI
    folder, and keeps what the program reads (the loss, the optimizer, the model)."""
    base = tiny_config(constraint=ConstraintConfig("brain-pi", pi_run="a"))
    other = dataclasses.replace(
        base,
        seed=3,
        lambda_geo=0.5,
        learning_rate=0.02,
        epochs=2,
        constraint=ConstraintConfig("brain-pi", pi_run="b"),
    )
    assert program_setup(base, 90) == program_setup(other, 90)
    for changed in (
        dataclasses.replace(base, geo_loss="mse"),
        dataclasses.replace(base, optimizer="sgd"),
        dataclasses.replace(base, model=dataclasses.replace(base.model, n_place=16)),
    ):
        assert program_setup(changed, 90) != program_setup(base, 90)
    assert program_setup(base, 90) != program_setup(base, 91)  # the schedule's length
    # a second run with another seed and learning rate: no new step is built
    train.train(tiny_config(epochs=1), tiny_dataset, tmp_path / "a", progress=False)
    before = make_train_step.cache_info()
    changed = tiny_config(epochs=1, seed=5, learning_rate=0.05)
    train.train(changed, tiny_dataset, tmp_path / "b", progress=False)
    after = make_train_step.cache_info()
    assert after.misses == before.misses and after.hits > before.hits
