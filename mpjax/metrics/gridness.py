"""Rate maps, spatial autocorrelograms and grid scores (hexagonal and square).

The standard method (Sargolini et al. 2006; Banino et al. 2018, ``GridScorer`` of
deepmind/grid-cells; Sorscher et al. 2019):

1. :func:`ratemaps`: mean activation of each unit per spatial bin (``NaN`` = unvisited);
   :mod:`mpjax.metrics.ratemap` accumulates them chunk by chunk and counts the samples
   each bin averages.
2. :func:`autocorrelogram`: NaN-aware spatial autocorrelogram ("SAC"), the Pearson
   correlation of the map with itself shifted by every lag, over the visited overlap;
   ``[2 n_bins - 1, 2 n_bins - 1]``, zero lag at the centre.
3. :func:`gridness`: for each ring mask (inner radius ``mask_min * n_bins``, outer radii
   ``mask_max * n_bins``), the correlation of the masked SAC with itself rotated by
   30, 45, 60, 90, 120, 135 and 150 degrees; hexagonal score
   ``min(c60, c120) - max(c30, c90, c150)``, square score ``c90 - max(c45, c135)``;
   each score is the maximum over the ring masks (as ``GridScorer.get_scores``).

Support: by default (``support="disc"``) only the bins inside the map's inscribed disc
enter the SAC, so the SAC's support and every lag's overlap are rotation-invariant.
Banino's scorer uses the whole square box (``support="box"``); there the overlap of a
lag and the SAC's support have 90-degree symmetry, which gives maps without any grid a
high square score (one Gaussian field in the box's centre scores square 1.36 on 32 x 32
bins, 0.03 with the disc).

Per-example functions on one map; batch over units with ``jax.vmap`` (or the
:func:`grid_scores` convenience). Difference from Banino's code: the rotation uses
bilinear interpolation (``order=1``; scipy's default is cubic), and unvisited bins are
really masked out of the SAC (Banino's code zero-fills them).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.ndimage import map_coordinates

from mpjax.errors import UserError, require
from mpjax.metrics.ratemap import binned_sums, maps_from_sums

CORR_ANGLES = (30, 45, 60, 90, 120, 135, 150)  # degrees
SUPPORTS = ("disc", "box")
_MIN_VARIANCE = 1e-4  # of the standardised map, per SAC lag


@dataclasses.dataclass(frozen=True)
class GridScoreConfig:
    """Static settings of the grid score (Banino et al. 2018 defaults).

    Attributes:
        mask_min: inner ring radius, as a fraction of ``n_bins``.
        mask_max: outer ring radii, fractions of ``n_bins`` (one mask each).
        support: ``"disc"`` (bins inside the inscribed disc) or ``"box"`` (all bins,
            Banino's scorer).
    """

    mask_min: float = 0.2
    mask_max: tuple[float, ...] = tuple(float(v) for v in np.linspace(0.4, 1.0, 10))
    support: str = "disc"

    def __post_init__(self):
        require(
            self.support in SUPPORTS,
            f"support must be one of {SUPPORTS}, got {self.support!r}",
        )


def ratemaps(positions, activations, bounds, n_bins: int = 20):
    """Mean activation per spatial bin, for every unit (see :func:`_ratemaps`).

    ``bounds`` may be any sequence of 4 numbers; it is made a static tuple of floats.
    """
    try:
        bounds = tuple(float(b) for b in bounds)
    except (TypeError, ValueError):
        raise UserError(f"bounds must be 4 numbers, got {bounds!r}") from None
    return _ratemaps(positions, activations, bounds, int(n_bins))


@functools.partial(jax.jit, static_argnames=("bounds", "n_bins"))
def _ratemaps(
    positions, activations, bounds: tuple[float, float, float, float], n_bins=20
):
    """Mean activation per spatial bin, for every unit.

    Args:
        positions: ``[N, 2]`` positions (metres) ``(x, y)``.
        activations: ``[N, U]`` unit activations at those positions.
        bounds: ``(xmin, xmax, ymin, ymax)`` of the arena (metres), static; samples
            outside are ignored, samples on the upper edge join the last bin.
        n_bins: bins per axis (static).

    Returns:
        ``[U, n_bins, n_bins]`` indexed ``[unit, x_bin, y_bin]`` (as
        ``scipy.stats.binned_statistic_2d``); ``NaN`` where a bin has no sample.
        Samples with a non-finite position are dropped, and non-finite activations are
        dropped for their unit only.
    """
    require(
        np.ndim(positions) == 2 and np.shape(positions)[1] == 2,
        f"positions must be [N, 2], got shape {np.shape(positions)}",
    )
    require(
        np.ndim(activations) == 2
        and np.shape(activations)[0] == np.shape(positions)[0],
        f"activations must be [N, U] with N = {np.shape(positions)[0]}, got shape "
        f"{np.shape(activations)}",
    )
    require(
        len(bounds) == 4 and bounds[0] < bounds[1] and bounds[2] < bounds[3],
        f"bounds must be (xmin, xmax, ymin, ymax) with min < max, got {bounds}",
    )
    require(n_bins >= 1, f"n_bins must be >= 1, got {n_bins}")
    sums = binned_sums(positions, activations, bounds, n_bins)
    return maps_from_sums(sums, n_bins)


def _lagged_products(a, b, size):
    """``out[u, v] = sum_m a[m + L] b[m]`` with lags ``L = (n-1-u, n-1-v)``, via FFT."""
    n = a.shape[0]
    spec = jnp.fft.rfft2(a, s=(size, size)) * jnp.conj(jnp.fft.rfft2(b, s=(size, size)))
    circ = jnp.fft.irfft2(spec, s=(size, size))  # circ[L mod size]
    lags = (n - 1 - np.arange(2 * n - 1)) % size
    return circ[lags][:, lags]


@jax.jit
def autocorrelogram(ratemap):
    """NaN-aware spatial autocorrelogram of one rate map.

    Args:
        ratemap: ``[n, n]`` map; ``NaN`` bins are unvisited and excluded.

    Returns:
        ``[2n - 1, 2n - 1]`` Pearson correlation of the map with itself at every lag
        (centre = zero lag, value 1 for a non-constant map); 0 where the overlap has
        fewer than 2 bins or (nearly) no variance.
    """
    dtype = jnp.result_type(float)
    ratemap = jnp.asarray(ratemap, dtype)
    n = ratemap.shape[0]
    valid = jnp.isfinite(ratemap)
    w = valid.astype(dtype)
    n_valid = jnp.maximum(jnp.sum(w), 1.0)
    # Pearson correlation is invariant to affine rescaling of the whole map: standardise
    # first so that the float32 moment differences below do not cancel.
    mean = jnp.sum(jnp.where(valid, ratemap, 0.0)) / n_valid
    centred = jnp.where(valid, ratemap - mean, 0.0)
    scale = jnp.sqrt(jnp.sum(centred * centred) / n_valid)
    x = centred / jnp.where(scale > 0, scale, 1.0)
    size = 2 * n  # >= 2n - 1: no circular wrap-around
    pairs = jnp.round(_lagged_products(w, w, size))  # overlap sizes (integers)
    s1 = _lagged_products(x, w, size)
    s2 = _lagged_products(w, x, size)
    s1_sq = _lagged_products(x * x, w, size)
    s2_sq = _lagged_products(w, x * x, size)
    prod = _lagged_products(x, x, size)
    safe = jnp.maximum(pairs, 1.0)
    var1 = jnp.maximum(s1_sq / safe - (s1 / safe) ** 2, 0.0)
    var2 = jnp.maximum(s2_sq / safe - (s2 / safe) ** 2, 0.0)
    covar = prod / safe - s1 * s2 / (safe * safe)
    denom = jnp.sqrt(var1 * var2)
    # The map is standardised (variance 1), so float32/FFT round-off in the moments is
    # ~1e-6; overlaps with less variance than _MIN_VARIANCE count as constant.
    ok = (pairs > 1) & (var1 > _MIN_VARIANCE) & (var2 > _MIN_VARIANCE)
    corr = jnp.clip(covar / jnp.where(ok, denom, 1.0), -1.0, 1.0)
    return jnp.where(ok, corr, 0.0)


def disc_mask(n_bins: int) -> np.ndarray:
    """``[n, n]`` bool: bins whose centre lies in the disc inscribed in the map."""
    r = np.arange(n_bins) + 0.5 - n_bins / 2.0
    return r[:, None] ** 2 + r[None, :] ** 2 <= (n_bins / 2.0) ** 2


def ring_masks(n_bins: int, config: GridScoreConfig = GridScoreConfig()) -> np.ndarray:
    """Ring masks ``[M, 2 n_bins - 1, 2 n_bins - 1]`` (float 0/1) over SAC lags.

    A lag at distance ``r`` (bins) from the centre is in mask ``i`` iff
    ``mask_min * n_bins < r <= mask_max[i] * n_bins`` (Banino's ``circle_mask``).
    """
    offsets = np.arange(2 * n_bins - 1) - (n_bins - 1)
    r = np.sqrt(offsets[:, None] ** 2 + offsets[None, :] ** 2)
    masks = [
        (r <= hi * n_bins) & ~(r <= config.mask_min * n_bins) for hi in config.mask_max
    ]
    return np.stack(masks).astype(np.float64)


def rotate(image, angle_deg: float):
    """Rotate a square image about its centre, bilinear, zeros outside, static angle.

    Same geometry as ``scipy.ndimage.rotate(image, angle_deg, reshape=False, order=1)``:
    output pixel ``o`` samples the input at ``R (o - c) + c`` with
    ``R = [[cos, sin], [-sin, cos]]`` over ``(row, col)``.

    Args:
        image: ``[S, S]``.
        angle_deg: angle in degrees (Python float).

    Returns:
        ``[S, S]`` rotated image.
    """
    size = image.shape[0]
    centre = (size - 1) / 2.0
    theta = np.deg2rad(angle_deg)
    c, s = np.cos(theta), np.sin(theta)
    rows, cols = np.meshgrid(
        np.arange(size) - centre, np.arange(size) - centre, indexing="ij"
    )
    src_rows = c * rows + s * cols + centre
    src_cols = -s * rows + c * cols + centre
    coords = [jnp.asarray(src_rows, image.dtype), jnp.asarray(src_cols, image.dtype)]
    return map_coordinates(image, coords, order=1, mode="constant", cval=0.0)


def _scores_for_masks(sac, masks):
    """Hexagonal and square scores ``([M], [M])`` of one SAC for each ring mask."""
    rotated = jnp.stack([rotate(sac, a) for a in CORR_ANGLES])  # [A, S, S]
    area = jnp.sum(masks, axis=(1, 2))  # [M]
    mean = jnp.einsum("mij,ij->m", masks, sac) / area  # [M]
    centred = (sac[None] - mean[:, None, None]) * masks  # [M, S, S]
    variance = jnp.sum(centred * centred, axis=(1, 2)) / area + 1e-5
    # (rotated - mean) * mask, correlated with the centred masked SAC
    cross = (
        jnp.einsum("mij,aij->ma", centred, rotated)
        - mean[:, None] * jnp.sum(centred, axis=(1, 2))[:, None]
    )
    corr = cross / area[:, None] / variance[:, None]  # [M, A]
    c = {a: corr[:, i] for i, a in enumerate(CORR_ANGLES)}
    hexagonal = jnp.minimum(c[60], c[120]) - jnp.maximum(
        jnp.maximum(c[30], c[90]), c[150]
    )
    square = c[90] - jnp.maximum(c[45], c[135])
    return hexagonal, square


@functools.partial(jax.jit, static_argnames=("config",))
def gridness(ratemap, config: GridScoreConfig = GridScoreConfig()):
    """Hexagonal (60-degree) and square (90-degree) grid scores of one rate map.

    Args:
        ratemap: ``[n, n]`` rate map (``NaN`` = unvisited bin).
        config: ring masks and support (static).

    Returns:
        ``(hexagonal_score, square_score)``: scalars, each the maximum over ring masks.
    """
    n = ratemap.shape[0]
    require(
        ratemap.ndim == 2 and ratemap.shape[1] == n, "ratemap must be square [n, n]"
    )
    if config.support == "disc":
        ratemap = jnp.where(jnp.asarray(disc_mask(n)), ratemap, jnp.nan)
    sac = autocorrelogram(ratemap)
    masks = jnp.asarray(ring_masks(n, config), sac.dtype)
    hexagonal, square = _scores_for_masks(sac, masks)
    return jnp.max(hexagonal), jnp.max(square)


@functools.partial(jax.jit, static_argnames=("config",))
def grid_scores(maps, config: GridScoreConfig = GridScoreConfig()):
    """:func:`gridness` of a batch of rate maps ``[U, n, n]`` -> ``([U], [U])``."""
    return jax.vmap(functools.partial(gridness, config=config))(maps)
