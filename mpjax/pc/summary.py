"""Tables and figures of PC evaluations (``eval.json`` summaries of
:mod:`mpjax.pc.evaluate`): H(k), LCMC(k), position-probe and next-image errors per
model, changes relative to a baseline model.

Over several seeds (:func:`seed_table`): a model's value is the mean over its seeds with
a 95 % Student-t interval (n - 1 degrees of freedom), and its change versus the
baseline is the mean of the per-seed paired differences (same seed, same scene) with
its own 95 % t interval. One seed gives no interval.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mpjax.metrics.intervals import (
    format_change,
    format_interval,
    paired_change,
    paired_differences,
    t_interval,
)
from mpjax.plotstyle import (
    FIGURE_WIDTH,
    FONT_SIZE,
    OTHER_COLORS,
    band,
    bars,
    figure,
    legend,
    log_axis,
    save,
)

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
# Figures (drawn in :mod:`mpjax.plotstyle`)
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


def color_of(label: str, colors: Mapping[str, str] | None = None, index: int = 0):
    """The colour of a model: ``colors[label]``, else that of the self-motion source
    whose :data:`LABELS` name ``label`` is, else :data:`OTHER_COLORS` ``[index]``."""
    if colors and label in colors:
        return colors[label]
    for kind, name in LABELS.items():
        if label == name:
            return PC_COLORS[kind]
    return OTHER_COLORS[index % len(OTHER_COLORS)]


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
    legend(fig, list(order.values()), list(order))
    save(fig, path)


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
    legend(fig, handles, labels)
    save(fig, path)
