"""Basic layers as pure ``init``/``apply`` functions over dict pytrees.

Conventions (fixed for the whole package):

- Images are **batch-native NHWC** ``[N, H, W, C]``; convolution kernels are **HWIO**
  ``[kh, kw, in, out]``. Dense weights are ``[in, out]`` (the transpose of
  ``torch.nn.Linear.weight``). Transposed-convolution kernels are ``[kh, kw, in, out]``
  with ``in`` the channels the layer *reads* (PyTorch stores ``[in, out, kh, kw]``).
- Parameters live in nested dicts (``{"w": ..., "b": ...}``); BatchNorm running
  statistics live in a separate ``state`` dict (``{"mean": ..., "var": ...}``) so that
  the optimizer never sees them.
- Initialisers reproduce PyTorch's defaults, so a PyTorch model can load our weights 1:1
  (see :mod:`mpjax.nn.torch_compat`): ``kaiming_uniform(a=sqrt(5))`` for weights,
  which is ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))``, and the same bound for biases.
- Layer hyper-parameters that change the program (stride, padding, window) are Python
  ints / strings (static); everything in a params dict is an array.
- Every ``*_init(key, ...)`` has a ``*_spec(...)`` twin returning the same tree with
  deferred :class:`Init` leaves; :func:`materialize` samples a whole model's spec tree
  with one flat RNG draw per distribution (compiles in seconds, where one draw per
  weight shape costs a compile each).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from mpjax.errors import require

Padding = str | int | tuple[int, int]

_CONV_DIMS = ("NHWC", "HWIO", "NHWC")


def channels_last(vector: jax.Array, ndim: int) -> jax.Array:
    """Reshapes a ``[C]`` vector to ``[1, ..., 1, C]`` (rank ``ndim``) so it broadcasts
    against ``[..., C]`` under ``jax_numpy_rank_promotion="raise"``."""
    return jnp.reshape(vector, (1,) * (ndim - 1) + (vector.shape[-1],))


# --------------------------------------------------------------------------------------
# Initialisers
# --------------------------------------------------------------------------------------


def uniform(key: jax.Array, shape: Sequence[int], bound: float, dtype=jnp.float32):
    """Samples ``U(-bound, bound)`` of the given shape."""
    return jax.random.uniform(key, tuple(shape), dtype, minval=-bound, maxval=bound)


def torch_default_bound(fan_in: int) -> float:
    """Bound of PyTorch's default ``kaiming_uniform_(a=sqrt(5))``: ``1 / sqrt(fan_in)``.

    ``gain = sqrt(2 / (1 + a^2)) = sqrt(1/3)`` and ``bound = gain * sqrt(3 / fan_in)``.
    The default bias init of ``nn.Linear``/``nn.Conv2d`` uses the same bound.
    """
    return 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0


def kaiming_normal_fan_out(key: jax.Array, shape: Sequence[int], dtype=jnp.float32):
    """``kaiming_normal_(w, mode="fan_out", nonlinearity="relu")`` for an HWIO kernel.

    This is torchvision's ResNet convolution init: ``N(0, 2 / fan_out)`` with
    ``fan_out = kh * kw * out``.
    """
    kh, kw, _, out = shape
    std = math.sqrt(2.0 / (kh * kw * out))
    return std * jax.random.normal(key, tuple(shape), dtype)


def xavier_uniform(
    key: jax.Array, shape: Sequence[int], fan_in: int, fan_out: int, dtype=jnp.float32
):
    """``torch.nn.init.xavier_uniform_``: ``U(±sqrt(6 / (fan_in + fan_out)))``."""
    return uniform(key, shape, math.sqrt(6.0 / (fan_in + fan_out)), dtype)


@dataclasses.dataclass(frozen=True)
class Init:
    """A deferred random leaf of a parameter tree: ``scale * N(0, 1)``
    (``kind="normal"``) or ``U(-scale, scale)`` (``kind="uniform"``) of ``shape``.

    Model inits build trees of these (``*_spec`` functions) and :func:`materialize`
    samples them all at once.
    """

    shape: tuple[int, ...]
    kind: str
    scale: float
    dtype: Any = jnp.float32


def _is_init(leaf) -> bool:
    return isinstance(leaf, Init)


def materialize(key: jax.Array, tree: Any) -> Any:
    """Samples every :class:`Init` leaf of ``tree``; other leaves pass through.

    All normal leaves come from ONE flat ``jax.random.normal`` draw and all uniform
    leaves from ONE flat ``jax.random.uniform`` draw, sliced and reshaped in tree order.
    Drawing per leaf costs one RNG compile per distinct shape (threefry: ~40 s for a
    tiny ResNet on a busy CPU); two flat draws compile in a few seconds.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree, is_leaf=_is_init)
    specs = [leaf for leaf in leaves if _is_init(leaf)]
    for spec in specs:
        require(
            spec.kind in ("normal", "uniform"),
            f"Init kind must be 'normal' or 'uniform', got {spec.kind!r}",
        )
    key_normal, key_uniform = jax.random.split(key)
    flat = {}
    for kind, kind_key in (("normal", key_normal), ("uniform", key_uniform)):
        total = sum(math.prod(s.shape) for s in specs if s.kind == kind)
        if total:
            if kind == "normal":
                flat[kind] = jax.random.normal(kind_key, (total,), jnp.float32)
            else:
                flat[kind] = jax.random.uniform(
                    kind_key, (total,), jnp.float32, minval=-1.0, maxval=1.0
                )
    offsets = {"normal": 0, "uniform": 0}
    out = []
    for leaf in leaves:
        if not _is_init(leaf):
            out.append(leaf)
            continue
        size = math.prod(leaf.shape)
        start = offsets[leaf.kind]
        offsets[leaf.kind] = start + size
        values = lax.slice(flat[leaf.kind], (start,), (start + size,))
        out.append((leaf.scale * values).reshape(leaf.shape).astype(leaf.dtype))
    return jax.tree_util.tree_unflatten(treedef, out)


