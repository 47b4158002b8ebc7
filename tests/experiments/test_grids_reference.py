"""experiments/grids_reference.py: the reference's weights (PyTorch layout, 512 random
cells) put into mpjax's padded 529-cell rate model compute the reference's equations."""

import dataclasses
import importlib

import jax
import numpy as np
import pytest

from mpjax.motion import sample_trajectories
from mpjax.pi import model, step

N, T, B = 8, 6, 3


def _module():
    return importlib.import_module("experiments.grids_reference")


def _reference_logits(w, centres, velocity, position, sigma=0.12):
    """Sorscher et al.'s forward (softmax DoG, shift, linear h0, ReLU RNN), float64."""

    def code(pos):
        d2 = ((pos[..., None, :] - centres) ** 2).sum(-1)

        def softmax(z):
            e = np.exp(z - z.max(-1, keepdims=True))
            return e / e.sum(-1, keepdims=True)

        u = softmax(-d2 / (2 * sigma**2)) - softmax(-d2 / (4 * sigma**2))
        u = u - u.min(-1, keepdims=True)
        return u / u.sum(-1, keepdims=True)

    h = code(position[:, 0]) @ w["encoder.weight"].T
    logits = []
    for t in range(velocity.shape[1]):
        h = np.maximum(
            velocity[:, t] @ w["RNN.weight_ih_l0"].T + h @ w["RNN.weight_hh_l0"].T, 0
        )
        logits.append(h @ w["decoder.weight"].T)
    return np.stack(logits, 1)


def test_reference_weights_in_mpjax_give_the_reference_logits():
    gr = _module()
    rng = np.random.default_rng(0)
    n_p = gr.N_PLACE
    w = {
        "encoder.weight": rng.normal(size=(N, n_p)) / np.sqrt(n_p),
        "RNN.weight_ih_l0": rng.normal(size=(N, 2)) * 20,
        "RNN.weight_hh_l0": rng.normal(size=(N, N)) / np.sqrt(N),
        "decoder.weight": rng.normal(size=(n_p, N)) / np.sqrt(N),
    }
    w = {k: v.astype(np.float32) for k, v in w.items()}
    centres = rng.uniform(-1.1, 1.1, (n_p, 2)).astype(np.float32)
    params, hp, cfg, traj_cfg = gr.mpjax_model(w, centres, N)
    assert cfg.n_place == 529 and float(hp.place_mask.sum()) == n_p
    traj = sample_trajectories(
        jax.random.key(1), dataclasses.replace(traj_cfg, n_steps=T), B
    )
    start = step.batch_targets(hp, cfg, traj.position[:, 0])
    out = jax.jit(model.apply, static_argnums=2)(params, hp, cfg, traj.velocity, start)
    got = np.asarray(out.logits)
    want = _reference_logits(
        {k: v.astype(np.float64) for k, v in w.items()},
        centres.astype(np.float64),
        np.asarray(traj.velocity, np.float64),
        np.asarray(traj.position, np.float64),
    )
    np.testing.assert_allclose(got[..., :n_p], want, rtol=1e-4, atol=1e-5)
    assert np.all(np.isneginf(got[..., n_p:]))  # the padded slots are never decoded


def test_centres_seed_draws_the_reference_way_with_another_seed():
    """Seed 0 is the reference's own draw (512 x, then 512 y, uniform over the 2.2 m
    box); another seed draws another sample over the same box."""
    m = _module()
    rng = np.random.RandomState(0)
    x, y = rng.uniform(-1.1, 1.1, 512), rng.uniform(-1.1, 1.1, 512)
    np.testing.assert_allclose(m.reference_centres(), np.stack([x, y], -1), atol=1e-6)
    other = m.reference_centres(1)
    assert other.shape == (512, 2) and np.abs(other).max() <= 1.1
    assert not np.allclose(other, m.reference_centres())


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--centres-seed", "-1", "--trainer", "mpjax"], "--centres-seed must be >= 0"),
        (["--centres-seed", "1"], "--centres-seed 1 needs --trainer mpjax"),
    ],
)
def test_bad_centres_seed_exits_2(tmp_path, capsys, argv, words):
    m = _module()
    out = tmp_path / "work"
    args = ["--reference-code", str(tmp_path), "--smoke", "--out", str(out), *argv]
    assert m.main(args) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()


def test_a_run_resumes_only_on_its_own_centres(tmp_path, capsys):
    """A work folder trained on one centres seed refuses another (exit 2), and
    keeps its checkpoint."""
    m = _module()
    work = tmp_path / "work"
    work.mkdir()
    (work / "checkpoint.npz").write_bytes(b"kept")
    (work / "centres.json").write_text('{"centres_seed": 1}')
    args = ["--reference-code", str(tmp_path), "--smoke", "--trainer", "mpjax"]
    assert m.main([*args, "--out", str(work), "--centres-seed", "2"]) == 2
    assert "holds a run on centres seed 1, not --centres-seed 2" in (
        capsys.readouterr().err
    )
    assert (work / "checkpoint.npz").read_bytes() == b"kept"
