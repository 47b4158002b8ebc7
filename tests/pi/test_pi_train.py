"""PI training: every variant learns with ONE compiled program, resume is bit-exact,
the CLI trains/evaluates and rejects bad input with one line."""

import json
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.cli import main
from mpjax.io import load_npz
from mpjax.motion import TrajectoryConfig, decode, sample_trajectories
from mpjax.pi import load_run, model, step, train
from mpjax.pi.model import VARIANTS, PIConfig

CFG = PIConfig(n_hidden=32, n_place=64)
TRAJ = TrajectoryConfig(n_steps=10)
BATCH = 64
CHUNK = 50
# the same sizes through the CLI, so its runs reuse the compiled chunk (lru_cache)
CLI_SIZES = [
    "--hidden=32",
    "--place-cells=64",
    "--batch=64",
    "--chunk-steps=50",
    "--set=trajectory.n_steps=10",
    "--no-progress",
]


@partial(jax.jit, static_argnums=(3,))
def _test_error_cm(key, params, hparams, n):
    traj = sample_trajectories(key, TRAJ, n)
    start = step.batch_targets(hparams, CFG, traj.position[:, 0])
    outputs = model.apply(params, hparams, CFG, traj.velocity, start)
    decoded = decode(outputs.logits, hparams.centres, CFG.decode_k)
    return 100 * jnp.mean(jnp.linalg.norm(decoded - traj.position[:, 1:], axis=-1))


def test_every_variant_lowers_its_decoded_error():
    # the paper's per-variant defaults, except one shared, larger learning rate so that
    # 250 steps suffice on CPU (the paper's rate lr 1e-4 needs ~100x more steps).
    # The variants are data: one compiled chunk serves all five.
    chunk = step.make_train_chunk(CFG, TRAJ, BATCH, CHUNK)
    results = {}
    for i, name in enumerate(VARIANTS):
        hparams = model.hparams_for_variant(name, CFG, learning_rate=3e-3)
        state = step.init_train_state(jax.random.key(i), CFG, hparams)
        before = float(_test_error_cm(jax.random.key(99), state.params, hparams, 256))
        data_key = jax.random.key(100 + i)
        for _ in range(5):
            state, metrics = chunk(state, data_key, hparams)
        after = float(_test_error_cm(jax.random.key(99), state.params, hparams, 256))
        results[name] = (before, after)
        assert int(state.step) == 5 * CHUNK
        assert np.isfinite(float(metrics["loss"])) and float(metrics["kl"]) > -1e-4
        assert 0 < float(metrics["spike_rate"]) < 1
        assert after < 0.75 * before, f"{name}: error {before:.1f} -> {after:.1f} cm"
    assert chunk._cache_size() == 1  # compiled once for all variants


def _checkpoint(run_dir):
    return load_npz(run_dir / "checkpoint.npz")


def test_resume_equals_uninterrupted_run_and_eval(tmp_path, capsys):
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert main(["pi", "train", "--steps=100", f"--out={straight}", *CLI_SIZES]) == 0
    assert main(["pi", "train", "--steps=50", f"--out={resumed}", *CLI_SIZES]) == 0
    # as an older mpjax wrote it: with implementation choices retired since
    config_path = resumed / "config.json"
    record = json.loads(config_path.read_text())
    record["model"].update(
        recurrence="auto", loss_kernel="xla", loss_fence=True, time_major=False
    )
    record["model"].update(leak_grads=None, loss_reduction="lattice")
    config_path.write_text(json.dumps(record))
    assert (
        main(["pi", "train", "--steps=100", "--resume", f"--out={resumed}", *CLI_SIZES])
        == 0
    )
    resume_other = ["pi", "train", "--steps=150", "--resume", f"--out={resumed}"]
    resume_other += [*CLI_SIZES, "--set=model.sigma1=0.05"]  # not the run's code
    _fails(capsys, resume_other, "--resume: model config differs")
    a, b = _checkpoint(straight), _checkpoint(resumed)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    rows_a = train.read_metrics(straight / "metrics.csv")
    rows_b = train.read_metrics(resumed / "metrics.csv")
    assert [r["step"] for r in rows_a] == [r["step"] for r in rows_b] == [50, 100]
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]
    # the frozen-PI loader
    cfg, hparams, params = load_run(straight)
    assert cfg.n_hidden == 32 and cfg.n_place == 64
    assert params["recurrent"]["w_rec"].shape == (32, 32)
    assert float(hparams.spiking) == 1.0 and float(hparams.analog) == 1.0
    # evaluation: eval.json + figures
    assert main(["pi", "eval", str(straight), "--smoke", "--bins=12"]) == 0
    result = json.loads((straight / "eval.json").read_text())
    assert result["step"] == 100 and np.isfinite(result["error_cm"])
    assert len(result["error_cm_per_step"]) == 10
    assert 0 < result["decoding_floor_cm"] < result["error_cm"]
    for figure in ("ratemaps.png", "trajectories.png", "training.png"):
        assert (straight / figure).stat().st_size > 1000