# --------------------------------------------------------------------------------------
# Dense
# --------------------------------------------------------------------------------------


def dense_spec(
    in_features: int, out_features: int, bias: bool = True, dtype=jnp.float32
) -> dict:
    """:func:`dense_init` as a tree of deferred :class:`Init` leaves."""
    require(
        in_features > 0 and out_features > 0,
        f"dense sizes must be positive, got in={in_features}, out={out_features}",
    )
    bound = torch_default_bound(in_features)
    params = {"w": Init((in_features, out_features), "uniform", bound, dtype)}
    if bias:
        params["b"] = Init((out_features,), "uniform", bound, dtype)
    return params


def dense_init(
    key: jax.Array,
    in_features: int,
    out_features: int,
    bias: bool = True,
    dtype=jnp.float32,
) -> dict:
    """``torch.nn.Linear`` default init: ``U(±1/sqrt(in))`` for weight and bias.

    Returns:
        ``{"w": [in, out]}`` plus ``"b": [out]`` when ``bias``.
    """
    return materialize(key, dense_spec(in_features, out_features, bias, dtype))


def dense(params: dict, x: jax.Array) -> jax.Array:
    """Affine map on the last axis: ``x @ w + b``.

    Args:
        params: ``{"w": [in, out], "b": [out] (optional)}``.
        x: ``[..., in]``.

    Returns:
        ``[..., out]``.
    """
    y = jnp.matmul(x, params["w"].astype(x.dtype))
    if "b" in params:
        y = y + channels_last(params["b"].astype(x.dtype), y.ndim)
    return y


# --------------------------------------------------------------------------------------
# Convolutions
# --------------------------------------------------------------------------------------


def _pair(value: int | Sequence[int], name: str) -> tuple[int, int]:
    if isinstance(value, (int, np.integer)):
        return int(value), int(value)
    value = tuple(int(v) for v in value)
    require(len(value) == 2, f"{name} must be an int or a pair, got {value}")
    return value  # type: ignore[return-value]


def _conv_padding(padding: Padding) -> str | list[tuple[int, int]]:
    """``'SAME'``/``'VALID'`` pass through; an int ``p`` or pair ``(ph, pw)`` is
    PyTorch's symmetric zero padding."""
    if isinstance(padding, str):
        require(
            padding.upper() in ("SAME", "VALID"),
            f"padding must be 'SAME', 'VALID', an int or a pair, got {padding!r}",
        )
        return padding.upper()
    ph, pw = _pair(padding, "padding")
    require(ph >= 0 and pw >= 0, f"padding must be >= 0, got {padding}")
    return [(ph, ph), (pw, pw)]


