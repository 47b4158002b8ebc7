"""The PI training loss: cross-entropy to the place code, and its reductions over the
cells that never store the ``[..., n_p]`` targets.

Loss (paper eq. loss_pi), averaged over the batch and the T predicted steps:

    L = CE(p_hat, p) + lambda_PI ||W_rec||_2^2,   CE = -sum_i p_i log softmax(D(g))_i

Two ways to reduce the code against the logits ``z`` (the fused loss of
:mod:`mpjax.pi.fused` uses either):

* **separate**: a reduction per normaliser of the code
  (:func:`mpjax.motion.place_cells.code_terms`) with ``sum_i y_i z_i`` a sibling of
  the last one (:func:`code_normalisers_and_dot`);
* **window**: the clipped code is exactly zero outside a ``(2 W + 1)^2`` window of
  cells around each position (:func:`window_half_width`; W = 7 for the paper's code,
  225 of its 3600 cells), so the normalisers come in closed form from the lattice's
  two axes (:func:`lattice_normalisers`), the dot is a gather over the window and
  the one pass over all cells is the log-sum-exp's (:func:`window_dot_and_lse`).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.motion.place_cells import (
    CodeNormalisers,
    PlaceCellConfig,
    code_difference,
    code_terms,
    gaussians,
    normalised_code,
)


def _lead(x: jax.Array, ndim: int) -> jax.Array:
    """Reshape ``x`` with leading unit axes to rank ``ndim`` (explicit broadcasting)."""
    return x.reshape((1,) * (ndim - x.ndim) + x.shape)


def widen(logits: jax.Array) -> jax.Array:
    """bf16 logits (``decoder_dtype = "bfloat16"``) as float32 for the loss
    arithmetic; float32/float64 unchanged."""
    return logits.astype(jnp.promote_types(logits.dtype, jnp.float32))


def cross_entropy(logits, targets, place_mask):
    """Mean over leading axes of ``-sum_i y_i log softmax(logits)_i`` (padded cells
    0): the reference the fused loss is tested against."""
    log_probs = jax.nn.log_softmax(widen(logits), axis=-1)
    terms = jnp.where(_lead(place_mask, logits.ndim) > 0, targets * log_probs, 0.0)
    return -jnp.mean(jnp.sum(terms, axis=-1))


def target_entropy(targets, place_mask):
    """Mean entropy ``-sum y log y`` of the target codes (0 log 0 = 0)."""
    safe = jnp.where(targets > 0, targets, 1.0)
    mask = _lead(place_mask, targets.ndim) > 0
    terms = jnp.where(mask & (targets > 0), targets * jnp.log(safe), 0.0)
    return -jnp.mean(jnp.sum(terms, axis=-1))


def recurrent_l2(params: dict, hparams) -> jax.Array:
    """``||W_rec||_2^2`` over real units (the squared Frobenius norm)."""
    mask = hparams.hidden_mask[:, None] * hparams.hidden_mask[None, :]
    return jnp.sum(jnp.square(params["recurrent"]["w_rec"]) * mask)


def code_normalisers_and_dot(
    position: jax.Array,
    centres: jax.Array,
    values: jax.Array,
    cfg: PlaceCellConfig,
    mask: jax.Array | None = None,
) -> tuple[CodeNormalisers, jax.Array]:
    """The code's normalisers and ``sum_i y_i values_i`` (``y`` the code, ``[...,
    1]``) for ``values [..., n_p]``.

    The dot product needs the code's L1 total, the last of the normalisers; written as
    ``sum_i max(u_i, 0) values_i / total`` it is a sibling of that last reduction, so
    no pass over ``[..., n_p]`` is added for it. Masked cells contribute 0 whatever
    ``values`` holds there (``-inf`` included).
    """
    norms, positive, excite, mask_b = code_terms(position, centres, cfg, mask)

    def weighted(code):
        return jnp.sum(jnp.where(mask_b, code * values, 0.0), axis=-1, keepdims=True)

    dot_code, dot_excite = weighted(positive), weighted(excite)
    total = norms.total
    safe_total = jnp.where(total > 0, total, 1.0)
    # the zero-total fallback of the code: the excitatory Gaussian
    dot = jnp.where(total > 0, dot_code / safe_total, dot_excite)
    return norms, dot


def _lattice_axes(centres, mask):
    """``(side_max, side, x_axis, y_axis)`` of centres laid out as
    :func:`place_cell_centres` makes them, the real cells (``mask``) first: the static
    largest side ``isqrt(n_p)``, the real side (traced: it may differ per
    configuration of a sweep) and the two axes ``[side_max]`` (the x of the first
    row, the y of each row's first cell; entries past ``side`` are not lattice
    values)."""
    n_cells = centres.shape[0]
    side_max = math.isqrt(n_cells)  # the real side is at most this (static)
    if mask is None:
        side = jnp.asarray(side_max)
    else:
        real = jnp.sum(jnp.asarray(mask) > 0)
        side = jnp.round(jnp.sqrt(real.astype(jnp.float32))).astype(jnp.int32)
    index = jnp.arange(side_max)
    x_axis = centres[:side_max, 0]
    y_axis = centres[jnp.minimum(index * side, n_cells - 1), 1]
    return side_max, side, x_axis, y_axis


def _kappa(cfg) -> float:
    """``1 / 2 sigma1^2 - 1 / 2 sigma2^2``: the clipped code is positive where the
    shifted squared distance is below ``ln(Z2 / Z1) / kappa`` (static)."""
    return 1 / (2 * cfg.sigma1**2) - 1 / (2 * cfg.sigma2**2)


def lattice_normalisers(
    position: jax.Array,
    centres: jax.Array,
    cfg: PlaceCellConfig,
    mask: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(nearest, excite_sum, inhibit_sum)`` (each ``[..., 1]``) of the code in
    closed form, for centres on the lattice of :func:`place_cell_centres`.

    The real cells (``mask``; all without one) must come first and be an ``m x m``
    lattice, x varying fastest (``m = sqrt(number of real cells)``, which may differ
    per configuration of a vmapped sweep). Then ``|x - c_jk|^2 = dx_j + dy_k`` and
    each Gaussian is a product of an x and a y factor, so

        nearest = min_j dx_j + min_k dy_k,
        sum_jk exp(-(dx_j + dy_k - nearest) s) = (sum_j exp(-(dx_j - min dx) s))
                                                 (sum_k exp(-(dy_k - min dy) s)),

    ``O(m)`` work per position instead of a pass over the ``m^2`` cells. The axes are
    read from ``centres`` (the x of the first row, the y of each row's first cell).
    Same values as the reductions of :func:`code_normalisers` up to rounding.
    """
    side_max, side, x_axis, y_axis = _lattice_axes(centres, mask)
    valid = _lead(jnp.arange(side_max) < side, position.ndim)

    def factors(coordinate, axis):
        """``(min over the axis, sums of the excitatory and inhibitory factors)``."""
        d2 = jnp.square(coordinate - _lead(axis, position.ndim))
        d2 = jnp.where(valid, d2, jnp.inf)
        lowest = jnp.min(d2, axis=-1, keepdims=True)
        excite, inhibit = gaussians(d2, lowest, cfg)
        excite_sum = jnp.sum(jnp.where(valid, excite, 0.0), -1, keepdims=True)
        inhibit_sum = jnp.sum(jnp.where(valid, inhibit, 0.0), -1, keepdims=True)
        return lowest, excite_sum, inhibit_sum

    x_low, x_excite, x_inhibit = factors(position[..., 0:1], x_axis)
    y_low, y_excite, y_inhibit = factors(position[..., 1:2], y_axis)
    return x_low + y_low, x_excite * y_excite, x_inhibit * y_inhibit


