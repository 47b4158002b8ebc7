"""Figure 3c-d: the five PI variants at 256 hidden units / 3600 place cells.

Test error and training curves per variant, ratemaps of the most grid-like units,
hexagonal vs square gridness. Paper: the brain-inspired PI has the lowest error and the
fastest convergence, -67.8 % test error vs spike-based and -19.1 % vs rate-based; LT and
AM alone reduce the spike-based error by 49.2 % and 53.8 %; brain and spike+LT form
hexagonal grids, rate forms square ones.

    python -m experiments.fig3_pi_variants            # full (GPU): 5 variants x 3 seeds
    python -m experiments.fig3_pi_variants --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.patches import Patch

from experiments import _common as C
from experiments import _style as style
from mpjax.metrics.intervals import paired_differences

NAME = "fig3_pi_variants"
VARIANTS = ("rate", "spike", "spike-lt", "spike-am", "brain")
PAPER = {  # relative test-error reductions reported in the paper (Results, Fig. 3c)
    ("brain", "spike"): 67.8,
    ("brain", "rate"): 19.1,
    ("spike-lt", "spike"): 49.2,
    ("spike-am", "spike"): 53.8,
}


def configs() -> list[dict]:
    return [{"variant": v, "n_hidden": 256, "n_place": 3600} for v in VARIANTS]


def report(results: list, meta: dict, out_dir: Path) -> str:
    out_dir.mkdir(parents=True, exist_ok=True)
    by_variant = {v: C.select(results, variant=v) for v in VARIANTS}
    by_variant = {v: rs for v, rs in by_variant.items() if rs}
    errors = {
        v: C.seed_interval([C.final_error(r) for r in rs])
        for v, rs in by_variant.items()
    }
    lines = [
        C.header("Figure 3c-d: five PI variants (256 hidden, 3600 place cells)", meta)
    ]
    lines += [
        "## Test error (held-out trajectories, top-3 decoding, cm)",
        "",
        "| variant | test error (cm), mean [95 % t interval] over seeds | "
        "hex gridness (mean / frac > 0.3) "
        "| square gridness (mean / frac > 0.3) |",
        "| --- | --- | --- | --- |",
    ]
    for v, rs in by_variant.items():
        grid = [C.gridness_summary(r.evals[-1][1]) for r in rs if r.evals]
        hm = C.seed_interval([g["hex_mean"] for g in grid])[0]
        hf = C.seed_interval([g["hex_frac"] for g in grid])[0]
        sm = C.seed_interval([g["square_mean"] for g in grid])[0]
        sf = C.seed_interval([g["square_frac"] for g in grid])[0]
        lines.append(
            f"| {C.VARIANT_LABELS[v]} | {C.fmt_interval(errors[v])} | {C.fmt(hm)} / "
            f"{C.fmt(hf)} "
            f"| {C.fmt(sm)} / {C.fmt(sf)} |"
        )
    lines += [
        "",
        "## Relative error reductions: ours vs the paper",
        "",
        "| comparison | ours | paper |",
        "| --- | --- | --- |",
    ]
    for (a, b), paper in PAPER.items():
        if a in errors and b in errors:
            ours = C.reduction(errors[a][0], errors[b][0])
            lines.append(
                f"| {C.VARIANT_LABELS[a]} vs {C.VARIANT_LABELS[b]} "
                f"| {C.fmt(ours, digits=1)} % | {paper:.1f} % |"
            )
    best = min(errors, key=lambda v: errors[v][0]) if errors else None
    lines += [
        "",
        f"Lowest test error: **{C.VARIANT_LABELS.get(best, best)}** "
        "(paper: brain-inspired).",
        "",
    ]

    C.store_figure_data(out_dir, results, ratemap_units=16)
    names = figures(C.load_figure_data(out_dir), out_dir)
    lines += [
        "## Figures",
        "",
        "Test error per variant (mean, 95 % t interval and each seed) and its change "
        "from spike-based (mean of the per-seed paired changes, 95 % t interval): "
        f"![errors]({names['errors']})",
        "",
        f"Training curves (mean over seeds, 95 % t band): ![curves]({names['curves']})",
        "",
        "Ratemaps of the 16 most hexagonal units per variant (seed 0, number = hex "
        "score;"
        f" paper Fig. 3d): ![ratemaps]({names['ratemaps']})",
        "",
        f"Gridness distributions over units: ![gridness]({names['gridness']})",
        "",
        "Paper, Fig. 3d: brain-inspired and spike + LT form hexagonal grids; spike and "
        "spike + AM do not; rate-based forms square patterns.",
        "",
    ]
    text = "\n".join(lines)
    C.write_report(out_dir, text)
    return text


def figures(results: list, out_dir: Path) -> dict[str, str]:
    """Draw the report's figures from ``results`` (a sweep's or
    :func:`experiments._common.load_figure_data`'s) into ``out_dir``; returns
    ``{figure: file name}``."""
    C.pyplot()
    by_variant = {v: C.select(results, variant=v) for v in VARIANTS}
    by_variant = {v: rs for v, rs in by_variant.items() if rs}
    names = {}
    if not by_variant:
        return names
    labels = [C.VARIANT_LABELS[v] for v in by_variant]
    colors = [style.PI_COLORS[v] for v in by_variant]

    # test error per variant and its change from spike-based, paired by seed
    errors = {
        v: {r.config.get("seed", 0): C.final_error(r) for r in rs}
        for v, rs in by_variant.items()
    }
    base = errors.get("spike")
    fig, axes = style.figure(1, 2 if base else 1, panel_height=2.5)
    style.bars(axes[0, 0], [("", [list(e.values()) for e in errors.values()])], colors)
    axes[0, 0].set(ylabel="test error (cm)")
    axes[0, 0].set_title("test error", fontsize=style.FONT_SIZE + 1)
    if base:
        others = [v for v in by_variant if v != "spike"]
        changes = [paired_differences(errors[v], base, percent=True) for v in others]
        style.bars(axes[0, 1], [("", changes)], [style.PI_COLORS[v] for v in others])
        axes[0, 1].set(ylabel="vs spike-based (%)")
        axes[0, 1].set_title("change from spike-based", fontsize=style.FONT_SIZE + 1)
    style.legend(fig, [Patch(color=c, alpha=0.85) for c in colors], labels)
    names["errors"] = C.save_figure(fig, out_dir / "errors.png")

    # training curves, mean over seeds with a 95 % t band
    fig, axes = style.figure(1, 2, panel_height=2.6)
    handles = []
    for v, rs in by_variant.items():
        for key, ax in zip(("error_cm", "loss_mean"), axes[0], strict=True):
            curves = np.stack([r.history[key] for r in rs])
            line = style.band(ax, rs[0].step, curves, style.PI_COLORS[v])
        handles.append(line)
    axes[0, 0].set(xlabel="training step", ylabel="decoded error (cm, train batch)")
    axes[0, 1].set(xlabel="training step", ylabel="loss (chunk mean)")
    style.log_axis(axes[0, 1], "y")
    style.legend(fig, handles, labels)
    names["curves"] = C.save_figure(fig, out_dir / "curves.png")

    # ratemaps: 16 most hexagonal units per variant (seed 0)
    fig, axes = style.figure(
        len(by_variant), 16, width=style.FIGURE_WIDTH, panel_height=0.55
    )
    for row, (v, rs) in zip(axes, by_variant.items(), strict=True):
        seed0 = [r for r in rs if r.config.get("seed", 0) == 0] or rs
        if seed0[0].evals:
            C.plot_ratemaps(row, seed0[0].evals[-1][1], 16, C.VARIANT_LABELS[v])
    names["ratemaps"] = C.save_figure(fig, out_dir / "ratemaps.png")

    # gridness distributions over units (all seeds)
    fig, axes = style.figure(1, 2, panel_height=2.4)
    for v, rs in by_variant.items():
        for key, ax in zip(("hex", "square"), axes[0], strict=True):
            scores = np.concatenate([r.evals[-1][1][key] for r in rs if r.evals])
            scores = scores[np.isfinite(scores)]
            if scores.size:
                ax.hist(
                    scores,
                    bins=30,
                    histtype="step",
                    color=style.PI_COLORS[v],
                    label=C.VARIANT_LABELS[v],
                )
    axes[0, 0].set(xlabel="hexagonal gridness", ylabel="units")
    axes[0, 1].set(xlabel="square gridness")
    style.legend(fig, *axes[0, 0].get_legend_handles_labels())
    names["gridness"] = C.save_figure(fig, out_dir / "gridness.png")
    return names


def redraw(out_dir: Path) -> list[str]:
    """Redraw the figures of the report in ``out_dir`` from its figure data."""
    return list(figures(C.load_figure_data(out_dir), Path(out_dir)).values())


def main(argv=None) -> int:
    return C.main(NAME, __doc__, configs, report, argv, redraw=redraw)


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