def _check_conv(kind, in_channels, out_channels, kernel_size, init):
    kh, kw = _pair(kernel_size, "kernel_size")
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
        window_strides=_pair(stride, "stride"),
        padding=_conv_padding(padding),
        rhs_dilation=_pair(dilation, "dilation"),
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
    sh, sw = _pair(stride, "stride")
    ph, pw = _pair(padding, "padding")
    oph, opw = _pair(output_padding, "output_padding")
    dh, dw = _pair(dilation, "dilation")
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


# --------------------------------------------------------------------------------------
# Pooling
# --------------------------------------------------------------------------------------


def _pool_windows(x, window, stride, padding, pad_value):
    """The ``kh * kw`` strided views ``[N, H', W', C]`` of the padded input, one per
    window offset, in row-major offset order."""
    (kh, kw), (sh, sw), (ph, pw) = window, stride, padding
    n, h, w, c = x.shape
    padded = jnp.pad(x, ((0, 0), (ph, ph), (pw, pw), (0, 0)), constant_values=pad_value)
    out_h = (h + 2 * ph - kh) // sh + 1
    out_w = (w + 2 * pw - kw) // sw + 1
    views = []
    for i in range(kh):
        for j in range(kw):
            limit = (n, i + sh * (out_h - 1) + 1, j + sw * (out_w - 1) + 1, c)
            views.append(lax.slice(padded, (0, i, j, 0), limit, (1, sh, sw, 1)))
    return views


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2, 3))
def _max_pool(x, window, stride, padding):
    return functools.reduce(
        jnp.maximum, _pool_windows(x, window, stride, padding, -jnp.inf)
    )


@_max_pool.defjvp
def _max_pool_jvp(window, stride, padding, primals, tangents):
    """The tangent of each window is that of its FIRST arg-max (row-major), as
    PyTorch's ``max_pool2d`` backward routes gradients. The rule is linear in the
    tangent, so JAX transposes it into selects and strided pads: reverse mode avoids
    XLA's ``select_and_scatter`` (7x faster backward on CPU for the ResNet stem)."""
    (x,), (tangent,) = primals, tangents
    views = _pool_windows(x, window, stride, padding, -jnp.inf)
    tangent_views = _pool_windows(tangent, window, stride, padding, 0.0)
    out = functools.reduce(jnp.maximum, views)
    taken = jnp.zeros(out.shape, bool)
    zero = jnp.zeros((), tangent.dtype)
    terms = []
    for view, tangent_view in zip(views, tangent_views, strict=True):
        first = (view == out) & ~taken
        taken = taken | first
        terms.append(jnp.where(first, tangent_view, zero))
    # A sum of disjointly masked terms (not a chain of selects): its transpose is one
    # masked copy of the cotangent per window offset, strided-padded and summed.
    return out, functools.reduce(jnp.add, terms)


def max_pool(
    x: jax.Array,
    window: int | tuple[int, int],
    stride: int | tuple[int, int] | None = None,
    padding: int | tuple[int, int] = 0,
) -> jax.Array:
    """``torch.nn.MaxPool2d`` (padding with ``-inf``, floor mode), batch-native.

    The gradient goes to the first maximum of each window (row-major), exactly as
    PyTorch's; it is computed with selects and strided pads (see ``_max_pool_jvp``),
    and forward mode (``jvp``/``jacfwd``) works too.

    Args:
        x: ``[N, H, W, C]``.
        window: kernel size, int or pair.
        stride: defaults to ``window`` (as PyTorch).
        padding: int or pair, at most half the window (as PyTorch).

    Returns:
        ``[N, H', W', C]``.
    """
    kh, kw = _pair(window, "window")
    sh, sw = _pair(window if stride is None else stride, "stride")
    ph, pw = _pair(padding, "padding")
    require(
        2 * ph <= kh and 2 * pw <= kw,
        f"max_pool padding {(ph, pw)} must be at most half the window {(kh, kw)}",
    )
    require(
        x.ndim == 4 and x.shape[1] + 2 * ph >= kh and x.shape[2] + 2 * pw >= kw,
        f"max_pool input must be [N, H, W, C] with the padded image at least the "
        f"window {(kh, kw)}, got shape {x.shape}",
    )
    return _max_pool(x, (kh, kw), (sh, sw), (ph, pw))


