"""2-D convolution and transposed convolution (PyTorch semantics), batch-native NHWC
``[N, H, W, C]`` with HWIO kernels ``[kh, kw, in, out]``."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax

from mpjax.errors import require
from mpjax.nn.initializers import Init, materialize, torch_default_bound
from mpjax.nn.shapes import channels_last, pair

Padding = str | int | tuple[int, int]

_CONV_DIMS = ("NHWC", "HWIO", "NHWC")


def _conv_padding(padding: Padding) -> str | list[tuple[int, int]]:
    """``'SAME'``/``'VALID'`` pass through; an int ``p`` or pair ``(ph, pw)`` is
    PyTorch's symmetric zero padding."""
    if isinstance(padding, str):
        require(
            padding.upper() in ("SAME", "VALID"),
            f"padding must be 'SAME', 'VALID', an int or a pair, got {padding!r}",
        )
        return padding.upper()
    ph, pw = pair(padding, "padding")
    require(ph >= 0 and pw >= 0, f"padding must be >= 0, got {padding}")
    return [(ph, ph), (pw, pw)]


def _check_conv(kind, in_channels, out_channels, kernel_size, init):
    kh, kw = pair(kernel_size, "kernel_size")
    require(
        in_channels > 0 and out_channels > 0 and kh > 0 and kw > 0,
        f"{kind} sizes must be positive, got in={in_channels}, out={out_channels}, "
        f"kernel={(kh, kw)}",
    )
    require(
        init in ("torch_default", "kaiming_normal_fan_out"),
        f"conv init must be 'torch_default' or 'kaiming_normal_fan_out', got {init!r}",
    )
    return kh, kw


def _kernel_spec(kh, kw, in_channels, out_channels, bias, init, dtype, transposed):
    """HWIO kernel (+ bias) spec of a conv or transposed conv.

    torch's default init draws ``U(+-1/sqrt(fan))`` with ``fan = kh kw in`` for a conv
    and ``kh kw out`` for a transposed conv (torch stores it as ``[in, out, kh, kw]``);
    torchvision's kaiming-normal fan-out init uses the other channel count.
    """
    shape = (kh, kw, in_channels, out_channels)
    torch_fan, kaiming_fan = (
        (out_channels, in_channels) if transposed else (in_channels, out_channels)
    )
    if init == "torch_default":
        bound = torch_default_bound(kh * kw * torch_fan)
        params = {"w": Init(shape, "uniform", bound, dtype)}
        if bias:
            params["b"] = Init((out_channels,), "uniform", bound, dtype)
    else:
        std = math.sqrt(2.0 / (kh * kw * kaiming_fan))
        params = {"w": Init(shape, "normal", std, dtype)}
        if bias:
            params["b"] = jnp.zeros((out_channels,), dtype)
    return params


def conv2d_spec(
    in_channels: int,
    out_channels: int,
    kernel_size: int | tuple[int, int],
    bias: bool = True,
    init: str = "torch_default",
    dtype=jnp.float32,
) -> dict:
    """:func:`conv2d_init` as a tree of deferred :class:`Init` leaves."""
    kh, kw = _check_conv("conv", in_channels, out_channels, kernel_size, init)
    return _kernel_spec(kh, kw, in_channels, out_channels, bias, init, dtype, False)


def conv2d_init(
    key: jax.Array,
    in_channels: int,
    out_channels: int,
    kernel_size: int | tuple[int, int],
    bias: bool = True,
    init: str = "torch_default",
    dtype=jnp.float32,
) -> dict:
    """``torch.nn.Conv2d`` init (``init="torch_default"``: weight and bias
    ``U(±1/sqrt(kh kw in))``) or torchvision's ResNet init
    (``init="kaiming_normal_fan_out"``: ``N(0, 2 / (kh kw out))``, bias zero).

    Returns:
        ``{"w": [kh, kw, in, out]}`` plus ``"b": [out]`` when ``bias``.
    """
    spec = conv2d_spec(in_channels, out_channels, kernel_size, bias, init, dtype)
    return materialize(key, spec)


def conv2d(
    params: dict,
    x: jax.Array,
    stride: int | tuple[int, int] = 1,
    padding: Padding = 0,
    dilation: int | tuple[int, int] = 1,
    groups: int = 1,
) -> jax.Array:
    """2-D cross-correlation (``torch.nn.Conv2d`` semantics for int padding), NHWC.

    Args:
        params: ``{"w": [kh, kw, in / groups, out], "b": [out] (optional)}``.
        x: ``[N, H, W, in]``.
        stride: int or ``(sh, sw)``.
        padding: ``'SAME'``, ``'VALID'``, int ``p`` or ``(ph, pw)`` (symmetric zeros, as
            PyTorch). XLA's ``'SAME'`` pads asymmetrically for even kernels/strides.
        dilation: kernel dilation, int or pair.
        groups: feature groups (``in`` and ``out`` must be divisible by it).

    Returns:
        ``[N, H', W', out]`` with ``H' = floor((H + 2p - d(k-1) - 1) / s) + 1``.
    """
    w = params["w"].astype(x.dtype)
    y = lax.conv_general_dilated(
        x,
        w,
        window_strides=pair(stride, "stride"),
        padding=_conv_padding(padding),
        rhs_dilation=pair(dilation, "dilation"),
        dimension_numbers=_CONV_DIMS,
        feature_group_count=groups,
    )
    if "b" in params:
        y = y + channels_last(params["b"].astype(x.dtype), y.ndim)
    return y


