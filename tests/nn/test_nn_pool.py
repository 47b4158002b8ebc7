"""Pooling parity with float64 NumPy references, and max-pool gradients."""

import jax
import jax.numpy as jnp
import nn_np_reference as ref_np
import numpy as np

from mpjax.nn import pool


def _rand(seed, shape):
    return np.random.default_rng(seed).standard_normal(shape)


def test_max_pool_and_avg_pools_match_loops():
    x = _rand(6, (2, 7, 8, 3))
    y = pool.max_pool(jnp.asarray(x, jnp.float32), 3, stride=2, padding=1)
    xp = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=-np.inf)
    ref = np.stack(
        [
            np.stack(
                [
                    xp[:, 2 * i : 2 * i + 3, 2 * j : 2 * j + 3].max(axis=(1, 2))
                    for j in range(4)
                ],
                1,
            )
            for i in range(4)
        ],
        1,
    )
    assert y.shape == ref.shape == (2, 4, 4, 3)
    np.testing.assert_allclose(y, ref, rtol=1e-6)
    avg = pool.avg_pool(jnp.asarray(x, jnp.float32), 2)
    ref_avg = x[:, :6].reshape(2, 3, 2, 4, 2, 3).mean(axis=(2, 4))
    np.testing.assert_allclose(avg, ref_avg, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        pool.global_avg_pool(jnp.asarray(x, jnp.float32)),
        x.mean(axis=(1, 2)),
        rtol=1e-5,
        atol=1e-6,
    )
    # Adaptive pooling with PyTorch's bins [floor(i*H/o), ceil((i+1)*H/o)).
    ada = pool.adaptive_avg_pool(jnp.asarray(x, jnp.float32), (3, 5))
    ref_ada = np.zeros((2, 3, 5, 3))
    for i in range(3):
        for j in range(5):
            r0, r1 = (i * 7) // 3, -(-(i + 1) * 7 // 3)
            c0, c1 = (j * 8) // 5, -(-(j + 1) * 8 // 5)
            ref_ada[:, i, j] = x[:, r0:r1, c0:c1].mean(axis=(1, 2))
    np.testing.assert_allclose(ada, ref_ada, rtol=1e-5, atol=1e-6)


def test_max_pool_gradient_goes_to_first_max_and_forward_mode_works():
    """Overlapping 3x3/2 windows with many ties: the VJP equals the NumPy
    first-arg-max reference (PyTorch's rule); JVP and VJP are transposes."""
    x = np.round(_rand(14, (2, 7, 8, 3)))  # integers: lots of ties
    cot = _rand(15, (2, 4, 4, 3))
    tangent = _rand(16, x.shape)

    @jax.jit
    def both(x, cot, tangent):
        out, vjp = jax.vjp(lambda v: pool.max_pool(v, 3, 2, 1), x)
        _, jvp = jax.jvp(lambda v: pool.max_pool(v, 3, 2, 1), (x,), (tangent,))
        return out, vjp(cot)[0], jvp

    out, grad, jvp = both(*(jnp.asarray(a, jnp.float32) for a in (x, cot, tangent)))
    np.testing.assert_array_equal(out, ref_np.max_pool(x, 3, 2, 1))
    np.testing.assert_allclose(
        grad, ref_np.max_pool_grad(x, cot, 3, 2, 1), rtol=1e-6, atol=1e-6
    )
    np.testing.assert_allclose(
        np.sum(np.asarray(jvp) * cot), np.sum(np.asarray(grad) * tangent), rtol=1e-4
    )


def test_pool_gradients_under_jit():
    """max_pool routes the cotangent to each window's arg-max; avg_pool spreads it."""
    x = _rand(13, (1, 4, 4, 2))
    grad_max = jax.jit(jax.grad(lambda v: jnp.sum(pool.max_pool(v, 2))))(
        jnp.asarray(x, jnp.float32)
    )
    windows = (
        x.reshape(1, 2, 2, 2, 2, 2).transpose(0, 1, 3, 5, 2, 4).reshape(1, 2, 2, 2, 4)
    )
    expect = np.zeros_like(windows)
    np.put_along_axis(expect, windows.argmax(-1)[..., None], 1.0, axis=-1)
    expect = (
        expect.reshape(1, 2, 2, 2, 2, 2).transpose(0, 1, 4, 2, 5, 3).reshape(x.shape)
    )
    np.testing.assert_array_equal(grad_max, expect)
    grad_avg = jax.jit(jax.grad(lambda v: jnp.sum(pool.avg_pool(v, 2))))(
        jnp.asarray(x, jnp.float32)
    )
    np.testing.assert_allclose(grad_avg, 0.25, rtol=1e-6)