def _fails(capsys, argv, *words):
    before = capsys.readouterr()
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, err
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("mpjax: error:"), err
    for word in words:
        assert word in lines[0], lines[0]
    return before


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--variant=lstm"], ["lstm", "variant"]),
        (["--place-cells=1000"], ["1000", "perfect square"]),
        (["--hidden=0"], ["n_hidden", "0"]),
        (["--steps=-5"], ["steps", "-5"]),
        (["--batch=0"], ["batch_size"]),
        (["--alpha=1.5"], ["alpha", "1.5"]),
        (["--set=model.nonsense=3"], ["nonsense"]),
        (["--set=arena.size=3"], ["arena"]),
        (["--surrogate=sigmoidal"], ["sigmoidal"]),
        (  # the window loss's static window is sized for the 1.2 m arena
            ["--set=model.loss_reduction=window", "--set=trajectory.arena_size=0.9"],
            ["window", "arena_size is 0.9 m", "separate"],
        ),
    ],
)
def test_cli_rejects_bad_training_input(tmp_path, capsys, argv, words):
    out = tmp_path / "run"
    _fails(capsys, ["pi", "train", f"--out={out}", *argv], *words)
    assert not out.exists()  # nothing written before validation


def test_cli_rejects_bad_files(tmp_path, capsys):
    toml = tmp_path / "bad.toml"
    toml.write_text("[model]\nn_hiden = 12\n")
    _fails(
        capsys,
        ["pi", "train", f"--out={tmp_path / 'r'}", f"--config={toml}"],
        "n_hiden",
    )
    toml.write_text("[optimizer]\nlr = 1\n")
    _fails(
        capsys,
        ["pi", "train", f"--out={tmp_path / 'r'}", f"--config={toml}"],
        "optimizer",
    )
    _fails(capsys, ["pi", "eval", str(tmp_path / "missing")], "missing")
    # a run directory whose checkpoint is missing, then corrupt
    run = tmp_path / "run"
    run.mkdir()
    hparams = model.hparams_for_variant("brain", CFG)
    settings = train.TrainSettings(batch_size=BATCH, chunk_steps=CHUNK)
    record = train.config_record(train.RunConfig(settings, CFG, TRAJ), hparams)
    (run / "config.json").write_text(json.dumps(record))
    _fails(capsys, ["pi", "eval", str(run)], "checkpoint.npz")
    _fails(
        capsys, ["pi", "train", f"--out={run}", "--resume", *CLI_SIZES], "checkpoint"
    )
    (run / "checkpoint.npz").write_bytes(b"not a zip file")
    config_before = (run / "config.json").read_bytes()
    _fails(capsys, ["pi", "eval", str(run)], "corrupt")
    _fails(capsys, ["pi", "train", f"--out={run}", *CLI_SIZES], "--resume")
    _fails(capsys, ["pi", "train", f"--out={run}", "--resume", *CLI_SIZES], "corrupt")
    assert (run / "checkpoint.npz").read_bytes() == b"not a zip file"  # left as it was
    assert (run / "config.json").read_bytes() == config_before
    (run / "config.json").write_text("{not json")
    _fails(capsys, ["pi", "eval", str(run)], "config.json")


def test_block_sampling_equals_sampling_every_step():
    """scan_steps draws several steps' batches in one vmapped call; the states and
    losses equal drawing each step's batch alone (blocks of 3 over 7 steps: two full
    blocks and a tail)."""
    small = PIConfig(n_hidden=8, n_place=16, loss_reduction="separate")
    hp = model.hparams_for_variant("brain", small)
    state0 = step.init_train_state(jax.random.key(0), small, hp)
    key = jax.random.key(5)

    def sample(step):
        return sample_trajectories(jax.random.fold_in(key, step), TRAJ, 8)

    def update(state, traj):
        state, loss, _ = step.update_on_batch(state, hp, small, traj)
        return state, loss

    def run(block):
        return jax.jit(
            lambda s: step.scan_steps(update, s, sample, 7, lambda st: st.step, block)
        )(state0)

    (state_b, losses_b), (state_1, losses_1) = run(3), run(1)
    assert losses_b.shape == (7,)
    np.testing.assert_allclose(losses_b, losses_1, rtol=1e-6)
    for a, b in zip(jax.tree.leaves(state_b), jax.tree.leaves(state_1), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)
    assert int(state_b.step) == 7


def test_ratemaps_bin_the_states_after_each_velocity_step():
    """``g_2 .. g_{T+1}`` at positions 1..T: T samples per trajectory, the start
    state (the start code's projection) left out, as the reference code maps."""
    from mpjax.pi import evaluate

    hparams = model.hparams_for_variant("rate", CFG)
    params = model.init(jax.random.key(0), CFG, hparams)
    sums, counts = evaluate.ratemap_batch(
        jax.random.key(1), params, hparams, CFG, TRAJ, 8, 4
    )
    assert float(counts.sum()) == 8 * TRAJ.n_steps
    traj = sample_trajectories(jax.random.key(1), TRAJ, 8)
    start = step.batch_targets(hparams, CFG, traj.position[:, 0])
    apply = jax.jit(model.apply, static_argnums=2)
    latent = apply(params, hparams, CFG, traj.velocity, start).latent
    np.testing.assert_allclose(float(sums.sum()), float(latent[:, 1:].sum()), rtol=1e-4)
