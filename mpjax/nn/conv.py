"""2-D convolution and transposed convolution (PyTorch semantics), batch-native NHWC
``[N, H, W, C]`` with HWIO kernels ``[kh, kw, in, out]``.

Every convolution here is one ``lax.conv_general_dilated`` with dimension numbers
``("NHWC", "HWIO", "NHWC")``. The default programs write no transpose of activations
or kernels (the transposed conv's kernel flip is a ``reverse``, which XLA folds into the
convolution); the sub-pixel transposed conv gathers its kernel from ``w`` and
interleaves its output phases (a depth-to-space transpose). Each layer runs under a
``jax.named_scope`` (``conv2d``, ``conv_transpose2d``), so its ops are named in HLO
metadata and profiles.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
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
    with jax.named_scope("conv2d"):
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


CONV_TRANSPOSE_METHODS = ("dilated", "subpixel")


def conv_transpose2d(
    params: dict,
    x: jax.Array,
    stride: int | tuple[int, int] = 1,
    padding: int | tuple[int, int] = 0,
    output_padding: int | tuple[int, int] = 0,
    dilation: int | tuple[int, int] = 1,
    method: str | None = None,
) -> jax.Array:
    """Transposed convolution with ``torch.nn.ConvTranspose2d`` semantics, batch-native.

    Definition (scatter form): ``y[n, i*s + k*d - p, o] += x[n, i, c] * w[k, c, o]`` per
    spatial axis, with ``output_padding`` extra rows/cols appended at the high end, so
    ``H' = (H - 1) s - 2p + d (k - 1) + output_padding + 1``. With ``k=3, s=2, p=1,
    output_padding=1`` it exactly inverts the shape of a stride-2 ``conv2d(k=3, p=1)``
    on an even input (``H -> 2H``).

    Two programs compute it from the same ``params``:

    - ``method="dilated"``: one convolution of the stride-dilated input (``s - 1``
      zeros between pixels) with the spatially flipped kernel.
    - ``method="subpixel"`` (``dilation`` 1 only; the default there, 1.8x faster
      for the PC step on an H100, ``benchmarks/RESULTS.md``): output pixel
      ``s m + r`` (phase ``r`` along each axis) only reads input pixels ``m - j``
      through kernel taps ``s j + r + p``, so one stride-1 convolution of the
      undilated input with a ``[t, t, in, s s out]`` kernel gathered from ``w``
      (zeros where a phase has no tap) gives all ``s x s`` phases as channels; a
      depth-to-space reshape interleaves them. Equal to the dilated form up to
      float rounding, gradients included (the gather's gradient sums back into
      ``w``).

    Args:
        params: ``{"w": [kh, kw, in, out], "b": [out] (optional)}``.
        x: ``[N, H, W, in]``.
        stride, padding, output_padding, dilation: ints or pairs, as PyTorch.
        method: ``"dilated"``, ``"subpixel"`` or ``None`` (static): subpixel where
            ``dilation`` is 1, else dilated.

    Returns:
        ``[N, H', W', out]``.
    """
    sh, sw = pair(stride, "stride")
    ph, pw = pair(padding, "padding")
    oph, opw = pair(output_padding, "output_padding")
    dh, dw = pair(dilation, "dilation")
    if method is None:
        method = "subpixel" if (dh, dw) == (1, 1) else "dilated"
    require(
        oph < max(sh, dh) and opw < max(sw, dw),
        f"output_padding {(oph, opw)} must be smaller than stride or dilation "
        f"{(sh, sw)}/{(dh, dw)} (as in PyTorch)",
    )
    require(
        method in CONV_TRANSPOSE_METHODS,
        f"method must be one of {CONV_TRANSPOSE_METHODS}, got {method!r}",
    )
    require(
        method == "dilated" or (dh, dw) == (1, 1),
        f"method='subpixel' needs dilation 1, got {(dh, dw)}",
    )
    with jax.named_scope("conv_transpose2d"):
        w = params["w"].astype(x.dtype)
        if method == "subpixel":
            y = _subpixel(w, x, (sh, sw), (ph, pw), (oph, opw))
        else:
            kh, kw = w.shape[0], w.shape[1]
            # A conv of the stride-dilated input with the spatially flipped kernel,
            # padded by d(k-1) - p on the low side and d(k-1) - p + output_padding high.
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


def _subpixel_axis(
    size: int, kernel: int, stride: int, padding: int, output_padding: int
) -> tuple[np.ndarray, tuple[int, int], int, int]:
    """One axis of the sub-pixel form of a transposed conv.

    Output ``y[s m + r] = sum_j x[m - j] w[s j + r + p]`` over the taps ``0 <= s j + r
    + p < k``. With ``j`` in ``[j_lo, j_hi]`` over all phases, a stride-1 correlation
    with ``taps = j_hi - j_lo + 1`` taps and low padding ``j_hi`` reads ``x[m - j]`` at
    tap ``t = j_hi - j``.

    Returns:
        ``(index [taps, s], (pad_lo, pad_hi), m, out)``: ``index[t, r]`` is the kernel
        tap feeding phase ``r`` at tap ``t`` (``kernel``: none, a zero), the padding of
        ``x``, the phase rows ``m = ceil(out / s)`` computed and the output length.
    """
    out = (size - 1) * stride - 2 * padding + kernel + output_padding
    offsets = [
        j
        for r in range(stride)
        for j in range(-(kernel + padding), kernel + padding + 1)
        if 0 <= stride * j + r + padding < kernel
    ]
    j_lo, j_hi = min(offsets), max(offsets)
    taps = j_hi - j_lo + 1
    index = np.full((taps, stride), kernel, np.int32)
    for t in range(taps):
        for r in range(stride):
            tap = stride * (j_hi - t) + r + padding
            if 0 <= tap < kernel:
                index[t, r] = tap
    rows = -(-out // stride)
    return index, (j_hi, rows + taps - 1 - j_hi - size), rows, out


def _subpixel(w, x, stride, padding, output_padding):
    """``conv_transpose2d(method="subpixel")`` without the bias (see there)."""
    kh, kw, cin, cout = w.shape
    (sh, sw), (ph, pw), (oph, opw) = stride, padding, output_padding
    idx_h, pad_h, rows_h, out_h = _subpixel_axis(x.shape[1], kh, sh, ph, oph)
    idx_w, pad_w, rows_w, out_w = _subpixel_axis(x.shape[2], kw, sw, pw, opw)
    # A zero row and column at tap index k stand for "no tap" in the gather.
    w_pad = jnp.pad(w, ((0, 1), (0, 1), (0, 0), (0, 0)))
    taps = w_pad[
        idx_h[:, :, None, None], idx_w[None, None, :, :]
    ]  # [th, sh, tw, sw, I, O]
    kernel = jnp.transpose(taps, (0, 2, 4, 1, 3, 5)).reshape(
        idx_h.shape[0], idx_w.shape[0], cin, sh * sw * cout
    )  # [th, tw, I, (rh, rw, O)]
    # Negative padding crops; the convolution pads only by the non-negative part.
    crop = [(0, 0, 0), (min(pad_h[0], 0), min(pad_h[1], 0), 0)]
    crop += [(min(pad_w[0], 0), min(pad_w[1], 0), 0), (0, 0, 0)]
    if any(c[0] or c[1] for c in crop):
        x = lax.pad(x, jnp.zeros((), x.dtype), crop)
    phases = lax.conv_general_dilated(
        x,
        kernel,
        window_strides=(1, 1),
        padding=[tuple(max(p, 0) for p in pad_h), tuple(max(p, 0) for p in pad_w)],
        dimension_numbers=_CONV_DIMS,
    )  # [N, rows_h, rows_w, (rh, rw, O)]
    n = x.shape[0]
    y = phases.reshape(n, rows_h, rows_w, sh, sw, cout)
    y = jnp.transpose(y, (0, 1, 3, 2, 4, 5)).reshape(n, rows_h * sh, rows_w * sw, cout)
    return y[:, :out_h, :out_w]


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
