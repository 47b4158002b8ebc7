"""The one plotting style of every report: constrained layouts (no label overlaps),
compact tick numbers (``50k``, never ``5 x 10^4``), README-width figures, and the
spread over seeds wherever there are seeds (95 % t error bars on bars, t bands on
curves, each of at most :data:`SEED_POINTS` seeds as a faint point), heatmaps of
intervals with their numbers in the cells.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from mpjax.io import atomic_write_figure
from mpjax.metrics.intervals import Interval, t_interval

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


def legend(fig, handles, labels, ncol: int = 3) -> None:
    """One legend for the whole figure, below its panels."""
    if handles:
        fig.legend(
            handles,
            labels,
            loc="outside lower center",
            ncol=min(len(labels), ncol),
            fontsize=FONT_SIZE - 0.5,
            frameon=False,
        )


def save(fig: Figure, path: Path) -> str:
    """Write ``fig`` as PNG atomically at :data:`DPI`; returns the file name (for
    markdown)."""
    atomic_write_figure(path, fig, dpi=DPI)
    return Path(path).name


def heatmap(
    ax,
    cells: Sequence[Sequence[Interval]],
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    cmap: str = "viridis_r",
    vmin: float | None = None,
    vmax: float | None = None,
    digits: int = 2,
):
    """A grid of means coloured by value, each cell with its number and 95 % t
    interval written in it (``"1.80\\n[1.73, 1.87]"``; the mean alone for one seed).

    Args:
        cells: ``[rows][cols]`` intervals (:func:`t_interval`; ``n == 0``: empty).

    Returns:
        the image (for a colour bar).
    """
    means = np.asarray([[iv.mean for iv in row] for row in cells], np.float64)
    image = ax.imshow(
        np.ma.masked_invalid(means), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto"
    )
    norm = image.norm
    for i, row in enumerate(cells):
        for j, iv in enumerate(row):
            if iv.n == 0 or not math.isfinite(iv.mean):
                continue
            text = f"{iv.mean:.{digits}f}"
            if math.isfinite(iv.low):
                text += f"\n[{iv.low:.{digits}f}, {iv.high:.{digits}f}]"
            shade = image.cmap(norm(iv.mean))
            dark = 0.299 * shade[0] + 0.587 * shade[1] + 0.114 * shade[2] < 0.5
            ax.text(
                j,
                i,
                text,
                ha="center",
                va="center",
                fontsize=FONT_SIZE - 1,
                color="white" if dark else "black",
            )
    ax.set_xticks(range(len(col_labels)), col_labels)
    ax.set_yticks(range(len(row_labels)), row_labels)
    ax.tick_params(length=0)
    ax.grid(False)
    for spine in ax.spines.values():
        spine.set_visible(False)
    return image
