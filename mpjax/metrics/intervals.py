"""Means over seeds with Student-t intervals, and per-seed paired changes: the
statistics of every PI and PC report.

A value over ``n`` seeds is their mean with a 95 % t interval (``n - 1`` degrees of
freedom); a change against a baseline is the mean of the per-seed paired differences
(same seed) with its own interval. One seed gives no interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from scipy import stats

#: The intervals' confidence level.
CONFIDENCE = 0.95


class Interval(NamedTuple):
    """Mean of ``n`` values with its two-sided t interval (``low``, ``high``: NaN for
    ``n < 2``; every field NaN for ``n == 0``)."""

    mean: float
    low: float
    high: float
    n: int


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> Interval:
    """The mean of the finite ``values`` ``[n]`` and its Student-t interval,
    ``mean -/+ t_{(1 + confidence) / 2, n - 1} * sd / sqrt(n)`` (``sd`` with ``n - 1``);
    in float64."""
    v = np.asarray([x for x in values if x is not None], np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0)
    mean = float(v.mean())
    if n < 2:
        return Interval(mean, math.nan, math.nan, 1)
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * float(
        v.std(ddof=1) / math.sqrt(n)
    )
    return Interval(mean, mean - half, mean + half, n)


def paired_differences(
    values: Mapping[int, float], baselines: Mapping[int, float], percent: bool
) -> list[float]:
    """Per seed present in both mappings (``{seed: value}``), in seed order:
    ``value - baseline``, or ``100 (value - baseline) / |baseline|`` with ``percent``
    (seeds whose baseline is 0 or missing a value are left out)."""
    out = []
    for seed in sorted(set(values) & set(baselines)):
        v, b = values[seed], baselines[seed]
        if v is None or b is None or not (math.isfinite(v) and math.isfinite(b)):
            continue
        if percent:
            if b == 0:
                continue
            out.append(100.0 * (v - b) / abs(b))
        else:
            out.append(v - b)
    return out


def paired_change(
    values: Mapping[int, float],
    baselines: Mapping[int, float],
    percent: bool = True,
    confidence: float = CONFIDENCE,
) -> Interval:
    """:func:`t_interval` of :func:`paired_differences`."""
    return t_interval(paired_differences(values, baselines, percent), confidence)


def format_interval(iv: Interval, digits: int, signed: bool = False) -> str:
    """``"0.123 [0.101, 0.145]"`` (``"0.123"`` without an interval, ``"n/a"`` without
    values); ``signed``: ``"+1.2 [-0.3, +2.7]"``."""
    if iv.n == 0 or not math.isfinite(iv.mean):
        return "n/a"
    spec = f"{'+' if signed else ''}.{digits}f"
    text = format(iv.mean, spec)
    if math.isfinite(iv.low):
        text += f" [{format(iv.low, spec)}, {format(iv.high, spec)}]"
    return text


def format_change(
    iv: Interval, higher_is_better: bool, percent: bool, digits: int
) -> str:
    """A change cell: ``"+12.3% [+5.0, +19.6]"`` (percent) or the absolute difference
    at ``digits``; ``" (worse)"`` when the mean change is for the worse (none for 0)."""
    if iv.n == 0 or not math.isfinite(iv.mean):
        return "n/a"
    text = format_interval(iv, 1 if percent else digits, signed=True)
    if percent:
        head, _, rest = text.partition(" ")
        text = head + "%" + (" " + rest if rest else "")
    worse = iv.mean < 0 if higher_is_better else iv.mean > 0
    return text + (" (worse)" if worse else "")
