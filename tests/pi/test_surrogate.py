"""Surrogate spikes: the forward pass is an exact step, the backward its formula."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.pi.surrogate import SURROGATES, spike, surrogate_grad


def reference_grad(x, slope, shape):
    x = np.asarray(x, np.float64)
    if shape == "fast_sigmoid":
        return 1.0 / (1.0 + slope * np.abs(x)) ** 2
    if shape == "triangle":
        return np.maximum(0.0, 1.0 - slope * np.abs(x))
    return 1.0 / (1.0 + (np.pi / 2 * slope * x) ** 2)


X = jnp.array([-2.0, -0.3, -1e-7, 0.0, 1e-7, 0.05, 0.7, 3.0], jnp.float32)


@pytest.mark.parametrize("shape", SURROGATES)
def test_forward_is_exact_heaviside(shape):
    out = spike(X, jnp.float32(5.0), shape)
    np.testing.assert_array_equal(out, (np.asarray(X) >= 0).astype(np.float32))
    assert out.dtype == X.dtype


@pytest.mark.parametrize("shape", SURROGATES)
@pytest.mark.parametrize("slope", [0.5, 5.0, 25.0])
def test_backward_matches_formula(shape, slope):
    grad = jax.grad(lambda x: jnp.sum(spike(x, jnp.float32(slope), shape) * 2.0))(X)
    np.testing.assert_allclose(grad, 2.0 * reference_grad(X, slope, shape), rtol=1e-5)
    np.testing.assert_allclose(
        surrogate_grad(X, slope, shape), reference_grad(X, slope, shape), rtol=1e-5
    )


def test_slope_is_array_valued_sweepable_and_gets_no_gradient():
    def loss(x, slope):
        return jnp.sum(spike(x, slope, "fast_sigmoid"))

    slopes = jnp.array([1.0, 10.0])
    grads = jax.jit(jax.vmap(jax.grad(loss), in_axes=(None, 0)))(X, slopes)
    for g, s in zip(grads, (1.0, 10.0), strict=True):
        np.testing.assert_allclose(g, reference_grad(X, s, "fast_sigmoid"), rtol=1e-5)
    assert float(jax.grad(loss, argnums=1)(X, jnp.float32(3.0))) == 0.0


def test_jvp_and_vjp_agree():
    slope = jnp.float32(4.0)
    tangent = jnp.linspace(-1, 1, X.size)
    _, jvp = jax.jvp(lambda x: spike(x, slope), (X,), (tangent,))
    _, vjp_fn = jax.vjp(lambda x: spike(x, slope), X)
    (vjp,) = vjp_fn(tangent)
    np.testing.assert_allclose(jvp, vjp, rtol=1e-6)
