"""Max, average, global-average and adaptive-average pooling (PyTorch semantics),
batch-native ``[N, H, W, C]``."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from mpjax.errors import require
from mpjax.nn.shapes import pair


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
    kh, kw = pair(window, "window")
    sh, sw = pair(window if stride is None else stride, "stride")
    ph, pw = pair(padding, "padding")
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
    kh, kw = pair(window, "window")
    sh, sw = pair(window if stride is None else stride, "stride")
    ph, pw = pair(padding, "padding")
    total = lax.reduce_window(
        x,
        0.0,  # a Python scalar keeps reduce_window on its differentiable path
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
    oh, ow = pair(output_size, "output_size")
    require(oh > 0 and ow > 0, f"output_size must be positive, got {(oh, ow)}")
    rows = jnp.asarray(_adaptive_matrix(x.shape[1], oh), x.dtype)  # [OH, H]
    cols = jnp.asarray(_adaptive_matrix(x.shape[2], ow), x.dtype)  # [OW, W]
    return jnp.einsum("ih,nhwc,jw->nijc", rows, x, cols)
