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

from mpjax.errors import require


@dataclasses.dataclass(frozen=True)
class PlaceCellConfig:
    """Static settings of the place-cell code (paper defaults).

    Attributes:
        n_place: number of place cells (paper: 3600); a perfect square on the lattice.
        arena_size: side of the square arena the lattice tiles, metres (paper: 1.2).
        sigma1: excitatory width, metres (paper: 0.06).
        sigma2: inhibitory width, metres (paper: 0.12).
        nonnegative: "shift" (subtract the per-position minimum, the reference's choice)
            or "clip" (``max(u, 0)``) before L1 normalisation.
        decode_k: number of most active cells averaged by :func:`decode` (3).
        layout: "lattice" (a uniform ``m x m`` lattice, the paper's) or "random"
            (centres drawn uniformly over the arena, as Sorscher et al.).
        layout_seed: the seed of the "random" centres.
    """

    n_place: int = 3600
    arena_size: float = 1.2
    sigma1: float = 0.06
    sigma2: float = 0.12
    nonnegative: str = "clip"
    decode_k: int = 3
    layout: str = "lattice"
    layout_seed: int = 0


def check_cell_count(n_place, layout: str = "lattice", where: str = "") -> None:
    """Raise :class:`~mpjax.errors.UserError` unless ``n_place`` is a positive
    integer and, on the lattice layout, a perfect square (``where``: appended to the
    message)."""
    require(
        isinstance(n_place, int) and n_place > 0,
        f"n_place (place cells) must be a positive integer, got {n_place}{where}",
    )
    side = math.isqrt(n_place)
    require(
        layout == "random" or side * side == n_place,
        f"n_place (place cells) must be a perfect square on the lattice layout, got "
        f"{n_place}{where}",
    )


def validate_place_cell_config(cfg: PlaceCellConfig) -> None:
    """Raise :class:`~mpjax.errors.UserError` for impossible settings (host-side)."""
    check_cell_count(cfg.n_place, cfg.layout)
    require(cfg.arena_size > 0, f"arena_size must be positive, got {cfg.arena_size}")
    require(cfg.sigma1 > 0, f"sigma1 must be positive, got {cfg.sigma1}")
    require(cfg.sigma2 > cfg.sigma1, f"sigma2 must exceed sigma1, got {cfg.sigma2}")
    require(
        cfg.nonnegative in ("shift", "clip"),
        f"nonnegative must be 'shift' or 'clip', got {cfg.nonnegative!r}",
    )
    require(
        cfg.layout in ("lattice", "random"),
        f"layout must be 'lattice' or 'random', got {cfg.layout!r}",
    )
    require(
        isinstance(cfg.layout_seed, int) and cfg.layout_seed >= 0,
        f"layout_seed (PI: place_seed) must be a non-negative integer, got "
        f"{cfg.layout_seed}",
    )
    require(
        1 <= cfg.decode_k <= cfg.n_place,
        f"decode_k must be in [1, n_place], got {cfg.decode_k}",
    )


def place_cell_centres(cfg: PlaceCellConfig = PlaceCellConfig()) -> jax.Array:
    """Centres of a uniform ``m x m`` lattice (``m = sqrt(n_place)``), cell-centred;
    with ``cfg.layout == "random"``, ``n_place`` centres (any count) uniform over the
    arena (NumPy ``default_rng(cfg.layout_seed)``).

    Centre ``(i, j)`` sits at ``-L/2 + (i + 1/2) L / m`` on each axis, so the lattice
    covers the arena evenly with spacing ``L / m``.

    Returns:
        ``[n_place, 2]`` float32 centres in metres, x varying fastest.
    """
    half = cfg.arena_size / 2
    if cfg.layout == "random":  # any count
        rng = np.random.default_rng(cfg.layout_seed)
        centres = rng.uniform(-half, half, (cfg.n_place, 2))
        return jnp.asarray(centres, dtype=jnp.float32)
    check_cell_count(cfg.n_place, cfg.layout)
    side = math.isqrt(cfg.n_place)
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


def squared_distances(position, centres):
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


def gaussians(d2, nearest, cfg):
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