def avg_pool(
    x: jax.Array,
    window: int | tuple[int, int],
    stride: int | tuple[int, int] | None = None,
    padding: int | tuple[int, int] = 0,
) -> jax.Array:
    """``torch.nn.AvgPool2d`` with ``count_include_pad=True``, batch-native.

    Args:
        x: ``[N, H, W, C]``.

    Returns:
        ``[N, H', W', C]``.
    """
    kh, kw = _pair(window, "window")
    sh, sw = _pair(window if stride is None else stride, "stride")
    ph, pw = _pair(padding, "padding")
    total = lax.reduce_window(
        x,
        0.0,  # Python scalar: the differentiable add-monoid path (see max_pool)
        lax.add,
        (1, kh, kw, 1),
        (1, sh, sw, 1),
        [(0, 0), (ph, ph), (pw, pw), (0, 0)],
    )
    return total / (kh * kw)


def global_avg_pool(x: jax.Array) -> jax.Array:
    """Mean over the spatial axes: ``[N, H, W, C] -> [N, C]``."""
    return jnp.mean(x, axis=(1, 2))


def _adaptive_matrix(in_size: int, out_size: int) -> np.ndarray:
    """Row ``i`` averages ``[floor(i*in/out), ceil((i+1)*in/out))`` (PyTorch's bins)."""
    matrix = np.zeros((out_size, in_size), np.float32)
    for i in range(out_size):
        start = (i * in_size) // out_size
        end = -((-(i + 1) * in_size) // out_size)
        matrix[i, start:end] = 1.0 / (end - start)
    return matrix


def adaptive_avg_pool(x: jax.Array, output_size: int | tuple[int, int]) -> jax.Array:
    """``torch.nn.AdaptiveAvgPool2d`` (any input/output sizes), batch-native.

    Args:
        x: ``[N, H, W, C]``.
        output_size: ``(OH, OW)`` or an int for both.

    Returns:
        ``[N, OH, OW, C]``.
    """
    oh, ow = _pair(output_size, "output_size")
    require(oh > 0 and ow > 0, f"output_size must be positive, got {(oh, ow)}")
    rows = jnp.asarray(_adaptive_matrix(x.shape[1], oh), x.dtype)  # [OH, H]
    cols = jnp.asarray(_adaptive_matrix(x.shape[2], ow), x.dtype)  # [OW, W]
    return jnp.einsum("ih,nhwc,jw->nijc", rows, x, cols)


# --------------------------------------------------------------------------------------
# Normalisation
# --------------------------------------------------------------------------------------


def batch_norm_init(num_features: int, dtype=jnp.float32) -> tuple[dict, dict]:
    """``torch.nn.BatchNorm2d`` init.

    Returns:
        ``(params, state)``: params ``{"scale": ones [C], "bias": zeros [C]}``, state
        ``{"mean": zeros [C], "var": ones [C]}`` (running statistics, not trained).
    """
    require(num_features > 0, f"num_features must be positive, got {num_features}")
    params = {
        "scale": jnp.ones((num_features,), dtype),
        "bias": jnp.zeros((num_features,), dtype),
    }
    state = {
        "mean": jnp.zeros((num_features,), dtype),
        "var": jnp.ones((num_features,), dtype),
    }
    return params, state


def batch_norm(
    params: dict,
    state: dict,
    x: jax.Array,
    train: bool,
    momentum: float = 0.1,
    eps: float = 1e-5,
    axis_name: str | None = None,
) -> tuple[jax.Array, dict]:
    """BatchNorm over every axis but the last (``torch.nn.BatchNorm{1,2,3}d``).

    Train mode normalises with the batch mean and *biased* variance and returns the
    running statistics updated as PyTorch does:
    ``mean <- (1 - m) mean + m batch_mean``,
    ``var <- (1 - m) var + m batch_var_unbiased``
    (``unbiased = biased * n / (n - 1)``, ``n`` the number of reduced elements). Eval
    mode uses the running statistics and returns ``state`` unchanged.

    Args:
        params: ``{"scale": [C], "bias": [C]}``.
        state: ``{"mean": [C], "var": [C]}``.
        x: ``[..., C]``, e.g. ``[N, H, W, C]`` (statistics over N, H, W) or ``[N, C]``.
        train: Python bool (static): batch statistics vs running statistics.
        momentum: PyTorch's momentum (weight of the new batch statistics).
        eps: added to the variance.
        axis_name: if given (inside ``shard_map``/``pmap``/``vmap`` with that axis
            name), the batch statistics are averaged over that axis too (SyncBatchNorm).

    Returns:
        ``(y, new_state)`` with ``y`` shaped like ``x``. Statistics are computed in
        float32 (or the input dtype when wider).
    """
    reduce_axes = tuple(range(x.ndim - 1))
    stat_dtype = jnp.promote_types(x.dtype, jnp.float32)
    if train:
        x_stat = x.astype(stat_dtype)
        count = math.prod(x.shape[:-1])
        mean = jnp.mean(x_stat, axis=reduce_axes)
        if axis_name is not None:
            mean = lax.pmean(mean, axis_name)
        var = jnp.mean(
            jnp.square(x_stat - channels_last(mean, x.ndim)), axis=reduce_axes
        )
        if axis_name is not None:
            var = lax.pmean(var, axis_name)
            count = count * lax.psum(1, axis_name)
        correction = count / jnp.maximum(count - 1, 1)  # unbiased running var
        new_state = {
            "mean": ((1.0 - momentum) * state["mean"] + momentum * mean).astype(
                state["mean"].dtype
            ),
            "var": (
                (1.0 - momentum) * state["var"] + momentum * var * correction
            ).astype(state["var"].dtype),
        }
    else:
        mean = state["mean"].astype(stat_dtype)
        var = state["var"].astype(stat_dtype)
        new_state = state
    inv = lax.rsqrt(var + eps) * params["scale"].astype(stat_dtype)
    shift = params["bias"].astype(stat_dtype) - mean * inv
    y = x * channels_last(inv.astype(x.dtype), x.ndim) + channels_last(
        shift.astype(x.dtype), x.ndim
    )
    return y, new_state


def layer_norm_init(dim: int, bias: bool = True, dtype=jnp.float32) -> dict:
    """``torch.nn.LayerNorm(dim)`` init: ``{"scale": ones [D], "bias": zeros [D]}``."""
    require(dim > 0, f"layer-norm dim must be positive, got {dim}")
    params = {"scale": jnp.ones((dim,), dtype)}
    if bias:
        params["bias"] = jnp.zeros((dim,), dtype)
    return params


def layer_norm(params: dict, x: jax.Array, eps: float = 1e-5) -> jax.Array:
    """LayerNorm over the last axis (biased variance, as PyTorch), per example.

    Args:
        params: ``{"scale": [D], "bias": [D] (optional)}``.
        x: ``[..., D]``; every leading index is normalised on its own (no statistics
            are shared across positions or time steps).

    Returns:
        ``[..., D]``.
    """
    stat_dtype = jnp.promote_types(x.dtype, jnp.float32)
    x_stat = x.astype(stat_dtype)
    mean = jnp.mean(x_stat, axis=-1, keepdims=True)
    var = jnp.mean(jnp.square(x_stat - mean), axis=-1, keepdims=True)
    y = (
        (x_stat - mean)
        * lax.rsqrt(var + eps)
        * channels_last(params["scale"].astype(stat_dtype), x.ndim)
    )
    if "bias" in params:
        y = y + channels_last(params["bias"].astype(stat_dtype), x.ndim)
    return y.astype(x.dtype)


# --------------------------------------------------------------------------------------
# Regularisation
# --------------------------------------------------------------------------------------


def dropout(
    key: jax.Array, x: jax.Array, rate: float | jax.Array, train: bool
) -> jax.Array:
    """Inverted dropout (``torch.nn.Dropout``): zero with prob ``rate``, scale by
    ``1 / (1 - rate)``. Identity when ``train`` is False. ``rate`` may be an array
    (sweepable); ``rate = 1`` gives zeros."""
    if not train:
        return x
    keep = 1.0 - jnp.asarray(rate, x.dtype)
    mask = jax.random.uniform(key, x.shape, x.dtype) < keep
    return jnp.where(mask, x / jnp.maximum(keep, jnp.finfo(x.dtype).tiny), 0).astype(
        x.dtype
    )
