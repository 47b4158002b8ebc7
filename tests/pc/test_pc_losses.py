"""Loss formulas against float64 NumPy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.pc import losses


def _log_softmax64(x):
    x = np.asarray(x, np.float64)
    m = x.max(-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(-1, keepdims=True))


@pytest.fixture
def example():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(4, 9)).astype(np.float32)
    target_logits = rng.normal(size=(4, 9)).astype(np.float32)
    hidden = rng.normal(size=(4, 5)).astype(np.float32)
    latent = rng.normal(size=(4, 5)).astype(np.float32)
    target = losses.GeoTarget(
        jnp.asarray(_log_softmax64(target_logits), jnp.float32), jnp.asarray(latent)
    )
    return logits, target_logits, hidden, latent, target


def test_image_loss_matches_numpy():
    rng = np.random.default_rng(1)
    pred = rng.uniform(size=(3, 4, 4, 3)).astype(np.float32)
    true = rng.uniform(size=(3, 4, 4, 3)).astype(np.float32)
    want = ((pred.astype(np.float64) - true) ** 2).mean(axis=(1, 2, 3)).sum()
    np.testing.assert_allclose(losses.image_loss(pred, true), want, rtol=1e-6)
    np.testing.assert_allclose(
        losses.per_frame_image_error(pred, true).sum(), want, rtol=1e-6
    )


def test_kl_both_directions(example):
    logits, target_logits, _, _, target = example
    lq = _log_softmax64(logits)
    lp = _log_softmax64(target_logits)
    paper = (np.exp(lq) * (lq - lp)).sum()  # KL(p_hat || p)
    forward = (np.exp(lp) * (lp - lq)).sum()  # KL(p || p_hat)
    np.testing.assert_allclose(
        losses.kl_loss(logits, target.log_prob, "paper"), paper, rtol=1e-5
    )
    np.testing.assert_allclose(
        losses.kl_loss(logits, target.log_prob, "forward"), forward, rtol=1e-5
    )
    # KL of a distribution to itself is zero
    assert abs(float(losses.kl_loss(target_logits, target.log_prob))) < 1e-5


def test_mse_and_grid_terms(example):
    logits, target_logits, hidden, latent, target = example
    q = np.exp(_log_softmax64(logits))
    p = np.exp(_log_softmax64(target_logits))
    place = ((q - p) ** 2).sum()
    grid = ((hidden.astype(np.float64) - latent) ** 2).mean(-1).sum()
    np.testing.assert_allclose(
        losses.geo_loss("mse", logits, hidden, target), place, rtol=1e-5
    )
    np.testing.assert_allclose(
        losses.geo_loss("mse-grid", logits, hidden, target, grid_weight=0.5),
        place + 0.5 * grid,
        rtol=1e-5,
    )


def test_collapsed_head_learns_only_under_forward_kl():
    # A head saturated on one cell of a wide target: KL(p_hat || p) is large but its
    # gradient vanishes; KL(p || p_hat) still pulls the head towards the target.
    code = np.zeros((1, 50))
    code[0, 20:30] = 0.1
    target = losses.log_prob_from_code(jnp.asarray(code, jnp.float32))
    logits = jnp.zeros((1, 50)).at[0, 25].set(40.0)
    for direction, grad_small in (("paper", True), ("forward", False)):
        value, grad = jax.value_and_grad(losses.kl_loss)(logits, target, direction)
        assert float(value) > 1.0
        assert (float(jnp.abs(grad).max()) < 1e-6) == grad_small, direction


def test_targets_get_no_gradient(example):
    logits, _, hidden, _, target = example
    for kind in losses.GEO_LOSSES:
        g = jax.grad(lambda t, k=kind: losses.geo_loss(k, logits, hidden, t))(target)
        assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree_util.tree_leaves(g))


def test_log_prob_from_code_handles_zeros():
    code = jnp.asarray([[0.5, 0.5, 0.0, 0.0]])
    logp = losses.log_prob_from_code(code)
    assert bool(jnp.all(jnp.isfinite(logp)))
    np.testing.assert_allclose(jnp.exp(logp).sum(-1), 1.0, rtol=1e-6)
    # finite KL to a code with exact zeros
    assert np.isfinite(float(losses.kl_loss(jnp.zeros((1, 4)), logp, "paper")))
