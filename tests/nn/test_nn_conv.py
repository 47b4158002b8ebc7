"""Convolution parity with float64 NumPy references (explicit-loop definitions)."""

import jax
import jax.numpy as jnp
import nn_np_reference as ref_np
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.nn import conv

RTOL, ATOL = 1e-4, 1e-5


def _rand(seed, shape):
    return np.random.default_rng(seed).standard_normal(shape)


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
    y = conv.conv2d(params, jnp.asarray(x, jnp.float32), stride, pad, dilation)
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
    y = conv.conv2d(params, jnp.asarray(x, jnp.float32), 1, 1, groups=2)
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
    assert conv.conv2d(params, x, padding="SAME").shape == (1, 7, 6, 4)
    assert conv.conv2d(params, x, padding="valid").shape == (1, 5, 4, 4)
    # 'SAME' with stride 1 and odd kernel is symmetric padding 1.
    np.testing.assert_allclose(
        conv.conv2d(params, x, padding="SAME"),
        conv.conv2d(params, x, padding=1),
        rtol=1e-6,
    )
    with pytest.raises(UserError, match="padding"):
        conv.conv2d(params, x, padding="full")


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
    y = conv.conv_transpose2d(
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
    assert y.shape[1] == conv.conv_transpose_output_size(
        5, kernel, stride, pad, output_padding, dilation
    )
    np.testing.assert_allclose(np.asarray(y), ref, rtol=RTOL, atol=ATOL)


def test_conv_transpose_mirrors_stride2_conv_shape_and_is_its_adjoint():
    """k3/s2/p1/op1 inverts the shape of a k3/s2/p1 conv, and is its linear adjoint
    (transposed conv with the same kernel = vjp of the conv)."""
    kernel = _params(0, (3, 3, 3, 6), bias=False)
    x = jnp.asarray(_rand(3, (2, 8, 8, 3)), jnp.float32)
    y, vjp = jax.vjp(lambda v: conv.conv2d(kernel, v, 2, 1), x)
    assert y.shape == (2, 4, 4, 6)
    cot = jnp.asarray(_rand(4, y.shape), jnp.float32)
    # The transposed conv reads 6 channels and writes 3: kernel [kh, kw, 6, 3].
    tconv = {"w": jnp.swapaxes(kernel["w"], 2, 3)}
    back = conv.conv_transpose2d(tconv, cot, 2, 1, output_padding=1)
    assert back.shape == x.shape
    np.testing.assert_allclose(back, vjp(cot)[0], rtol=1e-4, atol=1e-5)
    with pytest.raises(UserError, match="output_padding"):
        conv.conv_transpose2d(tconv, cot, 2, 1, output_padding=2)


# --------------------------------------------------------------------------------------
# The matmul formulation (patches @ kernel) against lax.conv, float64
# --------------------------------------------------------------------------------------


def _values_and_grads(fn, params, x, impl):
    """``(y, d<y, cot>/dparams, d<y, cot>/dx)`` of ``fn(params, x, impl)`` (one jit:
    eager dispatch of a 7x7 kernel's 49 slices is slower than compiling them)."""
    y = jax.eval_shape(lambda p, v: fn(p, v, impl), params, x)
    cot = jnp.asarray(_rand(7, y.shape))

    def run(p, v):
        y, vjp = jax.vjp(lambda p, v: fn(p, v, impl), p, v)
        return y, *vjp(cot)

    return jax.jit(run)(params, x)


def _assert_same_as_xla(fn, params, x):
    ours = _values_and_grads(fn, params, x, "matmul")
    xla = _values_and_grads(fn, params, x, "xla")
    assert ours[0].shape == xla[0].shape
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(xla), strict=True):
        assert a.dtype == jnp.float64
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("kernel", [1, 3, 7])
@pytest.mark.parametrize("pad", [0, 1, 3])
def test_matmul_conv2d_equals_xla_values_and_grads(stride, kernel, pad):
    with jax.enable_x64(True):
        params = {"w": jnp.asarray(_rand(0, (kernel, kernel, 3, 5)))}
        params["b"] = jnp.asarray(_rand(1, (5,)))
        x = jnp.asarray(_rand(2, (2, 9, 8, 3)))

        def fn(p, v, impl):
            return conv.conv2d(p, v, stride, pad, impl=impl)

        _assert_same_as_xla(fn, params, x)


