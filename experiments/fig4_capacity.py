"""Figure 4a-b: rate / spike / brain-inspired PI x hidden {256, 128} x cells 400-3600.

Error grid and convergence per configuration, reconstructed trajectories. Paper: the
brain-inspired PI has the lowest error everywhere; at 128 hidden / 3600 cells it
reduces test error by 86.6 % vs spike-based and by 90.0 % vs rate-based; the rate-based
PI degrades at high resolution.

    python experiments/fig4_capacity.py            # full (GPU): 24 configs x 3 seeds
    python experiments/fig4_capacity.py --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from experiments import _common as C  # noqa: E402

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


def report(results: list, meta: dict, out_dir: Path) -> str:
    plt = C.pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    hidden = sorted({r.config["n_hidden"] for r in results}, reverse=True)
    cells = sorted({r.config["n_place"] for r in results})
    err = {}
    for v in VARIANTS:
        for h in hidden:
            for p in cells:
                rs = C.select(results, variant=v, n_hidden=h, n_place=p)
                if rs:
                    err[v, h, p] = C.seed_interval([C.final_error(r) for r in rs])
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

    # error grid figure
    fig, axes = plt.subplots(
        1, len(hidden), figsize=(5 * len(hidden), 3.5), squeeze=False
    )
    for ax, h in zip(axes[0], hidden, strict=True):
        for v in VARIANTS:
            ys = [err.get((v, h, p), C.seed_interval([])) for p in cells]
            ax.errorbar(
                cells,
                [y.mean for y in ys],
                yerr=[C.half_width(y) for y in ys],
                marker="o",
                label=C.VARIANT_LABELS[v],
                capsize=2,
            )
        ax.set(
            xscale="log",
            xlabel="place cells",
            ylabel="test error (cm)",
            title=f"{h} hidden",
        )
        ax.set_xticks(cells, [str(p) for p in cells])
        ax.minorticks_off()
    axes[0, 0].legend(fontsize=7)
    grid = C.save_figure(fig, out_dir / "error_grid.png")

    # convergence per configuration
    fig, axes = plt.subplots(
        len(hidden),
        len(cells),
        figsize=(3.2 * len(cells), 2.6 * len(hidden)),
        squeeze=False,
    )
    for i, h in enumerate(hidden):
        for j, p in enumerate(cells):
            ax = axes[i, j]
            for v in VARIANTS:
                rs = C.select(results, variant=v, n_hidden=h, n_place=p)
                if rs:
                    curve = np.stack([r.history["error_cm"] for r in rs]).mean(0)
                    ax.plot(rs[0].step, curve, label=C.VARIANT_LABELS[v])
            ax.set_title(f"{h} hidden / {p} cells", fontsize=8)
            ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6)
    axes[-1, 0].set(xlabel="step", ylabel="train error (cm)")
    conv = C.save_figure(fig, out_dir / "convergence.png")

    lines += [
        "## Figures",
        "",
        f"Error grid (paper Fig. 4a left): ![grid]({grid})",
        "",
        f"Convergence (paper Fig. 4a right): ![convergence]({conv})",
        "",
    ]
    if results and results[0].sweep is not None:
        fig, axes = plt.subplots(
            len(hidden),
            len(cells),
            figsize=(3 * len(cells), 3 * len(hidden)),
            squeeze=False,
        )
        for i, h in enumerate(hidden):
            for j, p in enumerate(cells):
                ax = axes[i, j]
                drawn_truth = False
                for v in VARIANTS:
                    rs = C.select(results, variant=v, n_hidden=h, n_place=p, seed=0)
                    if not rs:
                        continue
                    true, decoded = C.reconstruct(rs[0], 1)
                    if not drawn_truth:
                        ax.plot(true[0, :, 0], true[0, :, 1], "k-", lw=2, label="true")
                        drawn_truth = True
                    ax.plot(
                        decoded[0, :, 0],
                        decoded[0, :, 1],
                        ".-",
                        lw=1,
                        label=C.VARIANT_LABELS[v],
                    )
                half = results[0].sweep.plan.traj_cfg.arena_size / 2
                ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal")
                ax.set_title(f"{h} hidden / {p} cells", fontsize=8)
                ax.set_xticks([])
                ax.set_yticks([])
        axes[0, 0].legend(fontsize=6)
        traj = C.save_figure(fig, out_dir / "trajectories.png")
        lines += [
            "Reconstructed held-out trajectory (seed 0; paper Fig. 4b): "
            f"![trajectories]({traj})",
            "",
        ]
    text = "\n".join(lines)
    C.write_report(out_dir, text)
    return text


def main(argv=None) -> int:
    return C.main(NAME, __doc__, configs, report, argv)


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
