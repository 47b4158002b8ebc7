"""Tables and figures of PC evaluations (``eval.json`` summaries of
:mod:`mpjax.pc.evaluate`): H(k), LCMC(k), position-probe and next-image errors per
model, changes relative to a baseline model."""

from __future__ import annotations

import io
from pathlib import Path

from matplotlib.figure import Figure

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
