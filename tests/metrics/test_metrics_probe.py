"""The position probe learns position from a noisy nonlinear code of it."""

import jax
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.metrics import probe
from mpjax.nn import conv

SMALL = probe.ProbeConfig(conv_channels=8, hidden=64, steps=150, batch_size=128)
FAST = probe.ProbeHParams(learning_rate=3e-3)


def place_code(key_seed, n, n_cells=16):
    rng = np.random.default_rng(key_seed)
    pos = rng.uniform(0, 2, size=(n, 2)).astype(np.float32)
    centres = rng.uniform(0, 2, size=(n_cells, 2))
    d2 = ((pos[:, None, :] - centres[None]) ** 2).sum(-1)
    code = np.exp(-d2 / (2 * 0.4**2)) + 0.05 * rng.normal(size=d2.shape)
    return pos, code.astype(np.float32)


def test_probe_learns_position_on_held_out_split():
    pos, code = place_code(0, 1000)
    code = code.reshape(-1, 2, 2, 4)  # a C x H x W-like latent, NHWC
    train, test = probe.train_test_split(jax.random.key(0), len(pos), 0.2, block=5)
    assert len(np.intersect1d(train, test)) == 0 and len(train) + len(test) == len(pos)
    out = probe.evaluate_probe(
        jax.random.key(1),
        code[train],
        pos[train],
        code[test],
        pos[test],
        config=SMALL,
        hparams=FAST,
        radius=0.2,
        bounds=(0.0, 2.0, 0.0, 2.0),
        n_bins=4,
    )
    mean_err, baseline = float(out["mean_error_m"]), float(out["baseline_mean_error_m"])
    assert mean_err < 0.3 * baseline, (mean_err, baseline)
    assert float(out["fraction_within"]) > 0.5
    losses = np.asarray(out["train_loss"])
    assert losses[-20:].mean() < 0.2 * losses[:5].mean()
    assert out["heatmap"].shape == (4, 4) and np.all(np.isfinite(out["heatmap"]))
    assert out["predicted"].shape == (len(test), 2)


def test_probe_shapes_for_vector_and_map_latents():
    for shape, has_conv in (((16,), False), ((5, 6, 3), True)):
        params = probe.probe_init(jax.random.key(0), shape, SMALL)
        assert ("conv" in params) == has_conv
        x = jax.ShapeDtypeStruct((7, *shape), np.float32)
        y = jax.eval_shape(lambda p, x: probe.probe_apply(p, x, SMALL), params, x)
        assert y.shape == (7, 2)


def test_probe_convolution_equals_the_conv_layer():
    """The probe's matmul form of the 'SAME' convolution is mpjax.nn.conv.conv2d."""
    x = np.random.default_rng(0).normal(size=(3, 5, 6, 4)).astype(np.float32)
    for k in (1, 3, 5):
        params = conv.conv2d_init(jax.random.key(k), 4, 7, k)
        np.testing.assert_allclose(
            probe._conv_same(params, x),
            conv.conv2d(params, x, padding=k // 2),
            rtol=1e-5,
            atol=1e-5,
        )


def test_probe_rejects_bad_input():
    pos, code = place_code(1, 40)
    with pytest.raises(UserError, match="positions"):
        probe.evaluate_probe(jax.random.key(0), code, pos[:30], code, pos, config=SMALL)
    with pytest.raises(UserError, match="differ in shape"):
        probe.evaluate_probe(
            jax.random.key(0), code, pos, code[:, :8], pos, config=SMALL
        )
    bad = code.copy()
    bad[0, 0] = np.nan
    with pytest.raises(UserError, match="NaN"):
        probe.evaluate_probe(jax.random.key(0), bad, pos, code, pos, config=SMALL)


def test_batched_probes_equal_one_probe_per_state():
    """S probes in one program: per state, the numbers of the single-probe function."""
    cfg = probe.ProbeConfig(conv_channels=4, hidden=16, steps=30, batch_size=32)
    states = [place_code(seed, 120) for seed in (2, 3, 4)]
    code = np.stack([c.reshape(-1, 2, 2, 4) for _, c in states])  # [S, N, 2, 2, 4]
    pos = np.stack([p for p, _ in states])  # [S, N, 2]

    def keys():  # fresh keys per call (the key-reuse checker)
        return jax.random.split(jax.random.key(5), len(states))

    train, test = slice(0, 90), slice(90, None)
    batched = probe.evaluate_probes(
        keys(),
        code[:, train],
        pos[:, train],
        code[:, test],
        pos[:, test],
        config=cfg,
        hparams=FAST,
        n_bins=4,
    )
    assert len(batched) == len(states)
    for s, result in enumerate(batched):
        single = probe.evaluate_probe(
            keys()[s],
            code[s, train],
            pos[s, train],
            code[s, test],
            pos[s, test],
            config=cfg,
            hparams=FAST,
            n_bins=4,
        )
        assert result.keys() == single.keys()
        assert result["bounds"] == single["bounds"]
        for name in ("predicted", "errors", "train_loss", "heatmap", "mean_error_m"):
            np.testing.assert_allclose(
                result[name], single[name], rtol=1e-5, atol=1e-6, err_msg=name
            )
        for name in ("median_error_m", "fraction_within", "baseline_mean_error_m"):
            np.testing.assert_allclose(result[name], single[name], rtol=1e-5)
    # different states (own latents and keys) give different probes
    assert not np.allclose(batched[0]["train_loss"], batched[1]["train_loss"])
    with pytest.raises(UserError, match="same shapes"):
        probe.evaluate_probes(
            keys()[:2],
            [code[0, :90], code[1, :80]],
            [pos[0, :90], pos[1, :80]],
            code[:2, test],
            pos[:2, test],
            config=cfg,
        )
