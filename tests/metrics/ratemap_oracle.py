"""The tests' float64 oracle for rate maps: scipy's binned mean of one unit."""

import numpy as np
import scipy.stats


def scipy_ratemap(pos, act, unit: int, bounds, n_bins: int) -> np.ndarray:
    """``[n_bins, n_bins]`` mean of ``act[:, unit]`` per bin over the finite samples
    (NaN where none fall), as ``scipy.stats.binned_statistic_2d`` bins."""
    ok = np.isfinite(act[:, unit]) & np.all(np.isfinite(pos), axis=1)
    return scipy.stats.binned_statistic_2d(
        pos[ok, 0],
        pos[ok, 1],
        act[ok, unit],
        statistic="mean",
        bins=n_bins,
        range=[bounds[:2], bounds[2:]],
    ).statistic
