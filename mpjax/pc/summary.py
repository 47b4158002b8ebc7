"""Tables and figures of PC evaluations (``eval.json`` summaries of
:mod:`mpjax.pc.evaluate`): H(k), LCMC(k), position-probe and next-image errors per
model, changes relative to a baseline model.

Over several seeds (:func:`seed_table`): a model's value is the mean over its seeds with
a 95 % Student-t interval (n - 1 degrees of freedom), and its change versus the
baseline is the mean of the per-seed paired differences (same seed, same scene) with
its own 95 % t interval. One seed gives no interval.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

from mpjax.io import atomic_write_bytes

#: Display name of each constraint (``ConstraintConfig.kind``).
LABELS = {
    "none": "PC",
    "velocity": "PC + velocity input",
    "rate-pi": "PC + rate-based PI",
    "brain-pi": "PC + brain-inspired PI",
    "oracle": "PC + oracle place code",
}
#: (summary key, higher is better, digits) of :func:`results_table`.
TABLE_METRICS = (
    ("H_mean", True, 4),
    ("LCMC_mean", True, 4),
    ("position_error_m", False, 4),
    ("next_image_error", False, 5),
)


def relative_change(value: float, baseline: float, higher_is_better: bool) -> str:
    """``"+12.3%"`` from ``baseline`` to ``value``; ``" (worse)"`` added if worse."""
    if value is None or baseline is None or baseline == 0:
        return "n/a"
    change = (value - baseline) / abs(baseline) * 100
    good = change > 0 if higher_is_better else change < 0
    return f"{change:+.1f}%{'' if good else ' (worse)'}"


def results_table(rows: list[tuple[str, dict]], baseline: dict | None = None) -> str:
    """Markdown table of ``rows`` (label, summary); with ``baseline``, every other
    row's cells show their change relative to it."""
    lines = [
        "| model | H(k) mean | LCMC(k) mean | position error (m) | next-image error |",
        "|---|---|---|---|---|",
    ]
    for label, s in rows:
        cells = []
        for key, higher, digits in TABLE_METRICS:
            cell = f"{s[key]:.{digits}f}"
            if baseline is not None and s is not baseline:
                cell += f" ({relative_change(s[key], baseline[key], higher)})"
            cells.append(cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


class Metric(NamedTuple):
    """A column of :func:`seed_table`: summary ``key``, header ``label``, whether a
    higher value is better, and the digits shown."""

    key: str
    label: str
    higher_is_better: bool
    digits: int


#: the columns of :func:`seed_table` by default (those of :func:`results_table`).
SEED_METRICS = (
    Metric("H_mean", "H(k) mean", True, 4),
    Metric("LCMC_mean", "LCMC(k) mean", True, 4),
    Metric("position_error_m", "position error (m)", False, 4),
    Metric("next_image_error", "next-image error", False, 5),
)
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


def seed_values(per_seed: Mapping[int, dict], key: str) -> dict[int, float]:
    """``{seed: summary[key]}`` of the seeds whose summary has ``key``."""
    return {
        seed: float(s[key])
        for seed, s in per_seed.items()
        if s is not None and s.get(key) is not None
    }


def seed_table(
    rows: Sequence[tuple[str, Mapping[int, dict]]],
    baseline: Mapping[int, dict] | None = None,
    metrics: Sequence[Metric] = SEED_METRICS,
    percent: bool = True,
    paper: Mapping[str, Mapping[str, float]] | None = None,
) -> str:
    """Markdown table of ``rows`` (label, ``{seed: summary}``): per metric the mean over
    seeds [95 % t interval]; with ``baseline`` (``{seed: summary}``), a ``vs`` column
    per metric with the mean per-seed paired change (percent or absolute) [its 95 % t
    interval], ``-`` in the baseline's own row. ``paper``: ``{label: {key: value}}``,
    shown in a ``paper`` column after each metric that has one."""
    with_paper = {
        m.key for m in metrics if paper and any(m.key in p for p in paper.values())
    }
    head, rule = ["model", "seeds"], ["---", "---:"]
    for m in metrics:
        head.append(m.label)
        rule.append("---")
        if m.key in with_paper:
            head.append("paper")
            rule.append("---:")
        if baseline is not None:
            head.append(f"vs PC{' (%)' if percent else ''}")
            rule.append("---")
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(rule) + "|"]
    for label, per_seed in rows:
        cells = [label, str(len(per_seed))]
        for m in metrics:
            values = seed_values(per_seed, m.key)
            cells.append(format_interval(t_interval(list(values.values())), m.digits))
            if m.key in with_paper:
                given = (paper or {}).get(label, {}).get(m.key)
                cells.append("" if given is None else f"{given:.{m.digits}f}")
            if baseline is not None:
                if per_seed is baseline:
                    cells.append("-")
                else:
                    change = paired_change(
                        values, seed_values(baseline, m.key), percent
                    )
                    cells.append(
                        format_change(change, m.higher_is_better, percent, m.digits)
                    )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def seeds_note(n_seeds: int) -> str:
    """The sentence a multi-seed table carries."""
    if n_seeds <= 1:
        return "1 seed: values of that seed, no interval."
    return (
        f"{n_seeds} seeds, 95 % t interval: each value is the mean over seeds "
        "[95 % Student-t interval over seeds]; a change versus PC is the mean of "
        "the per-seed paired differences (same seed) [its 95 % t interval]."
    )