def code_difference(excite, inhibit, mask_b, excite_sum, inhibit_sum):
    """Normalised excitatory code and the difference ``u`` of the two softmaxes."""
    excite = jnp.where(mask_b, excite, 0.0) / excite_sum
    inhibit = jnp.where(mask_b, inhibit, 0.0) / inhibit_sum
    return excite, excite - inhibit


def code_mask(mask, centres, ndim):
    """The real-cell mask (bool) of ``centres [n_p, 2]`` with leading unit axes to
    rank ``ndim`` (every cell without a ``mask``)."""
    if mask is None:
        mask = jnp.ones(centres.shape[:1], dtype=bool)
    return _lead(mask.astype(bool), ndim)


def _nonnegative(u, lowest, mask_b, cfg):
    """``u - lowest`` ("shift") or ``max(u, 0)`` ("clip"), 0 on masked cells."""
    u = u - lowest if cfg.nonnegative == "shift" else jnp.maximum(u, 0.0)
    return jnp.where(mask_b, u, 0.0)


def normalised_code(positive, excite, total):
    """``positive / total``, or the excitatory code where ``total`` is 0.

    Coarse lattices (cells far apart relative to sigma2): both normalised Gaussians
    put all their mass on the nearest cell, the clipped difference is all zero, and
    0/0 would give NaN. Fall back to the excitatory code there."""
    safe_total = jnp.where(total > 0, total, 1.0)
    return jnp.where(total > 0, positive / safe_total, excite)


def code_terms(
    position: jax.Array,
    centres: jax.Array,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    mask: jax.Array | None = None,
) -> tuple[CodeNormalisers, jax.Array, jax.Array, jax.Array]:
    """The code before its L1 normalisation, with a reduction per normaliser.

    Returns:
        ``(norms, positive, excite, mask_b)``: the :class:`CodeNormalisers`, the
        non-negative difference ``[..., n_p]`` (the code is ``positive / total``),
        the normalised excitatory Gaussian ``[..., n_p]`` (the zero-total
        fallback) and the real-cell mask (bool, broadcast against them).
    """
    mask_b = code_mask(mask, centres, position.ndim)
    d2 = squared_distances(position, centres)
    nearest = jnp.min(jnp.where(mask_b, d2, jnp.inf), axis=-1, keepdims=True)
    excite, inhibit = gaussians(d2, nearest, cfg)
    excite_sum = jnp.sum(jnp.where(mask_b, excite, 0.0), axis=-1, keepdims=True)
    inhibit_sum = jnp.sum(jnp.where(mask_b, inhibit, 0.0), axis=-1, keepdims=True)
    excite, u = code_difference(excite, inhibit, mask_b, excite_sum, inhibit_sum)
    if cfg.nonnegative == "shift":
        lowest = jnp.min(jnp.where(mask_b, u, jnp.inf), axis=-1, keepdims=True)
    else:
        lowest = jnp.zeros_like(nearest)
    positive = _nonnegative(u, lowest, mask_b, cfg)
    total = jnp.sum(positive, axis=-1, keepdims=True)
    norms = CodeNormalisers(nearest, excite_sum, inhibit_sum, lowest, total)
    return norms, positive, excite, mask_b


def code_normalisers(
    position: jax.Array,
    centres: jax.Array,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    mask: jax.Array | None = None,
) -> CodeNormalisers:
    """The row reductions of :func:`encode` (``[..., 1]`` each), nothing ``[..., n_p]``
    kept: with :func:`code_from_normalisers` a kernel can rebuild the code
    elementwise wherever it is needed instead of reading it from memory."""
    return code_terms(position, centres, cfg, mask)[0]


def code_from_normalisers(
    position: jax.Array,
    centres: jax.Array,
    norms: CodeNormalisers,
    cfg: PlaceCellConfig = PlaceCellConfig(),
    mask: jax.Array | None = None,
) -> jax.Array:
    """The code ``[..., n_p]`` from its normalisers: elementwise in the cells."""
    mask_b = code_mask(mask, centres, position.ndim)
    d2 = squared_distances(position, centres)
    excite, inhibit = gaussians(d2, norms.nearest, cfg)
    excite, u = code_difference(
        excite, inhibit, mask_b, norms.excite_sum, norms.inhibit_sum
    )
    u = _nonnegative(u, norms.lowest, mask_b, cfg)
    return normalised_code(u, excite, norms.total)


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
