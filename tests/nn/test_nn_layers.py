"""Layer parity with float64 NumPy references (explicit-loop definitions)."""

import functools

import jax
import jax.numpy as jnp
import nn_np_reference as ref_np
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.nn import layers

RTOL, ATOL = 1e-4, 1e-5


def _rand(seed, shape):
    return np.random.default_rng(seed).standard_normal(shape)


def _key(seed):
    """RBG keys: their RNG compiles in a fraction of threefry's time on a busy CPU."""
    return jax.random.key(seed, impl="rbg")


def _params(seed, kernel_shape, bias=True):
    """Float32 weights drawn with NumPy (parity tests need no JAX RNG compiles)."""
    params = {"w": jnp.asarray(0.3 * _rand(seed, kernel_shape), jnp.float32)}
    if bias:
        params["b"] = jnp.asarray(_rand(seed + 100, kernel_shape[-1:]), jnp.float32)
    return params


@pytest.mark.parametrize(
    "stride,pad,kernel,bias,dilation",
    [(1, 1, 3, True, 1), (2, 3, 7, False, 1), (2, 0, 1, False, 1), (1, 2, 3, True, 2)],
)
def test_conv2d_matches_loops(stride, pad, kernel, bias, dilation):
    params = _params(0, (kernel, kernel, 3, 5), bias)
    x = _rand(1, (2, 9, 8, 3))
    y = layers.conv2d(params, jnp.asarray(x, jnp.float32), stride, pad, dilation)
    ref = ref_np.conv2d(
        x,
        np.asarray(params["w"], np.float64),
        np.asarray(params["b"], np.float64) if bias else None,
        stride,
        pad,
        dilation,
    )
    assert y.shape == ref.shape
    np.testing.assert_allclose(np.asarray(y), ref, rtol=RTOL, atol=ATOL)