def mean_summary(per_seed: Mapping[int, dict]) -> dict:
    """The seeds' summaries (``{seed: summary}``, at least one) averaged, for figures:
    the scalars of :data:`SEED_METRICS` and the ``H`` / ``LCMC`` curves over the ``ks``
    every seed has."""
    summaries = [s for _, s in sorted(per_seed.items())]
    out = dict(summaries[0])
    for m in SEED_METRICS:
        out[m.key] = t_interval(list(seed_values(per_seed, m.key).values())).mean
    if all("ks" in s for s in summaries):
        ks = sorted(set.intersection(*(set(s["ks"]) for s in summaries)))
        out["ks"] = ks
        for curve in ("H", "LCMC"):
            stacked = [
                [dict(zip(s["ks"], s[curve], strict=True))[k] for k in ks]
                for s in summaries
            ]
            out[curve] = np.mean(np.asarray(stacked, np.float64), axis=0).tolist()
    return out


def _save(fig: Figure, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def curves_figure(path: Path, panels: list[tuple[str, list[tuple[str, dict]]]]) -> None:
    """PNG of H(k) (top) and LCMC(k) (bottom): a column per panel (title, rows), a
    line per model."""
    fig = Figure(figsize=(4.2 * len(panels), 6.4))
    axes = fig.subplots(2, len(panels), squeeze=False)
    for col, (title, rows) in enumerate(panels):
        for label, s in rows:
            axes[0, col].plot(s["ks"], s["H"], marker=".", label=label)
            axes[1, col].plot(s["ks"], s["LCMC"], marker=".", label=label)
        axes[0, col].set(title=title, ylabel="H(k)")
        axes[1, col].set(xlabel="k", ylabel="LCMC(k)")
    axes[0, 0].legend(fontsize=7)
    _save(fig, path)


def bar_figure(path: Path, rows: list[tuple[str, dict]], keys: list[tuple[str, str]]):
    """PNG of bars per model, one panel per ``(summary key, axis label)``."""
    fig = Figure(figsize=(3.6 * len(keys), 3.4))
    axes = fig.subplots(1, len(keys), squeeze=False)
    labels = [label for label, _ in rows]
    for ax, (key, name) in zip(axes[0], keys, strict=True):
        ax.bar(range(len(rows)), [s[key] for _, s in rows], color="C0")
        ax.set_xticks(range(len(rows)), labels, rotation=30, ha="right", fontsize=7)
        ax.set(ylabel=name)
    _save(fig, path)
