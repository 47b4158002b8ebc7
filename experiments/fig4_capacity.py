"""Figure 4a-b: rate / spike / brain-inspired PI x hidden {256, 128} x cells 400-3600.

Error grid and convergence per configuration, reconstructed trajectories. Paper: the
brain-inspired PI has the lowest error everywhere; at 128 hidden / 3600 cells it
reduces test error by 86.6 % vs spike-based and by 90.0 % vs rate-based; the rate-based
PI degrades at high resolution.

    python -m experiments.fig4_capacity            # full (GPU): 24 configs x 3 seeds
    python -m experiments.fig4_capacity --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from experiments import _common as C
from experiments import _style as style

NAME = "fig4_capacity"
VARIANTS = ("rate", "spike", "brain")
HIDDEN = (256, 128)
CELLS = (400, 900, 1600, 3600)
PAPER = {
    ("brain", "spike"): 86.6,
    ("brain", "rate"): 90.0,
}  # at 128 hidden / 3600 cells


def configs() -> list[dict]:
    return [
        {"variant": v, "n_hidden": h, "n_place": p}
        for h in HIDDEN
        for p in CELLS
        for v in VARIANTS
    ]


def error_table(results: list):
    """``(hidden sizes, cell counts, {(variant, hidden, cells): Interval})`` of the
    final test errors over seeds."""
    hidden = sorted({r.config["n_hidden"] for r in results}, reverse=True)
    cells = sorted({r.config["n_place"] for r in results})
    err = {}
    for v in VARIANTS:
        for h in hidden:
            for p in cells:
                rs = C.select(results, variant=v, n_hidden=h, n_place=p)
                if rs:
                    err[v, h, p] = C.seed_interval([C.final_error(r) for r in rs])
    return hidden, cells, err


def report(results: list, meta: dict, out_dir: Path) -> str:
    out_dir.mkdir(parents=True, exist_ok=True)
    hidden, cells, err = error_table(results)
    lines = [C.header("Figure 4a-b: capacity (hidden size x place cells)", meta)]
    lines += [
        "## Test error (cm, mean [95 % t interval] over seeds)",
        "",
        "| variant | hidden | " + " | ".join(f"{p} cells" for p in cells) + " |",
        "| --- | --- | " + " | ".join("---" for _ in cells) + " |",
    ]
    for h in hidden:
        for v in VARIANTS:
            row = [
                C.fmt_interval(err[v, h, p]) if (v, h, p) in err else "n/a"
                for p in cells
            ]
            lines.append(f"| {C.VARIANT_LABELS[v]} | {h} | " + " | ".join(row) + " |")
    lines += ["", "## Brain-inspired reductions per configuration (ours)", ""]
    lines += [
        "| hidden | cells | vs spike-based | vs rate-based | lowest error |",
        "| --- | --- | --- | --- | --- |",
    ]
    n_brain_best = 0
    for h in hidden:
        for p in cells:
            if ("brain", h, p) not in err:
                continue
            vs_spike = C.reduction(
                err["brain", h, p][0], err.get(("spike", h, p), (np.nan,))[0]
            )
            vs_rate = C.reduction(
                err["brain", h, p][0], err.get(("rate", h, p), (np.nan,))[0]
            )
            best = min(
                (v for v in VARIANTS if (v, h, p) in err), key=lambda v: err[v, h, p][0]
            )
            n_brain_best += best == "brain"
            lines.append(
                f"| {h} | {p} | {C.fmt(vs_spike, digits=1)} % "
                f"| {C.fmt(vs_rate, digits=1)} % | {C.VARIANT_LABELS[best]} |"
            )
    smallest_h, largest_p = min(hidden), max(cells)
    lines += [
        "",
        f"Brain-inspired lowest in {n_brain_best} of {len(hidden) * len(cells)} "
        "configurations (paper: all).",
        "",
        f"## At {smallest_h} hidden / {largest_p} cells: ours vs the paper (128 / "
        "3600)",
        "",
        "| comparison | ours | paper |",
        "| --- | --- | --- |",
    ]
    for (a, b), paper in PAPER.items():
        if (a, smallest_h, largest_p) in err and (b, smallest_h, largest_p) in err:
            ours = C.reduction(
                err[a, smallest_h, largest_p][0], err[b, smallest_h, largest_p][0]
            )
            lines.append(
                f"| {C.VARIANT_LABELS[a]} vs {C.VARIANT_LABELS[b]} "
                f"| {C.fmt(ours, digits=1)} % | {paper:.1f} % |"
            )
    lines.append("")

    C.store_figure_data(out_dir, results, trajectories=True)
    names = figures(C.load_figure_data(out_dir), out_dir)
    lines += [
        "## Figures",
        "",
        "Error grid (paper Fig. 4a left; mean over seeds [95 % t interval]): "
        f"![grid]({names['grid']})",
        "",
        "Convergence (paper Fig. 4a right; mean over seeds, 95 % t band): "
        f"![convergence]({names['convergence']})",
        "",
    ]
    if "trajectories" in names:
        lines += [
            "Reconstructed held-out trajectory (seed 0; paper Fig. 4b): "
            f"![trajectories]({names['trajectories']})",
            "",
        ]
    text = "\n".join(lines)
    C.write_report(out_dir, text)
    return text


def error_grid(err: dict, hidden, cells, out_dir: Path) -> str:
    """``error_grid.png``: a heatmap per hidden size (variants x place cells), the
    mean test error and its 95 % t interval written in every cell; ``err`` maps
    ``(variant, hidden, cells)`` to an interval."""
    fig, axes = style.figure(len(hidden), 1, panel_height=1.55)
    finite = [iv.mean for iv in err.values() if np.isfinite(iv.mean)]
    low, high = (min(finite), max(finite)) if finite else (None, None)
    variants = [v for v in VARIANTS if any(k[0] == v for k in err)]
    for ax, h in zip(axes[:, 0], hidden, strict=True):
        image = style.heatmap(
            ax,
            [
                [err.get((v, h, p), C.seed_interval([])) for p in cells]
                for v in variants
            ],
            [C.VARIANT_LABELS[v] for v in variants],
            [f"{p} cells" for p in cells],
            vmin=low,
            vmax=high,
        )
        ax.set_title(f"{h} hidden", fontsize=style.FONT_SIZE + 1)
    bar = fig.colorbar(image, ax=axes[:, 0], shrink=0.8, aspect=25)
    bar.set_label("test error (cm)", fontsize=style.FONT_SIZE)
    bar.ax.tick_params(labelsize=style.FONT_SIZE - 1)
    return C.save_figure(fig, out_dir / "error_grid.png")


def figures(results: list, out_dir: Path) -> dict[str, str]:
    """Draw the report's figures from ``results`` (a sweep's or
    :func:`experiments._common.load_figure_data`'s) into ``out_dir``; returns
    ``{figure: file name}``."""
    C.pyplot()
    hidden, cells, err = error_table(results)
    names = {"grid": error_grid(err, hidden, cells, out_dir)}

    # convergence per configuration, mean over seeds with a 95 % t band
    fig, axes = style.figure(
        len(hidden), len(cells), panel_height=1.7, sharex=True, sharey=True
    )
    handles = {}
    for i, h in enumerate(hidden):
        for j, p in enumerate(cells):
            ax = axes[i, j]
            for v in VARIANTS:
                rs = C.select(results, variant=v, n_hidden=h, n_place=p)
                if rs:
                    curves = np.stack([r.history["error_cm"] for r in rs])
                    handles[v] = style.band(ax, rs[0].step, curves, style.PI_COLORS[v])
            ax.set_title(f"{h} hidden / {p} cells", fontsize=style.FONT_SIZE)
            style.log_axis(ax, "y")
    for ax in axes[-1]:
        ax.set(xlabel="step")
    for ax in axes[:, 0]:
        ax.set(ylabel="train error (cm)")
    style.legend(fig, list(handles.values()), [C.VARIANT_LABELS[v] for v in handles])
    names["convergence"] = C.save_figure(fig, out_dir / "convergence.png")

    # reconstructed held-out trajectories of seed 0
    drawn = False
    fig, axes = style.figure(len(hidden), len(cells), panel_height=1.75)
    handles = {}
    for i, h in enumerate(hidden):
        for j, p in enumerate(cells):
            ax = axes[i, j]
            truth, half = False, None
            for v in VARIANTS:
                rs = C.select(results, variant=v, n_hidden=h, n_place=p, seed=0)
                traced = _trajectory(rs[0]) if rs else None
                if traced is None:
                    continue
                true, decoded, half = traced
                drawn = True
                if not truth:
                    (handles["true"],) = ax.plot(
                        true[0, :, 0], true[0, :, 1], "k-", lw=2
                    )
                    truth = True
                (handles[v],) = ax.plot(
                    decoded[0, :, 0],
                    decoded[0, :, 1],
                    ".-",
                    lw=1,
                    ms=3,
                    color=style.PI_COLORS[v],
                )
            if half is not None:
                ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal")
            ax.set_title(f"{h} hidden / {p} cells", fontsize=style.FONT_SIZE - 1)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.spines[["top", "right"]].set_visible(True)  # the arena's walls
    if drawn:
        style.legend(
            fig,
            list(handles.values()),
            [C.VARIANT_LABELS.get(k, k) for k in handles],
            ncol=4,
        )
        names["trajectories"] = C.save_figure(fig, out_dir / "trajectories.png")
    else:
        C.pyplot().close(fig)
    return names


def _trajectory(r):
    """``(true [1, T+1, 2], decoded [1, T, 2], arena half-size)`` in metres of
    configuration ``r``: stored or reconstructed from its sweep; None if neither."""
    values = r.evals[-1][1] if r.evals else {}
    if "trajectory_true" in values:
        half = values["arena_size"] / 2
        return values["trajectory_true"], values["trajectory_decoded"], half
    if r.sweep is None:
        return None
    true, decoded = C.reconstruct(r, 1)
    return true, decoded, r.sweep.plan.traj_cfg.arena_size / 2


def redraw(out_dir: Path) -> list[str]:
    """Redraw the figures of the report in ``out_dir`` from its figure data; a report
    without it gets its error grid redrawn from its error table (the other figures
    stay as they are)."""
    out_dir = Path(out_dir)
    if C.has_figure_data(out_dir):
        return list(figures(C.load_figure_data(out_dir), out_dir).values())
    C.pyplot()
    return [error_grid(*table_errors(out_dir), out_dir)]


def table_errors(out_dir: Path):
    """``(err, hidden, cells)`` of :func:`error_grid` read back from the report's
    test-error table."""
    n = C.report_seeds(out_dir)
    variant_of = {label: v for v, label in C.VARIANT_LABELS.items()}
    err, hidden, cells = {}, [], []
    for row in C.report_table(out_dir, "Test error"):
        h = int(row["hidden"])
        hidden += [h] if h not in hidden else []
        for column, cell in row.items():
            if column.endswith(" cells"):
                p = int(column.split()[0])
                cells += [p] if p not in cells else []
                err[(variant_of[row["variant"]], h, p)] = C.parse_interval(cell, n)
    return err, hidden, cells


def main(argv=None) -> int:
    return C.main(NAME, __doc__, configs, report, argv, redraw=redraw)


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
