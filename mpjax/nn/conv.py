"""2-D convolution and transposed convolution (PyTorch semantics), batch-native NHWC
``[N, H, W, C]`` with HWIO kernels ``[kh, kw, in, out]``.

Two formulations (``impl``), equal up to float rounding:

* ``"xla"``: ``lax.conv_general_dilated``. Under ``vmap`` over the weights (many
  models in one program) XLA lowers it to a grouped convolution, which cuDNN runs
  slowly.
* ``"matmul"``: patches (strided slices of the zero-padded input stacked on the
  channel axis, ``[N, H', W', kh kw in]``) times the kernel reshaped to
  ``[kh kw in, out]``: one ``dot_general``, a batched GEMM under ``vmap``. It costs
  ``kh kw`` times the input's memory; a transposed conv first inserts the stride's
  zeros (``lax.pad`` interior padding), as ``"xla"``'s ``lhs_dilation`` does.
"""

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
#: the formulations of :func:`conv2d` / :func:`conv_transpose2d`
IMPLS = ("xla", "matmul")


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


def _check_impl(impl: str) -> None:
    require(impl in IMPLS, f"conv impl must be one of {IMPLS}, got {impl!r}")


def _pad(x: jax.Array, pads, interior=(0, 0)) -> jax.Array:
    """Zero-pads the spatial axes of ``x [N, H, W, C]``: ``pads = ((lo, hi), (lo, hi))``
    (negative crops), ``interior`` zeros between neighbours."""
    (h_lo, h_hi), (w_lo, w_hi) = pads
    config = [
        (0, 0, 0),
        (h_lo, h_hi, interior[0]),
        (w_lo, w_hi, interior[1]),
        (0, 0, 0),
    ]
    return lax.pad(x, jnp.zeros((), x.dtype), config)


def _patch_matmul(x: jax.Array, w: jax.Array, stride, dilation) -> jax.Array:
    """Unpadded cross-correlation as patches @ kernel.

    Args:
        x: ``[N, H, W, in]`` (already padded).
        w: ``[kh, kw, in, out]``.
        stride, dilation: ``(sh, sw)``, ``(dh, dw)``.

    Returns:
        ``[N, H', W', out]``, ``H' = (H - dh (kh - 1) - 1) // sh + 1``.
    """
    kh, kw, cin, cout = w.shape
    n, h, width, _ = x.shape
    (sh, sw), (dh, dw) = stride, dilation
    ho = (h - dh * (kh - 1) - 1) // sh + 1
    wo = (width - dw * (kw - 1) - 1) // sw + 1
    require(
        ho >= 1 and wo >= 1,
        f"conv input {h}x{width} (padded) is smaller than its dilated kernel",
    )
    taps = [
        lax.slice(
            x,
            (0, i * dh, j * dw, 0),
            (n, i * dh + (ho - 1) * sh + 1, j * dw + (wo - 1) * sw + 1, cin),
            (1, sh, sw, 1),
        )
        for i in range(kh)
        for j in range(kw)
    ]  # kh kw x [N, H', W', in], in the kernel's (i, j) order
    patches = taps[0] if len(taps) == 1 else jnp.concatenate(taps, axis=-1)
    return jnp.einsum("nhwk,ko->nhwo", patches, w.reshape(kh * kw * cin, cout))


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
    impl: str = "xla",
) -> jax.Array:
    """2-D cross-correlation (``torch.nn.Conv2d`` semantics for int padding), NHWC.

    Args:
        params: ``{"w": [kh, kw, in / groups, out], "b": [out] (optional)}``.
        x: ``[N, H, W, in]``.
        stride: int or ``(sh, sw)``.
        padding: ``'SAME'``, ``'VALID'``, int ``p`` or ``(ph, pw)`` (symmetric zeros, as
            PyTorch). XLA's ``'SAME'`` pads asymmetrically for even kernels/strides.
        dilation: kernel dilation, int or pair.
        groups: feature groups (``in`` and ``out`` must be divisible by it; ``"xla"``
            only).
        impl: ``"xla"`` or ``"matmul"`` (see the module docstring).

    Returns:
        ``[N, H', W', out]`` with ``H' = floor((H + 2p - d(k-1) - 1) / s) + 1``.
    """
    _check_impl(impl)
    w = params["w"].astype(x.dtype)
    strides, dilation = pair(stride, "stride"), pair(dilation, "dilation")
    pads = _conv_padding(padding)
    if impl == "matmul":
        require(groups == 1, f"the matmul conv has no groups (got {groups}): use xla")
        if isinstance(pads, str):
            window = [dilation[a] * (w.shape[a] - 1) + 1 for a in (0, 1)]
            pads = lax.padtype_to_pads(x.shape[1:3], window, strides, pads)
        y = _patch_matmul(_pad(x, pads), w, strides, dilation)
    else:
        y = lax.conv_general_dilated(
            x,
            w,
            window_strides=strides,
            padding=pads,
            rhs_dilation=dilation,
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
    impl: str = "xla",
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
        impl: ``"xla"`` or ``"matmul"`` (see the module docstring).

    Returns:
        ``[N, H', W', out]``.
    """
    _check_impl(impl)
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
    flipped = jnp.flip(w, axis=(0, 1))
    if impl == "matmul":
        dilated = _pad(x, (pad_h, pad_w), interior=(sh - 1, sw - 1))
        y = _patch_matmul(dilated, flipped, (1, 1), (dh, dw))
    else:
        y = lax.conv_general_dilated(
            x,
            flipped,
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