@functools.cache
def window_half_width(cfg: PlaceCellConfig, n_cells: int) -> int:
    """Half width ``W`` (in cells, static) of the square window around a position's
    nearest cell outside which its clipped code is exactly zero, for every lattice
    of at most ``n_cells`` cells over the arena of ``cfg`` and every position.

    With ``s_i = |x - c_i|^2 - min_j |x - c_j|^2``, ``u_i = e1_i / Z1 - e2_i / Z2 > 0``
    only where ``s_i < s* = ln(Z2 / Z1) / k`` (``k = 1 / 2 sigma1^2 - 1 / 2 sigma2^2``).
    On an ``m x m`` lattice ``Z2 / Z1`` is the product of the two axes' ratios
    ``X2 / X1``, so ``s* <= 2 ln(max_x X2 / X1) / k``; the maximum is taken in
    float64 over a fine grid of the axis reaching ``10 sigma2`` beyond the arena on
    both sides (the ratio peaks about one ``sigma2`` outside it and falls towards 1
    farther out). A cell ``W + 1`` or more rows or columns from the nearest one has
    ``s_i >= W (W + 1) h^2`` (``h`` the spacing), so ``W`` is the smallest with
    ``W (W + 1) h^2 >= 1.05 s*`` (a 5 % margin against rounding), maximised over
    the sides ``m <= sqrt(n_cells)`` and capped at ``sqrt(n_cells) - 1``. The
    paper's code (sigma 0.06 / 0.12 m, 1.2 m arena, 3600 cells) gives 7: a 15 x 15
    window, 225 of the 3600 cells.
    """
    side_max = math.isqrt(n_cells)
    length, margin = cfg.arena_size, 10 * cfg.sigma2
    kappa = _kappa(cfg)
    if side_max <= 1 or kappa <= 0:
        return max(side_max - 1, 0)
    half = 0
    for side in range(2, side_max + 1):
        spacing = length / side
        axis = -length / 2 + (np.arange(side) + 0.5) * spacing
        x = np.arange(-length / 2 - margin, length / 2 + margin, spacing / 64)
        d2 = np.square(x[:, None] - axis[None])
        d2 -= d2.min(axis=1, keepdims=True)
        ratio = np.exp(-d2 / (2 * cfg.sigma2**2)).sum(1)
        ratio /= np.exp(-d2 / (2 * cfg.sigma1**2)).sum(1)
        bound = 1.05 * 2 * math.log(ratio.max()) / kappa
        w = 0
        while w * (w + 1) * spacing**2 < bound:
            w += 1
        half = max(half, w)
    return min(half, side_max - 1)