@pytest.mark.parametrize("padding,dilation", [("SAME", 1), ("VALID", 1), (2, 2)])
def test_matmul_conv2d_string_padding_and_dilation(padding, dilation):
    with jax.enable_x64(True):
        params = {"w": jnp.asarray(_rand(0, (3, 3, 2, 4)))}
        x = jnp.asarray(_rand(2, (2, 8, 7, 2)))

        def fn(p, v, impl):
            return conv.conv2d(p, v, 2, padding, dilation, impl=impl)

        _assert_same_as_xla(fn, params, x)


@pytest.mark.parametrize(
    "kernel,stride,pad,output_padding,dilation",
    [
        (3, 2, 1, 1, 1),
        (2, 2, 0, 0, 1),
        (1, 2, 0, 1, 1),
        (7, 2, 3, 1, 1),
        (3, 2, 3, 0, 1),
    ]
    + [(3, 2, 1, 0, 2), (3, 1, 1, 0, 1)],
)
def test_matmul_conv_transpose2d_equals_xla_values_and_grads(
    kernel, stride, pad, output_padding, dilation
):
    """The decoder's transposed convs (k3/s2/p1/op1, 1x1/s2/op1, 7x7/s2/p3/op1), k2/s2,
    a crop (p > k - 1) and a dilated kernel."""
    with jax.enable_x64(True):
        params = {"w": jnp.asarray(_rand(0, (kernel, kernel, 4, 3)))}
        params["b"] = jnp.asarray(_rand(1, (3,)))
        x = jnp.asarray(_rand(2, (2, 5, 4, 4)))

        def fn(p, v, impl):
            return conv.conv_transpose2d(
                p, v, stride, pad, output_padding, dilation, impl=impl
            )

        _assert_same_as_xla(fn, params, x)


def _no_conv_op(fn, *args) -> bool:
    return "conv_general_dilated" not in str(jax.make_jaxpr(fn)(*args))


def test_matmul_conv_vmapped_over_weights_equals_a_loop_and_has_no_conv():
    """Three models, each its own weights and input: vmap == a Python loop, and the
    vmapped forward and backward hold no convolution (batched matmuls only)."""
    models = 3
    w = jnp.asarray(0.3 * _rand(0, (models, 3, 3, 4, 6)), jnp.float32)
    b = jnp.asarray(_rand(1, (models, 6)), jnp.float32)
    x = jnp.asarray(_rand(2, (models, 2, 8, 8, 4)), jnp.float32)
    wt = jnp.asarray(0.3 * _rand(3, (models, 3, 3, 6, 4)), jnp.float32)

    def one(w, b, wt, x):
        h = conv.conv2d({"w": w, "b": b}, x, 2, 1, impl="matmul")
        return conv.conv_transpose2d({"w": wt}, h, 2, 1, 1, impl="matmul")

    def loss(w, b, wt, x):
        return jnp.sum(one(w, b, wt, x) ** 2)

    single = jax.value_and_grad(loss, argnums=(0, 1, 2, 3))
    batched = jax.vmap(single)
    values, grads = jax.jit(batched)(w, b, wt, x)
    for m in range(models):
        value, grad = jax.jit(single)(w[m], b[m], wt[m], x[m])
        np.testing.assert_allclose(values[m], value, rtol=1e-5)
        for g_all, g in zip(grads, grad, strict=True):
            np.testing.assert_allclose(g_all[m], g, rtol=1e-4, atol=1e-5)
    assert jax.eval_shape(jax.vmap(one), w, b, wt, x).shape == (models, 2, 8, 8, 4)
    assert _no_conv_op(batched, w, b, wt, x)
    xla = jax.vmap(lambda w, x: conv.conv2d({"w": w}, x, 2, 1))
    assert not _no_conv_op(xla, w, x)


def test_matmul_conv_refuses_groups_and_unknown_impls():
    params = _params(0, (3, 3, 2, 6))
    x = jnp.ones((1, 5, 5, 4))
    with pytest.raises(UserError, match="groups"):
        conv.conv2d(params, x, 1, 1, groups=2, impl="matmul")
    with pytest.raises(UserError, match="impl"):
        conv.conv2d(params, x[..., :2], impl="fft")
    with pytest.raises(UserError, match="impl"):
        conv.conv_transpose2d(params, x[..., :3], impl="fft")
