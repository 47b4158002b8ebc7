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


@pytest.mark.parametrize(
    "kernel,stride,pad,output_padding",
    [
        (3, 2, 1, 1),  # the decoder's up-block conv and unpool
        (1, 2, 0, 1),  # the decoder's 1x1/2 shortcut
        (7, 2, 3, 1),  # the decoder's head
        (4, 2, 1, 0),
        (5, 3, 4, 2),  # more padding than taps: the sub-pixel input is cropped
        ((3, 2), (2, 3), (1, 0), (0, 2)),
    ],
)
def test_subpixel_conv_transpose_equals_dilated_values_and_gradients(
    kernel, stride, pad, output_padding
):
    """The sub-pixel program computes the dilated transposed conv from the same
    params: outputs and the gradients for x, w and b agree at float32 tolerances."""
    kh, kw = kernel if isinstance(kernel, tuple) else (kernel, kernel)
    params = _params(5, (kh, kw, 4, 3))
    x = jnp.asarray(_rand(6, (2, 5, 4, 4)), jnp.float32)

    def vjp(method):
        def f(params, x):
            return conv.conv_transpose2d(
                params, x, stride, pad, output_padding, method=method
            )

        return jax.vjp(f, params, x)

    y, back = vjp("dilated")
    y_sub, back_sub = vjp("subpixel")
    assert y_sub.shape == y.shape
    np.testing.assert_allclose(y_sub, y, rtol=RTOL, atol=ATOL)
    cot = jnp.asarray(_rand(7, y.shape), jnp.float32)
    grads, grads_sub = back(cot), back_sub(cot)
    for ref, got in zip(
        jax.tree.leaves(grads), jax.tree.leaves(grads_sub), strict=True
    ):
        np.testing.assert_allclose(got, ref, rtol=RTOL, atol=1e-4)


def test_subpixel_refuses_dilation_and_unknown_methods():
    params = _params(0, (3, 3, 2, 2))
    x = jnp.zeros((1, 4, 4, 2), jnp.float32)
    with pytest.raises(UserError, match="dilation 1"):
        conv.conv_transpose2d(params, x, 2, 1, 1, dilation=2, method="subpixel")
    with pytest.raises(UserError, match="method must be one of"):
        conv.conv_transpose2d(params, x, 2, 1, 1, method="fft")
