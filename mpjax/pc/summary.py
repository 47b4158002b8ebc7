"""Tables and figures of PC evaluations (``eval.json`` summaries of
:mod:`mpjax.pc.evaluate`): H(k), LCMC(k), position-probe and next-image errors per
model, changes relative to a baseline model.

Over several seeds (:func:`seed_table`): a model's value is the mean over its seeds with
a 95 % Student-t interval (n - 1 degrees of freedom), and its change versus the
baseline is the mean of the per-seed paired differences (same seed, same scene) with
its own 95 % t interval. One seed gives no interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

from mpjax.io import atomic_write_figure

#: Display name of each constraint (``ConstraintConfig.kind``).
LABELS = {
    "none": "PC",
    "velocity": "PC + velocity input",
    "rate-pi": "PC + rate-based PI",
    "brain-pi": "PC + brain-inspired PI",
    "oracle": "PC + oracle place code",
    "oracle-absolute": "PC + absolute-position oracle (diagnostic)",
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


# --------------------------------------------------------------------------------------
# Figures: the drawing helpers of every report (experiments/_style.py builds on them)
# --------------------------------------------------------------------------------------

#: One colour per self-motion source (:data:`LABELS`' keys), in the paper's order:
#: plain PC grey, the rate- and brain-inspired PIs in the colours of their PI variants
#: (Okabe-Ito and Tol colours, colour-blind safe).
PC_COLORS = {
    "none": "#7f7f7f",
    "velocity": "#56b4e9",
    "rate-pi": "#0072b2",
    "brain-pi": "#d55e00",
    "oracle": "#882255",
}
#: Colours for models that are no self-motion source of :data:`LABELS`, in turn.
OTHER_COLORS = ("#009e73", "#cc79a7", "#e69f00", "#f0e442", "#56b4e9", "#999999")
#: Figure width (inches): 770 px at :data:`DPI`, a README column.
FIGURE_WIDTH = 7.0
#: Height of one row of panels (inches).
PANEL_HEIGHT = 2.4
DPI = 110
#: At most this many seeds are also drawn one by one (faint points).
SEED_POINTS = 5
FONT_SIZE = 8.0


def figure(
    rows: int = 1,
    cols: int = 1,
    width: float = FIGURE_WIDTH,
    panel_height: float = PANEL_HEIGHT,
    **subplots,
):
    """A constrained-layout figure (labels never overlap) of ``rows x cols`` styled
    panels; returns ``(fig, axes [rows, cols])``."""
    fig = Figure(figsize=(width, panel_height * rows), layout="constrained")
    fig.get_layout_engine().set(w_pad=0.04, h_pad=0.04, wspace=0.02, hspace=0.02)
    axes = fig.subplots(rows, cols, squeeze=False, **subplots)
    for ax in axes.flat:
        style_axes(ax)
    return fig, axes


def compact_number(value: float, _position=None) -> str:
    """A tick label: ``50000 -> "50k"``, ``1.5e6 -> "1.5M"``, ``0.25 -> "0.25"``,
    ``4e-5 -> "4e-5"``: at most three significant digits, never a power of ten."""
    if not math.isfinite(value):
        return ""
    magnitude = abs(value)
    if magnitude == 0:
        return "0"
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if magnitude >= scale:
            return f"{value / scale:.3g}{suffix}"
    if magnitude < 1e-3:
        mantissa, exponent = f"{value:.1e}".split("e")
        return f"{float(mantissa):g}e{int(exponent)}"
    return f"{value:.3g}"


def style_axes(ax) -> None:
    """The house look of a panel: compact tick numbers, no top/right frame, a faint
    grid, :data:`FONT_SIZE` text."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
        axis.set_major_formatter(FuncFormatter(compact_number))
        axis.label.set_fontsize(FONT_SIZE)
    ax.title.set_fontsize(FONT_SIZE + 1)
    ax.tick_params(labelsize=FONT_SIZE - 1)
    ax.spines[["top", "right"]].set_visible(False)
    ax.grid(True, alpha=0.25, lw=0.6)
    ax.set_axisbelow(True)


