"""Dense layer parity with a float64 NumPy reference."""

import jax.numpy as jnp
import numpy as np

from mpjax.nn import dense

RTOL, ATOL = 1e-4, 1e-5


def _rand(seed, shape):
    return np.random.default_rng(seed).standard_normal(shape)


def _params(seed, kernel_shape, bias=True):
    """Float32 weights drawn with NumPy (parity tests need no JAX RNG compiles)."""
    params = {"w": jnp.asarray(0.3 * _rand(seed, kernel_shape), jnp.float32)}
    if bias:
        params["b"] = jnp.asarray(_rand(seed + 100, kernel_shape[-1:]), jnp.float32)
    return params


def test_dense_matches_numpy():
    params = _params(0, (50, 7))
    x = _rand(5, (3, 50))
    ref = x @ np.asarray(params["w"], np.float64) + np.asarray(params["b"], np.float64)
    np.testing.assert_allclose(
        dense.dense(params, jnp.asarray(x, jnp.float32)), ref, rtol=RTOL, atol=ATOL
    )