def test_grouped_conv2d_is_per_group_conv():
    params = _params(0, (3, 3, 2, 6))  # 4 input channels in 2 groups of 2 -> 6 outputs
    x = _rand(1, (2, 6, 5, 4))
    y = layers.conv2d(params, jnp.asarray(x, jnp.float32), 1, 1, groups=2)
    w = np.asarray(params["w"], np.float64)
    b = np.asarray(params["b"], np.float64)
    ref = np.concatenate(
        [
            ref_np.conv2d(
                x[..., 2 * g : 2 * g + 2],
                w[..., 3 * g : 3 * g + 3],
                b[3 * g : 3 * g + 3],
                1,
                1,
            )
            for g in range(2)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(y, ref, rtol=RTOL, atol=ATOL)


def test_conv2d_same_valid_padding_shapes():
    params = _params(0, (3, 3, 2, 4))
    x = jnp.ones((1, 7, 6, 2))
    assert layers.conv2d(params, x, padding="SAME").shape == (1, 7, 6, 4)
    assert layers.conv2d(params, x, padding="valid").shape == (1, 5, 4, 4)
    # 'SAME' with stride 1 and odd kernel is symmetric padding 1.
    np.testing.assert_allclose(
        layers.conv2d(params, x, padding="SAME"),
        layers.conv2d(params, x, padding=1),
        rtol=1e-6,
    )
    with pytest.raises(UserError, match="padding"):
        layers.conv2d(params, x, padding="full")


@pytest.mark.parametrize(
    "stride,pad,output_padding,kernel,dilation",
    [
        (2, 1, 1, 3, 1),
        (2, 3, 1, 7, 1),
        (2, 0, 1, 1, 1),
        (1, 1, 0, 3, 1),
        (3, 2, 2, 4, 1),
        (2, 1, 0, 3, 2),
        (2, 3, 0, 3, 1),
    ],
)
def test_conv_transpose2d_matches_scatter(
    stride, pad, output_padding, kernel, dilation
):
    params = _params(0, (kernel, kernel, 4, 3))
    x = _rand(2, (2, 5, 4, 4))
    y = layers.conv_transpose2d(
        params, jnp.asarray(x, jnp.float32), stride, pad, output_padding, dilation
    )
    ref = ref_np.conv_transpose2d(
        x,
        np.asarray(params["w"], np.float64),
        np.asarray(params["b"], np.float64),
        stride,
        pad,
        output_padding,
        dilation,
    )
    assert y.shape == ref.shape
    assert y.shape[1] == layers.conv_transpose_output_size(
        5, kernel, stride, pad, output_padding, dilation
    )
    np.testing.assert_allclose(np.asarray(y), ref, rtol=RTOL, atol=ATOL)


def test_conv_transpose_mirrors_stride2_conv_shape_and_is_its_adjoint():
    """k3/s2/p1/op1 inverts the shape of a k3/s2/p1 conv, and is its linear adjoint
    (transposed conv with the same kernel = vjp of the conv)."""
    conv = _params(0, (3, 3, 3, 6), bias=False)
    x = jnp.asarray(_rand(3, (2, 8, 8, 3)), jnp.float32)
    y, vjp = jax.vjp(lambda v: layers.conv2d(conv, v, 2, 1), x)
    assert y.shape == (2, 4, 4, 6)
    cot = jnp.asarray(_rand(4, y.shape), jnp.float32)
    # The transposed conv reads 6 channels and writes 3: kernel [kh, kw, 6, 3].
    tconv = {"w": jnp.swapaxes(conv["w"], 2, 3)}
    back = layers.conv_transpose2d(tconv, cot, 2, 1, output_padding=1)
    assert back.shape == x.shape
    np.testing.assert_allclose(back, vjp(cot)[0], rtol=1e-4, atol=1e-5)
    with pytest.raises(UserError, match="output_padding"):
        layers.conv_transpose2d(tconv, cot, 2, 1, output_padding=2)


def test_dense_and_torch_default_init_bounds():
    params = _params(0, (50, 7))
    x = _rand(5, (3, 50))
    ref = x @ np.asarray(params["w"], np.float64) + np.asarray(params["b"], np.float64)
    np.testing.assert_allclose(
        layers.dense(params, jnp.asarray(x, jnp.float32)), ref, rtol=RTOL, atol=ATOL
    )

    specs = (  # one materialize: two flat RNG draws for all four layers
        layers.dense_spec(50, 7),
        layers.conv2d_spec(8, 16, 3),
        layers.conv_transpose2d_spec(16, 8, 3),
        layers.conv2d_spec(64, 128, 3, init="kaiming_normal_fan_out"),
    )
    all_inits = jax.jit(functools.partial(layers.materialize, tree=specs))
    dense, conv, tconv, normal = all_inits(_key(0))
    bound = 1 / np.sqrt(50)
    for leaf in (dense["w"], dense["b"]):
        assert 0.9 * bound < float(jnp.max(jnp.abs(leaf))) <= bound
    # conv: fan_in = kh * kw * in; conv-transpose: fan_in = kh * kw * out (as PyTorch).
    for leaf in (conv["w"], tconv["w"]):
        assert 0.95 / np.sqrt(72) < float(jnp.max(jnp.abs(leaf))) <= 1 / np.sqrt(72)
    assert tconv["w"].shape == (3, 3, 16, 8)
    np.testing.assert_allclose(np.std(normal["w"]), np.sqrt(2 / (9 * 128)), rtol=0.02)
    np.testing.assert_array_equal(normal["b"], 0.0)


def test_max_pool_and_avg_pools_match_loops():
    x = _rand(6, (2, 7, 8, 3))
    y = layers.max_pool(jnp.asarray(x, jnp.float32), 3, stride=2, padding=1)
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
    avg = layers.avg_pool(jnp.asarray(x, jnp.float32), 2)
    ref_avg = x[:, :6].reshape(2, 3, 2, 4, 2, 3).mean(axis=(2, 4))
    np.testing.assert_allclose(avg, ref_avg, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        layers.global_avg_pool(jnp.asarray(x, jnp.float32)),
        x.mean(axis=(1, 2)),
        rtol=1e-5,
        atol=1e-6,
    )
    # Adaptive pooling with PyTorch's bins [floor(i*H/o), ceil((i+1)*H/o)).
    ada = layers.adaptive_avg_pool(jnp.asarray(x, jnp.float32), (3, 5))
    ref_ada = np.zeros((2, 3, 5, 3))
    for i in range(3):
        for j in range(5):
            r0, r1 = (i * 7) // 3, -(-(i + 1) * 7 // 3)
            c0, c1 = (j * 8) // 5, -(-(j + 1) * 8 // 5)
            ref_ada[:, i, j] = x[:, r0:r1, c0:c1].mean(axis=(1, 2))
    np.testing.assert_allclose(ada, ref_ada, rtol=1e-5, atol=1e-6)


def test_batch_norm_train_eval_and_running_stats():
    params, state = layers.batch_norm_init(4)
    params = {
        "scale": jnp.asarray([1.0, 2.0, 0.5, -1.0]),
        "bias": jnp.asarray([0.0, 1.0, -1.0, 0.5]),
    }
    x = 3.0 + 2.0 * _rand(7, (5, 3, 2, 4))
    y, new_state = layers.batch_norm(params, state, jnp.asarray(x, jnp.float32), True)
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
    y_eval, same = layers.batch_norm(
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
    params, state = layers.batch_norm_init(3)
    x = jnp.asarray(1.0 + 4.0 * _rand(8, (4096, 3)), jnp.float32)
    y_train, _ = layers.batch_norm(params, state, x, True)

    def step(state, _):
        return layers.batch_norm(params, state, x, True)[1], None

    state, _ = jax.lax.scan(step, state, None, length=200)
    y_eval, _ = layers.batch_norm(params, state, x, False)
    np.testing.assert_allclose(y_eval, y_train, rtol=1e-3, atol=1e-3)


def test_batch_norm_axis_name_matches_full_batch():
    params, state = layers.batch_norm_init(2)
    x = jnp.asarray(_rand(9, (4, 6, 2)), jnp.float32)
    full, full_state = layers.batch_norm(params, state, x.reshape(24, 2), True)
    sharded, sharded_state = jax.vmap(
        lambda xs: layers.batch_norm(params, state, xs, True, axis_name="d"),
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
    y = layers.layer_norm(params, jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(y, ref, rtol=RTOL, atol=ATOL)
    x2 = x.copy()
    x2[:, 3] += 100.0
    y2 = layers.layer_norm(params, jnp.asarray(x2, jnp.float32))
    np.testing.assert_array_equal(y2[:, :3], y[:, :3])


def test_dropout_scaling_and_eval_identity():
    x = jnp.ones((20000,))
    y = layers.dropout(_key(0), x, 0.25, train=True)
    kept = np.asarray(y) > 0
    assert abs(kept.mean() - 0.75) < 0.02
    np.testing.assert_allclose(np.asarray(y)[kept], 1 / 0.75, rtol=1e-6)
    assert layers.dropout(_key(1), x, 0.25, train=False) is x


def test_max_pool_gradient_goes_to_first_max_and_forward_mode_works():
    """Overlapping 3x3/2 windows with many ties: the VJP equals the NumPy
    first-arg-max reference (PyTorch's rule); JVP and VJP are transposes."""
    x = np.round(_rand(14, (2, 7, 8, 3)))  # integers: lots of ties
    cot = _rand(15, (2, 4, 4, 3))
    tangent = _rand(16, x.shape)

    @jax.jit
    def both(x, cot, tangent):
        out, vjp = jax.vjp(lambda v: layers.max_pool(v, 3, 2, 1), x)
        _, jvp = jax.jvp(lambda v: layers.max_pool(v, 3, 2, 1), (x,), (tangent,))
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
    grad_max = jax.jit(jax.grad(lambda v: jnp.sum(layers.max_pool(v, 2))))(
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
    grad_avg = jax.jit(jax.grad(lambda v: jnp.sum(layers.avg_pool(v, 2))))(
        jnp.asarray(x, jnp.float32)
    )
    np.testing.assert_allclose(grad_avg, 0.25, rtol=1e-6)
