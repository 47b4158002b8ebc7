"""Rate maps accumulated chunk by chunk, and how many samples each bin averages.

A rate map is the mean activation of a unit per spatial bin. Its noise falls with the
number of samples a bin averages, so a map is only as good as its samples per bin: the
reference analysis of Sorscher et al. 2019 averages 200,000 positions over 20 x 20 bins,
500 samples a bin (:data:`REFERENCE_SAMPLES_PER_BIN`; docs/metrics.md).

* :func:`binned_sums`: per-bin sums, counts and visits of one chunk of samples
  (jittable, fixed shapes, ``segment_sum``); chunks add up with :func:`add_sums`, so
  any number of samples is binned in bounded memory.
* :func:`maps_from_sums`: ``[U, n_bins, n_bins]`` mean per bin (``NaN`` = unvisited).
* :func:`coverage`: mean samples per bin and the fraction of empty bins.
* :func:`trajectories_for`: trajectories needed for a target of samples per bin.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

REFERENCE_SAMPLES_PER_BIN = 500  # Sorscher et al.: 50 x 200 x 20 positions / 20 x 20


class BinnedSums(NamedTuple):
    """Per-bin accumulators of samples, bins flattened as ``x_bin * n_bins + y_bin``.

    Attributes:
        total: ``[n_bins * n_bins, U]`` sum of the finite activations per bin.
        count: ``[n_bins * n_bins, U]`` their number (a non-finite activation is
            dropped for its unit only).
        visits: ``[n_bins * n_bins]`` samples per bin (positions inside the bounds).
    """

    total: jax.Array
    count: jax.Array
    visits: jax.Array


def bin_index(coord, low: float, high: float, n_bins: int):
    """Bin of each coordinate (``[N]`` int32) and whether it lies in ``[low, high]``."""
    inside = (coord >= low) & (coord <= high)
    idx = jnp.floor((coord - low) / (high - low) * n_bins).astype(jnp.int32)
    return jnp.clip(idx, 0, n_bins - 1), inside  # the upper edge joins the last bin


@functools.partial(jax.jit, static_argnames=("bounds", "n_bins"))
def binned_sums(
    positions, activations, bounds: tuple[float, float, float, float], n_bins: int
) -> BinnedSums:
    """Per-bin sums of one chunk of samples.

    Args:
        positions: ``[N, 2]`` positions (metres) ``(x, y)``; samples outside
            ``bounds`` or with a non-finite position are ignored, samples on the upper
            edge join the last bin.
        activations: ``[N, U]`` activations at those positions.
        bounds: ``(xmin, xmax, ymin, ymax)`` (metres), static.
        n_bins: bins per axis (static).

    Returns:
        :class:`BinnedSums` of the chunk.
    """
    dtype = jnp.result_type(float)
    positions = jnp.asarray(positions, dtype)
    activations = jnp.asarray(activations, dtype)
    xmin, xmax, ymin, ymax = bounds
    ix, in_x = bin_index(positions[:, 0], xmin, xmax, n_bins)
    iy, in_y = bin_index(positions[:, 1], ymin, ymax, n_bins)
    bin_id = ix * n_bins + iy  # [N]
    inside = in_x & in_y  # [N]; False for a NaN position
    keep = inside[:, None] & jnp.isfinite(activations)  # [N, U]
    segments = n_bins * n_bins
    return BinnedSums(
        total=jax.ops.segment_sum(
            jnp.where(keep, activations, 0.0), bin_id, num_segments=segments
        ),
        count=jax.ops.segment_sum(keep.astype(dtype), bin_id, num_segments=segments),
        visits=jax.ops.segment_sum(inside.astype(dtype), bin_id, num_segments=segments),
    )


def add_sums(a: BinnedSums, b: BinnedSums) -> BinnedSums:
    """The accumulators of two chunks together."""
    return BinnedSums(*(x + y for x, y in zip(a, b, strict=True)))


def maps_from_sums(sums: BinnedSums, n_bins: int) -> jax.Array:
    """``[U, n_bins, n_bins]`` mean per bin, indexed ``[unit, x_bin, y_bin]`` (as
    ``scipy.stats.binned_statistic_2d``); ``NaN`` where a unit has no sample."""
    count = sums.count
    mean = jnp.where(count > 0, sums.total / jnp.maximum(count, 1.0), jnp.nan)
    return mean.T.reshape(mean.shape[1], n_bins, n_bins)


def coverage(visits) -> tuple[jax.Array, jax.Array]:
    """``(samples_per_bin_mean, empty_bin_fraction)`` of visit counts ``[B]``."""
    visits = jnp.asarray(visits)
    return jnp.mean(visits), jnp.mean((visits == 0).astype(visits.dtype))


def trajectories_for(samples_per_bin: float, n_bins: int, steps: int) -> int:
    """Trajectories of ``steps`` binned positions that give ``samples_per_bin`` on
    average over ``n_bins x n_bins`` bins (host integer, at least 1)."""
    return max(1, math.ceil(samples_per_bin * n_bins * n_bins / steps))