def log_axis(ax, axis: str = "y") -> None:
    """A log scale whose ticks read as numbers (``2``, ``5``, ``10``, ``20k``) at 1, 2
    and 5 per decade, minor ticks unlabelled."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    getattr(ax, f"set_{axis}scale")("log")
    target = getattr(ax, f"{axis}axis")
    target.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    target.set_major_formatter(FuncFormatter(compact_number))
    target.set_minor_formatter(NullFormatter())


def color_of(label: str, colors: Mapping[str, str] | None = None, index: int = 0):
    """The colour of a model: ``colors[label]``, else that of the self-motion source
    whose :data:`LABELS` name ``label`` is, else :data:`OTHER_COLORS` ``[index]``."""
    if colors and label in colors:
        return colors[label]
    for kind, name in LABELS.items():
        if label == name:
            return PC_COLORS[kind]
    return OTHER_COLORS[index % len(OTHER_COLORS)]


def band(ax, x, curves, color, label: str | None = None, points: bool = False):
    """A mean curve over seeds with its 95 % t band (:func:`t_interval` at every x;
    none for one seed).

    Args:
        x: ``[n_x]`` abscissae.
        curves: ``[n_seeds, n_x]`` (NaN: missing).
        points: also draw each seed as faint points (at most :data:`SEED_POINTS`).

    Returns:
        the mean curve's line (a legend handle).
    """
    curves = np.atleast_2d(np.asarray(curves, np.float64))
    x = np.asarray(x, np.float64)
    intervals = [t_interval(curves[:, j]) for j in range(curves.shape[1])]
    mean = np.asarray([iv.mean for iv in intervals])
    (line,) = ax.plot(x, mean, color=color, lw=1.4, label=label)
    if curves.shape[0] > 1:
        low = np.asarray([iv.low for iv in intervals])
        high = np.asarray([iv.high for iv in intervals])
        ax.fill_between(x, low, high, color=color, alpha=0.22, lw=0)
        if points and curves.shape[0] <= SEED_POINTS:
            for curve in curves:
                ax.plot(x, curve, ".", color=color, alpha=0.35, ms=3, zorder=1.5)
    return line


def bars(ax, groups, colors, width: float = 0.8):
    """Bars of means over seeds with 95 % t error bars, each seed a faint point (at
    most :data:`SEED_POINTS`).

    Args:
        groups: ``[(group label, [seed values per bar])]``: a cluster of bars per
            group (ticks name the groups when there are several).
        colors: one colour per bar of a group.
    """
    n_bars = max((len(values) for _, values in groups), default=0)
    step = width / max(n_bars, 1)
    for g, (_, per_bar) in enumerate(groups):
        for b, values in enumerate(per_bar):
            iv = t_interval(values)
            if iv.n == 0:
                continue
            x = g + (b - (n_bars - 1) / 2) * step
            spread = 0.0 if iv.n < 2 else (iv.high - iv.low) / 2
            ax.bar(x, iv.mean, step * 0.9, color=colors[b], alpha=0.85)
            if iv.n > 1:
                ax.errorbar(
                    x, iv.mean, yerr=spread, color="black", capsize=2.5, lw=1, ms=0
                )
                if iv.n <= SEED_POINTS:
                    finite = [v for v in values if v is not None and math.isfinite(v)]
                    offsets = np.linspace(-0.2, 0.2, len(finite)) * step
                    ax.plot(
                        x + offsets,
                        finite,
                        "o",
                        color="black",
                        alpha=0.35,
                        ms=2.5,
                        zorder=3,
                    )
    if len(groups) > 1:
        ax.set_xticks(range(len(groups)), [name for name, _ in groups])
    else:
        ax.set_xticks([])
    ax.axhline(0, color="black", lw=0.6)


def _seeds(data: Mapping) -> list[dict]:
    """The summaries of a model: ``{seed: summary}`` or one summary."""
    if data and all(isinstance(k, int | np.integer) for k in data):
        return [s for _, s in sorted(data.items()) if s is not None]
    return [data]


def _per_seed(data: Mapping) -> dict:
    """``{seed: summary}`` of a model given as that or as one summary (seed 0)."""
    if data and all(isinstance(k, int | np.integer) for k in data):
        return {int(k): s for k, s in data.items() if s is not None}
    return {0: data}


def _legend(fig, handles, labels) -> None:
    if handles:
        fig.legend(
            handles,
            labels,
            loc="outside lower center",
            ncol=min(len(labels), 3),
            fontsize=FONT_SIZE - 0.5,
            frameon=False,
        )


def _save(fig: Figure, path: Path) -> None:
    atomic_write_figure(path, fig, dpi=DPI)


def curves_figure(
    path: Path,
    panels: list[tuple[str, list[tuple[str, Mapping]]]],
    colors: Mapping[str, str] | None = None,
) -> None:
    """PNG of H(k) (top) and LCMC(k) (bottom): a column per panel (title, rows), a
    curve per model; a model given as ``{seed: summary}`` is its mean over seeds with
    a 95 % t band and each seed as faint points (one summary: its curve alone)."""
    fig, axes = figure(2, len(panels), width=min(FIGURE_WIDTH, 3.0 + 2.6 * len(panels)))
    order: dict[str, object] = {}
    for col, (title, rows) in enumerate(panels):
        for i, (label, data) in enumerate(rows):
            summaries = [s for s in _seeds(data) if "ks" in s]
            if not summaries:
                continue
            ks = sorted(set.intersection(*(set(s["ks"]) for s in summaries)))
            color = color_of(label, colors, i)
            for row, curve in enumerate(("H", "LCMC")):
                values = [
                    [dict(zip(s["ks"], s[curve], strict=True))[k] for k in ks]
                    for s in summaries
                ]
                line = band(axes[row, col], ks, values, color, label, points=True)
                order.setdefault(label, line)
        axes[0, col].set_title(title, fontsize=FONT_SIZE + 1)
        axes[1, col].set(xlabel="k")
        for ax in axes[:, col]:
            ax.set_xscale("log")
            log_axis(ax, "x")
    axes[0, 0].set(ylabel="H(k)")
    axes[1, 0].set(ylabel="LCMC(k)")
    _legend(fig, list(order.values()), list(order))
    _save(fig, path)


def bar_figure(
    path: Path,
    rows: list[tuple[str, Mapping]],
    keys: list[tuple[str, str]],
    baseline: str | None = None,
    colors: Mapping[str, str] | None = None,
) -> None:
    """PNG of bars per model, one panel per ``(summary key, axis label)``: the mean
    over seeds with its 95 % t error bar and each seed as a faint point (a model is
    ``{seed: summary}`` or one summary). With ``baseline`` (a row's label), a second
    row of panels shows each other model's percentage change from it, the mean of
    the per-seed paired changes with its 95 % t interval (:func:`paired_change`)."""
    grouped_bar_figure(path, [("", rows)], keys, baseline, colors)


def grouped_bar_figure(
    path: Path,
    groups: list[tuple[str, list[tuple[str, Mapping]]]],
    keys: list[tuple[str, str]],
    baseline: str | None = None,
    colors: Mapping[str, str] | None = None,
) -> None:
    """:func:`bar_figure` with a cluster of bars per group (e.g. per scene):
    ``groups`` is ``[(group label, rows)]``, every group with the same models."""
    labels = list(dict.fromkeys(label for _, rows in groups for label, _ in rows))
    palette = [color_of(label, colors, i) for i, label in enumerate(labels)]
    others = [m for m in labels if m != baseline]
    n_rows = 2 if baseline is not None else 1
    fig, axes = figure(n_rows, len(keys), panel_height=2.1)
    for col, (key, name) in enumerate(keys):
        raw, change = [], []
        for group, rows in groups:
            per_model = {m: seed_values(_per_seed(data), key) for m, data in rows}
            raw.append((group, [list(per_model.get(m, {}).values()) for m in labels]))
            if baseline in per_model:
                base = per_model[baseline]
                change.append(
                    (
                        group,
                        [
                            paired_differences(per_model.get(m, {}), base, True)
                            for m in others
                        ],
                    )
                )
        bars(axes[0, col], raw, palette)
        axes[0, col].set_title(name, fontsize=FONT_SIZE + 1)
        if baseline is not None:
            bars(
                axes[1, col],
                change,
                [c for m, c in zip(labels, palette, strict=True) if m in others],
            )
            axes[1, col].set_title(f"{name}: change", fontsize=FONT_SIZE)
    if baseline is not None:
        axes[1, 0].set_ylabel(f"vs {baseline} (%)")
    from matplotlib.patches import Patch

    handles = [Patch(color=c, alpha=0.85) for c in palette]
    _legend(fig, handles, labels)
    _save(fig, path)