class WindowCode(NamedTuple):
    """The code on the window of cells around each position where it can be nonzero.

    Attributes:
        index: ``[..., K]`` int32 flat cell index of each window cell (``K = (2 W +
            1)^2``); ``n_p`` (out of range) where the window leaves the lattice.
        valid: ``[..., K]`` whether the window cell is a real lattice cell.
        code: ``[..., K]`` the code there (0 where not valid); zero outside the
            window, so it sums to one over the window.
        norms: the :class:`CodeNormalisers` (``total`` summed over the window).
    """

    index: jax.Array
    valid: jax.Array
    code: jax.Array
    norms: CodeNormalisers


def window_code(
    position: jax.Array,
    centres: jax.Array,
    cfg: PlaceCellConfig,
    mask: jax.Array | None = None,
) -> WindowCode:
    """The clipped code ("clip") on the ``(2 W + 1)^2`` cells around each position's
    nearest cell (:func:`window_half_width`), for centres laid out as
    :func:`lattice_normalisers` needs (the real cells first, an ``m x m`` lattice, x
    fastest; ``m`` may be traced, as in sweeps). Every cell outside the window has
    code exactly 0, so the window holds the whole code: the L1 total and any dot
    with the code are sums over ``K`` cells instead of ``n_p``. The normalisers come
    in closed form from the lattice's axes; only the zero-total fallback (the
    excitatory code, for lattices far coarser than ``sigma1``) drops the cells
    outside the window, each below ``exp(-W (W + 1) h^2 / 2 sigma1^2)``.

    ``W`` is computed for lattices over ``cfg.arena_size``; a position whose positive
    cells the window could miss (centres of a smaller arena: a finer lattice) gets a
    NaN ``norms.total`` and code, never a silently truncated one.
    """
    n_cells = centres.shape[0]
    half = window_half_width(cfg, n_cells)
    side_max, side, x_axis, y_axis = _lattice_axes(centres, mask)
    lead = position.shape[:-1]
    index = jnp.arange(side_max)
    offsets = jnp.arange(-half, half + 1)

    def around(coordinate, axis):
        """Each position's window rows (or columns) ``[..., 2W+1]``: index, whether
        on the lattice, squared distance."""
        d2 = jnp.square(coordinate - _lead(axis, position.ndim))
        d2 = jnp.where(_lead(index < side, position.ndim), d2, jnp.inf)
        nearest = jnp.argmin(d2, axis=-1)[..., None]
        line = nearest + _lead(offsets, nearest.ndim)
        on = (line >= 0) & (line < side)
        line = jnp.clip(line, 0, side_max - 1)
        dist = jnp.square(coordinate - jnp.take(axis, line))
        return line, on, dist

    col, col_on, dx = around(position[..., 0:1], x_axis)
    row, row_on, dy = around(position[..., 1:2], y_axis)
    width = 2 * half + 1
    valid = (row_on[..., :, None] & col_on[..., None, :]).reshape(lead + (width**2,))
    flat = (row[..., :, None] * side + col[..., None, :]).reshape(lead + (width**2,))
    flat = jnp.where(valid, flat, n_cells).astype(jnp.int32)
    d2 = (dy[..., :, None] + dx[..., None, :]).reshape(lead + (width**2,))
    nearest, excite_sum, inhibit_sum = lattice_normalisers(position, centres, cfg, mask)
    excite, inhibit = gaussians(d2, nearest, cfg)
    excite, u = code_difference(excite, inhibit, valid, excite_sum, inhibit_sum)
    positive = jnp.where(valid, jnp.maximum(u, 0.0), 0.0)
    total = jnp.sum(positive, axis=-1, keepdims=True)
    # W is static, from cfg's arena; centres of a finer lattice (a smaller arena than
    # cfg says) could put positive cells outside the window: such positions get a
    # NaN total, so a misconfigured loss fails loudly instead of dropping mass
    kappa = _kappa(cfg)
    if side_max >= 2 and kappa > 0:
        spacing = jnp.minimum(
            jnp.abs(x_axis[1] - x_axis[0]), jnp.abs(y_axis[1] - y_axis[0])
        )
        reach = jnp.log(inhibit_sum / excite_sum) / kappa  # positive cells: s < reach
        covered = (half * (half + 1) * spacing**2 >= reach) | (half >= side - 1)
        total = jnp.where(covered, total, jnp.nan)
    norms = CodeNormalisers(
        nearest, excite_sum, inhibit_sum, jnp.zeros_like(nearest), total
    )
    return WindowCode(flat, valid, normalised_code(positive, excite, total), norms)


