"""Centre-surround place-cell code (Banino et al. 2018; Sorscher et al. 2019).

For a position ``x`` and centres ``c_i`` (``n_p`` of them on a ``sqrt(n_p) x sqrt(n_p)``
lattice):

    u_i = softmax_i(-|x - c_i|^2 / (2 sigma1^2)) - softmax_i(-|x - c_i|^2 / (2
    sigma2^2)) y_i = (u_i - min_j u_j) / sum_k (u_k - min_j u_j)

i.e. the difference of two normalised Gaussians, shifted to be non-negative and
L1-normalised so it lies in [0, 1] and sums to one (the reference's "shift" convention;
``nonnegative = "clip"`` instead uses ``max(u, 0)``). Decoding takes the mean of the
centres of the ``k`` most active cells (Sorscher et al., k = 3).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class PlaceCellConfig:
    """Static settings of the place-cell code (paper defaults).

    Attributes:
        n_place: number of place cells, a perfect square (paper: 3600).
        arena_size: side of the square arena the lattice tiles, metres (paper: 1.2).
        sigma1: excitatory width, metres (paper: 0.06).
        sigma2: inhibitory width, metres (paper: 0.12).
        nonnegative: "shift" (subtract the per-position minimum, the reference's choice)
            or "clip" (``max(u, 0)``) before L1 normalisation.
        decode_k: number of most active cells averaged by :func:`decode` (3).
    """

    n_place: int = 3600
    arena_size: float = 1.2
    sigma1: float = 0.06
    sigma2: float = 0.12
    nonnegative: str = "clip"
    decode_k: int = 3


def validate_place_cell_config(cfg: PlaceCellConfig) -> None:
    """Raise :class:`~mpjax.errors.UserError` for impossible settings (host-side)."""
    from mpjax.errors import require

    require(
        isinstance(cfg.n_place, int) and cfg.n_place > 0,
        f"n_place (place cells) must be a positive integer, got {cfg.n_place}",
    )
    side = math.isqrt(cfg.n_place)
    require(
        side * side == cfg.n_place,
        f"n_place (place cells) must be a perfect square, got {cfg.n_place}",
    )
    require(cfg.arena_size > 0, f"arena_size must be positive, got {cfg.arena_size}")
    require(cfg.sigma1 > 0, f"sigma1 must be positive, got {cfg.sigma1}")
    require(cfg.sigma2 > cfg.sigma1, f"sigma2 must exceed sigma1, got {cfg.sigma2}")
    require(
        cfg.nonnegative in ("shift", "clip"),
        f"nonnegative must be 'shift' or 'clip', got {cfg.nonnegative!r}",
    )
    require(
        1 <= cfg.decode_k <= cfg.n_place,
        f"decode_k must be in [1, n_place], got {cfg.decode_k}",
    )


def place_cell_centres(cfg: PlaceCellConfig = PlaceCellConfig()) -> jax.Array:
    """Centres of a uniform ``m x m`` lattice (``m = sqrt(n_place)``), cell-centred.

    Centre ``(i, j)`` sits at ``-L/2 + (i + 1/2) L / m`` on each axis, so the lattice
    covers the arena evenly with spacing ``L / m``.

    Returns:
        ``[n_place, 2]`` float32 centres in metres, x varying fastest.
    """
    side = math.isqrt(cfg.n_place)
    if side * side != cfg.n_place:
        from mpjax.errors import UserError

        raise UserError(
            f"n_place (place cells) must be a perfect square, got {cfg.n_place}"
        )
    half = cfg.arena_size / 2
    axis = -half + (np.arange(side) + 0.5) * cfg.arena_size / side
    xs, ys = np.meshgrid(axis, axis, indexing="xy")
    return jnp.asarray(np.stack([xs.ravel(), ys.ravel()], axis=-1), dtype=jnp.float32)


def _lead(x: jax.Array, ndim: int) -> jax.Array:
    """Reshape ``x`` with leading unit axes to rank ``ndim`` (explicit broadcasting)."""
    return x.reshape((1,) * (ndim - x.ndim) + x.shape)


class CodeNormalisers(NamedTuple):
    """Per-position constants of the code (each ``[..., 1]``, one per position).

    Attributes:
        nearest: ``min_i |x - c_i|^2`` over real cells (the softmax shift).
        excite_sum, inhibit_sum: the two softmax denominators (after the shift).
        lowest: ``min_i u_i`` ("shift" convention; 0 for "clip").
        total: ``sum_i max(u_i, 0)`` or ``sum_i (u_i - lowest)``; where it is 0 the
            code falls back to the excitatory softmax.
    """

    nearest: jax.Array
    excite_sum: jax.Array
    inhibit_sum: jax.Array
    lowest: jax.Array
    total: jax.Array


def _squared_distances(position, centres):
    """``|x - c_i|^2`` as ``[..., n_p]``, written per coordinate (x then y, the same
    sum as reducing the coordinate axis) so it is elementwise in the cells: a
    reduction over a size-2 minor axis would make XLA materialise the ``[..., n_p]``
    distances instead of fusing them into the kernels that consume them."""
    total = 0.0
    for axis in range(position.shape[-1]):
        diff = position[..., axis : axis + 1] - _lead(centres[:, axis], position.ndim)
        total = total + jnp.square(diff)
    return total


def _width_power(cfg) -> int:
    """``(sigma2 / sigma1)^2`` when it is a small integer (the paper's 0.12 / 0.06
    gives 4), else 0. Static: decided from the config, not traced."""
    ratio = (cfg.sigma2 / cfg.sigma1) ** 2
    power = round(ratio)
    return power if 2 <= power <= 16 and abs(ratio - power) < 1e-12 else 0


def _gaussians(d2, nearest, cfg):
    """Unnormalised shifted Gaussians ``exp(-(d2 - nearest) / (2 sigma^2))``.

    When ``(sigma2 / sigma1)^2`` is a small integer ``r`` the excitatory one is the
    inhibitory one to the power ``r`` (``exp(-s / 2 sigma1^2) = exp(-s / 2
    sigma2^2)^r``): one ``exp`` per cell instead of two, for the kernels that rebuild
    the code on every pass over ``[..., n_p]``.
    """
    shifted = d2 - nearest
    inhibit = jnp.exp(-shifted / (2 * cfg.sigma2**2))
    power = _width_power(cfg)
    if power:
        return jax.lax.integer_pow(inhibit, power), inhibit
    return jnp.exp(-shifted / (2 * cfg.sigma1**2)), inhibit


def _difference(excite, inhibit, mask_b, excite_sum, inhibit_sum):
    """Normalised excitatory code and the difference ``u`` of the two softmaxes."""
    excite = jnp.where(mask_b, excite, 0.0) / excite_sum
    inhibit = jnp.where(mask_b, inhibit, 0.0) / inhibit_sum
    return excite, excite - inhibit


def code_normalisers(
    position: jax.Array,
    centres: jax.Array,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    mask: jax.Array | None = None,
) -> CodeNormalisers:
    """The row reductions of :func:`encode` (``[..., 1]`` each), nothing ``[..., n_p]``
    kept: with :func:`code_from_normalisers` a fused kernel can rebuild the code
    elementwise wherever it is needed instead of reading it from memory."""
    return _normalisers_and_dot(position, centres, cfg, mask, None)[0]


def code_normalisers_and_dot(
    position: jax.Array,
    centres: jax.Array,
    values: jax.Array,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    mask: jax.Array | None = None,
) -> tuple[CodeNormalisers, jax.Array]:
    """:func:`code_normalisers` and ``sum_i y_i values_i`` (``y`` the code, ``[...,
    1]``) for ``values [..., n_p]``.

    The dot product needs the code's L1 total, the last of the normalisers; written as
    ``sum_i max(u_i, 0) values_i / total`` it is a sibling of that last reduction, so
    no pass over ``[..., n_p]`` is added for it. Masked cells contribute 0 whatever
    ``values`` holds there (``-inf`` included).
    """
    return _normalisers_and_dot(position, centres, cfg, mask, values)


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
    cfg: PlaceCellConfig = PlaceCellConfig(),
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
        excite, inhibit = _gaussians(d2, lowest, cfg)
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
    cfg: PlaceCellConfig = PlaceCellConfig(),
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
    excite, inhibit = _gaussians(d2, nearest, cfg)
    excite, u = _difference(excite, inhibit, valid, excite_sum, inhibit_sum)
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
    return WindowCode(flat, valid, _normalised(positive, excite, total), norms)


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
    top, sumexp = _lse_and_sums(values, mask_b, ())
    return dot, top + jnp.log(sumexp)


def logsumexp_cells(wide: jax.Array) -> jax.Array:
    """``[..., 1]`` log-sum-exp of ``wide [..., n_p]`` over the cells (``-inf`` on
    padded ones) as two plain reductions: the maximum (no gradient: it cancels),
    then the sum of ``exp(wide - maximum)``."""
    top = jax.lax.stop_gradient(jnp.max(wide, axis=-1, keepdims=True))
    return top + jnp.log(jnp.sum(jnp.exp(wide - top), axis=-1, keepdims=True))


def _rescale(x_a, x_b, inv):
    """``(factor_a, factor_b)`` that bring two partial sums, kept relative to ``x_a``
    and ``x_b``, to ``min(x_a, x_b)``: the side already there gets 1, the other
    ``exp(-|x_a - x_b| inv)`` (one ``exp``; equal sides give gap 0, which keeps
    ``inf - inf`` out when both are empty)."""
    gap = jnp.where(x_a == x_b, 0.0, jnp.abs(x_a - x_b))
    other = jnp.exp(-gap * inv)
    a_lowest = x_a <= x_b
    return jnp.where(a_lowest, 1.0, other), jnp.where(a_lowest, other, 1.0)


def _lse_and_sums(values, mask_b, sums):
    """One variadic reduction over the cells: ``(values_max, values_sumexp, *sums)``,
    each ``[..., 1]``: the log-sum-exp's running maximum and rescaled sum (the
    online-softmax recurrence) beside plain sums of the ``[..., n_p]`` arrays
    ``sums`` (masked cells contribute 0 to all)."""
    shape = jnp.broadcast_shapes(values.shape, mask_b.shape)
    dtype = sums[0].dtype if sums else jnp.promote_types(values.dtype, jnp.float32)

    def combine(a, b):
        (m_a, s_a, *t_a), (m_b, s_b, *t_b) = a, b
        f_a, f_b = _rescale(-m_a, -m_b, 1.0)  # the largest value, negated
        return (
            jnp.maximum(m_a, m_b),
            s_a * f_a + s_b * f_b,
            *(x + y for x, y in zip(t_a, t_b, strict=True)),
        )

    operands = (
        jnp.where(mask_b, values.astype(dtype), -jnp.inf),
        jnp.broadcast_to(mask_b, shape).astype(dtype),
        *(jnp.broadcast_to(jnp.where(mask_b, x, 0.0), shape) for x in sums),
    )
    init = tuple(jnp.asarray(v, dtype) for v in (-jnp.inf, 0.0, *([0.0] * len(sums))))
    out = jax.lax.reduce(operands, init, combine, (len(shape) - 1,))
    return tuple(x[..., None] for x in out)


def _normalisers_and_dot(position, centres, cfg, mask, values):
    """A reduction per normaliser (nearest, sums, lowest, total) and the dot."""
    mask_b = _code_mask(mask, centres, position.ndim)
    d2 = _squared_distances(position, centres)
    nearest = jnp.min(jnp.where(mask_b, d2, jnp.inf), axis=-1, keepdims=True)
    excite, inhibit = _gaussians(d2, nearest, cfg)
    excite_sum = jnp.sum(jnp.where(mask_b, excite, 0.0), axis=-1, keepdims=True)
    inhibit_sum = jnp.sum(jnp.where(mask_b, inhibit, 0.0), axis=-1, keepdims=True)
    excite, u = _difference(excite, inhibit, mask_b, excite_sum, inhibit_sum)
    if cfg.nonnegative == "shift":
        lowest = jnp.min(jnp.where(mask_b, u, jnp.inf), axis=-1, keepdims=True)
    else:
        lowest = jnp.zeros_like(nearest)
    positive = _nonnegative(u, lowest, mask_b, cfg)
    total = jnp.sum(positive, axis=-1, keepdims=True)
    norms = CodeNormalisers(nearest, excite_sum, inhibit_sum, lowest, total)
    if values is None:
        return norms, None

    def weighted(code):
        return jnp.sum(jnp.where(mask_b, code * values, 0.0), axis=-1, keepdims=True)

    dot_code, dot_excite = weighted(positive), weighted(excite)
    safe_total = jnp.where(total > 0, total, 1.0)
    # the zero-total fallback of code_from_normalisers: the excitatory code
    dot = jnp.where(total > 0, dot_code / safe_total, dot_excite)
    return norms, dot


def _nonnegative(u, lowest, mask_b, cfg):
    u = u - lowest if cfg.nonnegative == "shift" else jnp.maximum(u, 0.0)
    return jnp.where(mask_b, u, 0.0)


def _code_mask(mask, centres, ndim):
    if mask is None:
        mask = jnp.ones(centres.shape[:1], dtype=bool)
    return _lead(mask.astype(bool), ndim)


def code_from_normalisers(
    position: jax.Array,
    centres: jax.Array,
    norms: CodeNormalisers,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    mask: jax.Array | None = None,
) -> jax.Array:
    """The code ``[..., n_p]`` from its normalisers: elementwise in the cells."""
    mask_b = _code_mask(mask, centres, position.ndim)
    d2 = _squared_distances(position, centres)
    return code_from_distances(d2, mask_b, norms, cfg)


def code_from_distances(d2, mask_b, norms: CodeNormalisers, cfg: PlaceCellConfig):
    """:func:`code_from_normalisers` given the squared distances ``d2`` and the
    real-cell mask ``mask_b`` (bool), any shapes that broadcast against the ``[...,
    1]`` normalisers: elementwise, so a kernel holding one block of positions x cells
    can call it."""
    excite, inhibit = _gaussians(d2, norms.nearest, cfg)
    excite, u = _difference(
        excite, inhibit, mask_b, norms.excite_sum, norms.inhibit_sum
    )
    u = _nonnegative(u, norms.lowest, mask_b, cfg)
    return _normalised(u, excite, norms.total)


def _normalised(positive, excite, total):
    """``positive / total``, or the excitatory code where ``total`` is 0.

    Coarse lattices (cells far apart relative to sigma2): both normalised Gaussians
    put all their mass on the nearest cell, the clipped difference is all zero, and
    0/0 would give NaN. Fall back to the excitatory code there."""
    safe_total = jnp.where(total > 0, total, 1.0)
    return jnp.where(total > 0, positive / safe_total, excite)


def encode(
    position: jax.Array,
    centres: jax.Array,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    mask: jax.Array | None = None,
) -> jax.Array:
    """Place-cell code of positions.

    Args:
        position: ``[..., 2]`` metres.
        centres: ``[n_p, 2]`` metres.
        cfg: place-cell config (widths, non-negativity rule).
        mask: optional ``[n_p]`` 0/1 mask; masked-out cells get exactly zero activity
            and do not enter the normalisations (padding for sweeps).

    Returns:
        ``[..., n_p]`` non-negative code summing to one over the cells.
    """
    norms = code_normalisers(position, centres, cfg, mask)
    return code_from_normalisers(position, centres, norms, cfg, mask)


def decode(code: jax.Array, centres: jax.Array, k: int = 3) -> jax.Array:
    """Position from a code: mean of the centres of the ``k`` most active cells.

    Args:
        code: ``[..., n_p]`` activities (probabilities or logits: only their order
            matters).
        centres: ``[n_p, 2]`` metres.
        k: number of cells averaged (static).

    Returns:
        ``[..., 2]`` decoded positions in metres.
    """
    _, index = jax.lax.top_k(code, k)
    return jnp.mean(centres[index], axis=-2)


@functools.partial(jax.jit, static_argnames=("cfg", "n_samples", "k"))
def decoding_floor(
    key: jax.Array,
    centres: jax.Array,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    n_samples: int = 4096,
    k: int | None = None,
) -> jax.Array:
    """Mean error (metres) of decoding the TRUE code of uniform random positions.

    This is the best error any model predicting the code can reach with :func:`decode`;
    read PI errors against it.

    Args:
        key: PRNG key.
        centres: ``[n_p, 2]`` metres.
        cfg: place-cell config.
        n_samples: number of uniform positions in the arena.
        k: cells averaged (default ``cfg.decode_k``).

    Returns:
        ``[]`` mean Euclidean decoding error in metres.
    """
    k = cfg.decode_k if k is None else k
    half = cfg.arena_size / 2
    position = jax.random.uniform(key, (n_samples, 2), minval=-half, maxval=half)
    decoded = decode(encode(position, centres, cfg), centres, k)
    return jnp.mean(jnp.linalg.norm(decoded - position, axis=-1))