def conv_transpose2d_spec(
    in_channels: int,
    out_channels: int,
    kernel_size: int | tuple[int, int],
    bias: bool = True,
    init: str = "torch_default",
    dtype=jnp.float32,
) -> dict:
    """:func:`conv_transpose2d_init` as a tree of deferred :class:`Init` leaves."""
    kh, kw = _check_conv("conv-transpose", in_channels, out_channels, kernel_size, init)
    return _kernel_spec(kh, kw, in_channels, out_channels, bias, init, dtype, True)


def conv_transpose2d_init(
    key: jax.Array,
    in_channels: int,
    out_channels: int,
    kernel_size: int | tuple[int, int],
    bias: bool = True,
    init: str = "torch_default",
    dtype=jnp.float32,
) -> dict:
    """``torch.nn.ConvTranspose2d`` default init.

    PyTorch computes ``fan_in`` from its weight ``[in, out, kh, kw]`` as
    ``out * kh * kw``; both weight and bias use ``U(±1/sqrt(out * kh * kw))``.
    ``init="kaiming_normal_fan_out"`` gives ``N(0, 2 / (in * kh * kw))`` (what
    torchvision-style code gets when it applies ``kaiming_normal_(mode="fan_out")`` to a
    ``ConvTranspose2d`` weight, whose dim 0 is ``in``), bias zero.

    Returns:
        ``{"w": [kh, kw, in, out]}`` plus ``"b": [out]`` when ``bias``.
    """
    spec = conv_transpose2d_spec(
        in_channels, out_channels, kernel_size, bias, init, dtype
    )
    return materialize(key, spec)


def conv_transpose2d(
    params: dict,
    x: jax.Array,
    stride: int | tuple[int, int] = 1,
    padding: int | tuple[int, int] = 0,
    output_padding: int | tuple[int, int] = 0,
    dilation: int | tuple[int, int] = 1,
) -> jax.Array:
    """Transposed convolution with ``torch.nn.ConvTranspose2d`` semantics, batch-native.

    Definition (scatter form): ``y[n, i*s + k*d - p, o] += x[n, i, c] * w[k, c, o]`` per
    spatial axis, with ``output_padding`` extra rows/cols appended at the high end, so
    ``H' = (H - 1) s - 2p + d (k - 1) + output_padding + 1``. With ``k=3, s=2, p=1,
    output_padding=1`` it exactly inverts the shape of a stride-2 ``conv2d(k=3, p=1)``
    on an even input (``H -> 2H``).

    Args:
        params: ``{"w": [kh, kw, in, out], "b": [out] (optional)}``.
        x: ``[N, H, W, in]``.
        stride, padding, output_padding, dilation: ints or pairs, as PyTorch.

    Returns:
        ``[N, H', W', out]``.
    """
    sh, sw = pair(stride, "stride")
    ph, pw = pair(padding, "padding")
    oph, opw = pair(output_padding, "output_padding")
    dh, dw = pair(dilation, "dilation")
    require(
        oph < max(sh, dh) and opw < max(sw, dw),
        f"output_padding {(oph, opw)} must be smaller than stride or dilation "
        f"{(sh, sw)}/{(dh, dw)} (as in PyTorch)",
    )
    w = params["w"].astype(x.dtype)
    kh, kw = w.shape[0], w.shape[1]
    # A transposed conv is a conv of the stride-dilated input with the spatially flipped
    # kernel, padded by d(k-1) - p on the low side and d(k-1) - p + output_padding high.
    pad_h = (dh * (kh - 1) - ph, dh * (kh - 1) - ph + oph)
    pad_w = (dw * (kw - 1) - pw, dw * (kw - 1) - pw + opw)
    y = lax.conv_general_dilated(
        x,
        jnp.flip(w, axis=(0, 1)),
        window_strides=(1, 1),
        padding=[pad_h, pad_w],
        lhs_dilation=(sh, sw),
        rhs_dilation=(dh, dw),
        dimension_numbers=_CONV_DIMS,
    )
    if "b" in params:
        y = y + channels_last(params["b"].astype(x.dtype), y.ndim)
    return y


def conv_output_size(
    size: int, kernel: int, stride: int = 1, padding: int = 0, dilation: int = 1
) -> int:
    """Output length of ``conv2d``/``max_pool`` with int padding along one axis."""
    return (size + 2 * padding - dilation * (kernel - 1) - 1) // stride + 1


def conv_transpose_output_size(
    size: int,
    kernel: int,
    stride: int = 1,
    padding: int = 0,
    output_padding: int = 0,
    dilation: int = 1,
) -> int:
    """Output length of ``conv_transpose2d`` along one axis."""
    return (
        (size - 1) * stride - 2 * padding + dilation * (kernel - 1) + output_padding + 1
    )