def window_dot_and_lse(
    window: WindowCode, values: jax.Array, mask: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """``(sum_i y_i values_i, logsumexp_i values_i)`` (``[..., 1]`` each) for
    ``values [..., n_p]``: the dot from the window's cells (cells outside it and
    padded cells, ``-inf`` included, add nothing), the log-sum-exp over the real
    cells (``mask``) in one online pass."""
    picked = jnp.take_along_axis(values, window.index, axis=-1, mode="clip")
    terms = jnp.where(window.valid, window.code * picked, 0.0)
    real = jnp.ones(values.shape[-1], bool) if mask is None else jnp.asarray(mask) > 0
    mask_b = _lead(real, values.ndim)
    dot = jnp.sum(terms, axis=-1, keepdims=True)
    return dot, online_logsumexp(values, mask_b)


def logsumexp_cells(wide: jax.Array) -> jax.Array:
    """``[..., 1]`` log-sum-exp of ``wide [..., n_p]`` over the cells (``-inf`` on
    padded ones) as two plain reductions: the maximum (no gradient: it cancels),
    then the sum of ``exp(wide - maximum)``."""
    top = jax.lax.stop_gradient(jnp.max(wide, axis=-1, keepdims=True))
    return top + jnp.log(jnp.sum(jnp.exp(wide - top), axis=-1, keepdims=True))


def online_logsumexp(values: jax.Array, mask_b: jax.Array) -> jax.Array:
    """``[..., 1]`` log-sum-exp of ``values [..., n_p]`` over the real cells
    (``mask_b``, bool, broadcast against them) as ONE variadic reduction: the
    running maximum and the sum rescaled to it (the online-softmax recurrence).
    Each combine needs one ``exp``, of the gap between the two maxima; equal maxima
    give gap 0, which keeps ``inf - inf`` out when both sides are empty."""
    shape = jnp.broadcast_shapes(values.shape, mask_b.shape)
    dtype = jnp.promote_types(values.dtype, jnp.float32)

    def combine(a, b):
        (m_a, s_a), (m_b, s_b) = a, b
        other = jnp.exp(-jnp.where(m_a == m_b, 0.0, jnp.abs(m_a - m_b)))
        a_top = m_a >= m_b
        f_a, f_b = jnp.where(a_top, 1.0, other), jnp.where(a_top, other, 1.0)
        return jnp.maximum(m_a, m_b), s_a * f_a + s_b * f_b

    operands = (
        jnp.where(mask_b, values.astype(dtype), -jnp.inf),
        jnp.broadcast_to(mask_b, shape).astype(dtype),
    )
    init = (jnp.asarray(-jnp.inf, dtype), jnp.asarray(0.0, dtype))
    top, sumexp = jax.lax.reduce(operands, init, combine, (len(shape) - 1,))
    return (top + jnp.log(sumexp))[..., None]
