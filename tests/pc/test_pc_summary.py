"""mpjax.pc.summary over seeds: t intervals and paired changes against scipy.stats
(float64), pairing by seed, and the markdown table's cells."""

import math

import numpy as np
import pytest
from scipy import stats

from mpjax.pc import summary as S


@pytest.mark.parametrize("n", [2, 3, 7])
def test_t_interval_matches_scipy(n):
    values = np.random.default_rng(n).normal(0.3, 0.05, n)
    iv = S.t_interval(values.tolist())
    low, high = stats.t.interval(
        0.95, n - 1, loc=values.mean(), scale=stats.sem(values)
    )
    assert iv.n == n
    np.testing.assert_allclose(iv.mean, values.mean(), rtol=1e-14)
    np.testing.assert_allclose([iv.low, iv.high], [low, high], rtol=1e-12)


def test_one_seed_has_no_interval_and_nans_are_left_out():
    iv = S.t_interval([0.5, math.nan, None])
    assert iv.n == 1 and iv.mean == 0.5
    assert math.isnan(iv.low) and math.isnan(iv.high)
    assert S.format_interval(iv, 3) == "0.500"
    assert S.t_interval([]).n == 0 and S.format_interval(S.t_interval([]), 3) == "n/a"


def test_paired_change_matches_scipy_ttest_rel():
    rng = np.random.default_rng(0)
    base = rng.normal(1.0, 0.1, 5)
    model = base - 0.05 + rng.normal(0.0, 0.02, 5)
    seeds = [3, 4, 5, 6, 7]
    values = dict(zip(seeds, model.tolist(), strict=True))
    baselines = dict(zip(seeds, base.tolist(), strict=True))
    baselines[9] = 2.0  # a seed without the model: not paired
    iv = S.paired_change(values, baselines, percent=False)
    ref = stats.ttest_rel(model, base).confidence_interval(0.95)
    assert iv.n == 5
    np.testing.assert_allclose(iv.mean, (model - base).mean(), rtol=1e-12)
    np.testing.assert_allclose([iv.low, iv.high], [ref.low, ref.high], rtol=1e-12)
    percent = S.paired_change(values, baselines, percent=True)
    d = 100.0 * (model - base) / np.abs(base)
    low, high = stats.t.interval(0.95, 4, loc=d.mean(), scale=stats.sem(d))
    np.testing.assert_allclose(
        [percent.mean, percent.low, percent.high], [d.mean(), low, high], rtol=1e-12
    )


def test_change_cells_mark_the_worse_direction():
    better = S.Interval(-12.34, -20.0, -4.5, 3)
    assert S.format_change(better, False, True, 4) == "-12.3% [-20.0, -4.5]"
    assert S.format_change(better, True, True, 4).endswith(" (worse)")
    one = S.Interval(0.0123, math.nan, math.nan, 1)
    assert S.format_change(one, True, False, 4) == "+0.0123"
    zero = S.Interval(0.0, -0.1, 0.1, 3)  # no change is not "worse"
    assert "(worse)" not in S.format_change(zero, True, False, 2)
    assert "(worse)" not in S.format_change(zero, False, False, 2)


def _summary(h, pos):
    return {
        "H_mean": h,
        "LCMC_mean": h / 2,
        "position_error_m": pos,
        "next_image_error": 0.01,
        "ks": [1, 2],
        "H": [h, h],
        "LCMC": [h / 2, h / 2],
    }


def test_seed_table_gives_means_intervals_and_paired_changes():
    base = {0: _summary(0.5, 0.2), 1: _summary(0.6, 0.3)}
    model = {0: _summary(0.55, 0.1), 1: _summary(0.66, 0.15)}
    text = S.seed_table([("PC", base), ("PC + PI", model)], base)
    lines = text.splitlines()
    assert lines[0].startswith("| model | seeds | H(k) mean | vs PC (%) |")
    assert len(lines) == 4
    pc, pi = (line.split(" | ") for line in lines[2:])
    assert pc[1] == "2" and pc[3] == "-"
    h = S.t_interval([0.55, 0.66])
    assert pi[2] == f"{h.mean:.4f} [{h.low:.4f}, {h.high:.4f}]"
    assert pi[3].startswith("+10.0% [+10.0, +10.0]")  # both seeds +10 %
    assert pi[7].startswith("-50.0%") and "(worse)" not in pi[7]
    absolute = S.seed_table([("PC", base), ("PC + PI", model)], base, percent=False)
    assert "| vs PC |" in absolute.splitlines()[0]
    single = S.seed_table([("PC", {0: base[0]})], None)
    assert "[" not in single and "vs PC" not in single
    mean = S.mean_summary(model)
    np.testing.assert_allclose(mean["H"], [0.605, 0.605])
    np.testing.assert_allclose(mean["position_error_m"], 0.125)
    assert "2 seeds, 95 % t interval" in S.seeds_note(2)
    assert "no interval" in S.seeds_note(1)
