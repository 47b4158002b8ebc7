"""The one plotting style of every report: constrained layouts (no label overlaps),
compact tick numbers (``50k``, never ``5 x 10^4``), one colour per PI variant and per
PC self-motion source in the paper's order, README-width figures, and the spread
over seeds wherever there are seeds (95 % t error bars on bars, t bands on curves,
each of at most five seeds as a faint point).

The drawing helpers that the package's own PC figures need live in
:mod:`mpjax.pc.summary` (the package does not import the harness); this module
re-exports them and adds what only the experiment reports draw: PI-variant colours,
curves over training steps and heatmaps of intervals.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mpjax.io import atomic_write_figure
from mpjax.pc.summary import (  # noqa: F401  (re-exported: the style's one home)
    DPI,
    FIGURE_WIDTH,
    FONT_SIZE,
    PANEL_HEIGHT,
    PC_COLORS,
    SEED_POINTS,
    Interval,
    band,
    bars,
    color_of,
    compact_number,
    figure,
    log_axis,
    style_axes,
    t_interval,
)

#: PI variants in the paper's order (Fig. 3).
PI_ORDER = ("rate", "spike", "spike-lt", "spike-am", "brain")
#: One colour per PI variant (Okabe-Ito): the rate- and brain-inspired PIs keep these
#: colours as PC self-motion sources (:data:`PC_COLORS`).
PI_COLORS = {
    "rate": "#0072b2",
    "spike": "#e69f00",
    "spike-lt": "#cc79a7",
    "spike-am": "#009e73",
    "brain": "#d55e00",
}
#: PC self-motion sources in the paper's order (Fig. 5).
PC_ORDER = ("none", "velocity", "rate-pi", "brain-pi", "oracle")


def save(fig, path: Path) -> str:
    """Write ``fig`` as PNG atomically at :data:`DPI`; returns the file name for
    markdown."""
    atomic_write_figure(path, fig, dpi=DPI)
    return Path(path).name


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


def step_curves(ax, step, curves, color, label: str | None = None):
    """A training curve over steps: the mean over seeds with its 95 % t band.

    Args:
        step: ``[n_chunks]`` training steps.
        curves: ``[n_seeds, n_chunks]``.

    Returns:
        the mean curve's line.
    """
    return band(ax, step, curves, color, label)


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
