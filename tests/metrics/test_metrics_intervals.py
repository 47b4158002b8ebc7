"""mpjax.metrics.intervals: t intervals and paired changes against scipy.stats
(float64), and the change cells' signs."""

import math

import numpy as np
import pytest
from scipy import stats

from mpjax.metrics import intervals as I


@pytest.mark.parametrize("n", [2, 3, 7])
def test_t_interval_matches_scipy(n):
    values = np.random.default_rng(n).normal(0.3, 0.05, n)
    iv = I.t_interval(values.tolist())
    low, high = stats.t.interval(
        0.95, n - 1, loc=values.mean(), scale=stats.sem(values)
    )
    assert iv.n == n
    np.testing.assert_allclose(iv.mean, values.mean(), rtol=1e-14)
    np.testing.assert_allclose([iv.low, iv.high], [low, high], rtol=1e-12)


def test_one_seed_has_no_interval_and_nans_are_left_out():
    iv = I.t_interval([0.5, math.nan, None])
    assert iv.n == 1 and iv.mean == 0.5
    assert math.isnan(iv.low) and math.isnan(iv.high)
    assert I.format_interval(iv, 3) == "0.500"
    assert I.t_interval([]).n == 0 and I.format_interval(I.t_interval([]), 3) == "n/a"


def test_paired_change_matches_scipy_ttest_rel():
    rng = np.random.default_rng(0)
    base = rng.normal(1.0, 0.1, 5)
    model = base - 0.05 + rng.normal(0.0, 0.02, 5)
    seeds = [3, 4, 5, 6, 7]
    values = dict(zip(seeds, model.tolist(), strict=True))
    baselines = dict(zip(seeds, base.tolist(), strict=True))
    baselines[9] = 2.0  # a seed without the model: not paired
    iv = I.paired_change(values, baselines, percent=False)
    ref = stats.ttest_rel(model, base).confidence_interval(0.95)
    assert iv.n == 5
    np.testing.assert_allclose(iv.mean, (model - base).mean(), rtol=1e-12)
    np.testing.assert_allclose([iv.low, iv.high], [ref.low, ref.high], rtol=1e-12)
    percent = I.paired_change(values, baselines, percent=True)
    d = 100.0 * (model - base) / np.abs(base)
    low, high = stats.t.interval(0.95, 4, loc=d.mean(), scale=stats.sem(d))
    np.testing.assert_allclose(
        [percent.mean, percent.low, percent.high], [d.mean(), low, high], rtol=1e-12
    )


def test_change_cells_mark_the_worse_direction():
    better = I.Interval(-12.34, -20.0, -4.5, 3)
    assert I.format_change(better, False, True, 4) == "-12.3% [-20.0, -4.5]"
    assert I.format_change(better, True, True, 4).endswith(" (worse)")
    one = I.Interval(0.0123, math.nan, math.nan, 1)
    assert I.format_change(one, True, False, 4) == "+0.0123"
    zero = I.Interval(0.0, -0.1, 0.1, 3)  # no change is not "worse"
    assert "(worse)" not in I.format_change(zero, True, False, 2)
    assert "(worse)" not in I.format_change(zero, False, False, 2)
