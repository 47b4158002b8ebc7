"""BatchNorm and LayerNorm against float64 NumPy formulas."""

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.nn import norm

RTOL, ATOL = 1e-4, 1e-5


def _rand(seed, shape):
    return np.random.default_rng(seed).standard_normal(shape)


def test_batch_norm_train_eval_and_running_stats():
    params, state = norm.batch_norm_init(4)
    params = {
        "scale": jnp.asarray([1.0, 2.0, 0.5, -1.0]),
        "bias": jnp.asarray([0.0, 1.0, -1.0, 0.5]),
    }
    x = 3.0 + 2.0 * _rand(7, (5, 3, 2, 4))
    y, new_state = norm.batch_norm(params, state, jnp.asarray(x, jnp.float32), True)
    mean = x.mean(axis=(0, 1, 2))
    var = x.var(axis=(0, 1, 2))
    n = 5 * 3 * 2
    ref = (x - mean) / np.sqrt(var + 1e-5) * np.asarray(params["scale"]) + np.asarray(
        params["bias"]
    )
    np.testing.assert_allclose(y, ref, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(new_state["mean"], 0.9 * 0 + 0.1 * mean, rtol=1e-5)
    np.testing.assert_allclose(
        new_state["var"], 0.9 * 1 + 0.1 * var * n / (n - 1), rtol=1e-5
    )
    # Eval uses the running stats and leaves them untouched.
    y_eval, same = norm.batch_norm(
        params, new_state, jnp.asarray(x, jnp.float32), False
    )
    ref_eval = (x - np.asarray(new_state["mean"])) / np.sqrt(
        np.asarray(new_state["var"]) + 1e-5
    ) * np.asarray(params["scale"]) + np.asarray(params["bias"])
    np.testing.assert_allclose(y_eval, ref_eval, rtol=RTOL, atol=ATOL)
    assert same is new_state


def test_batch_norm_eval_converges_to_train_on_a_fixed_batch():
    """Train/eval consistency: after many train steps on one batch the running stats
    equal the batch stats (up to the unbiased factor), so eval ~ train output."""
    params, state = norm.batch_norm_init(3)
    x = jnp.asarray(1.0 + 4.0 * _rand(8, (4096, 3)), jnp.float32)
    y_train, _ = norm.batch_norm(params, state, x, True)

    def step(state, _):
        return norm.batch_norm(params, state, x, True)[1], None

    state, _ = jax.lax.scan(step, state, None, length=200)
    y_eval, _ = norm.batch_norm(params, state, x, False)
    np.testing.assert_allclose(y_eval, y_train, rtol=1e-3, atol=1e-3)


def test_batch_norm_axis_name_matches_full_batch():
    params, state = norm.batch_norm_init(2)
    x = jnp.asarray(_rand(9, (4, 6, 2)), jnp.float32)
    full, full_state = norm.batch_norm(params, state, x.reshape(24, 2), True)
    sharded, sharded_state = jax.vmap(
        lambda xs: norm.batch_norm(params, state, xs, True, axis_name="d"),
        axis_name="d",
    )(x)
    np.testing.assert_allclose(sharded.reshape(24, 2), full, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sharded_state["var"][0], full_state["var"], rtol=1e-5)


def test_layer_norm_matches_numpy_and_is_per_row():
    params = {
        "scale": jnp.asarray(_rand(10, (6,)), jnp.float32),
        "bias": jnp.asarray(_rand(11, (6,)), jnp.float32),
    }
    x = _rand(12, (3, 4, 6))
    ref = (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, keepdims=True) + 1e-5)
    ref = ref * np.asarray(params["scale"]) + np.asarray(params["bias"])
    y = norm.layer_norm(params, jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(y, ref, rtol=RTOL, atol=ATOL)
    x2 = x.copy()
    x2[:, 3] += 100.0
    y2 = norm.layer_norm(params, jnp.asarray(x2, jnp.float32))
    np.testing.assert_array_equal(y2[:, :3], y[:, :3])
