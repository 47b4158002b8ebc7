"""Supplementary Figure 1: convergence of brain-inspired vs rate-based PI (256 / 3600).

Test errors at 10k / 50k / 100k / 500k steps and ratemaps at each. Paper: the
brain-inspired PI reaches a low-error regime by ~50k steps (and already shows hexagonal
grids there); the rate-based PI needs ~500k steps and shows only blurry square patterns.

    python -m experiments.figS1_convergence            # full (GPU)
    python -m experiments.figS1_convergence --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from experiments import _common as C
from experiments import _style as style

NAME = "figS1_convergence"
VARIANTS = ("brain", "rate")
CHECKPOINTS = (10_000, 50_000, 100_000, 500_000)


def configs() -> list[dict]:
    return [{"variant": v, "n_hidden": 256, "n_place": 3600} for v in VARIANTS]


def eval_steps(steps: int) -> list[int]:
    """The paper's checkpoints, scaled to ``steps`` when a shorter run is made."""
    if steps >= max(CHECKPOINTS):
        return list(CHECKPOINTS)
    return sorted({max(1, round(steps * c / max(CHECKPOINTS))) for c in CHECKPOINTS})


def report(results: list, meta: dict, out_dir: Path) -> str:
    out_dir.mkdir(parents=True, exist_ok=True)
    steps = sorted({s for r in results for s, _ in r.evals})
    lines = [
        C.header("Supplementary Figure 1: convergence (256 hidden, 3600 cells)", meta)
    ]
    lines += [
        "## Test error (cm) at each evaluation step",
        "",
        "| variant | " + " | ".join(f"{s:,} steps" for s in steps) + " |",
        "| --- | " + " | ".join("---" for _ in steps) + " |",
    ]
    for v in VARIANTS:
        rs = C.select(results, variant=v)
        if rs:
            row = [
                C.fmt_interval(C.seed_interval([C.error_at(r, s) for r in rs]))
                for s in steps
            ]
            lines.append(f"| {C.VARIANT_LABELS[v]} | " + " | ".join(row) + " |")
    lines += [
        "",
        "| variant | " + " | ".join(f"hex / square @ {s:,}" for s in steps) + " |",
        "| --- | " + " | ".join("---" for _ in steps) + " |",
    ]
    for v in VARIANTS:
        rs = C.select(results, variant=v)
        cells = []
        for s in steps:
            grids = [
                C.gridness_summary(vals) for r in rs for t, vals in r.evals if t == s
            ]
            hm = C.seed_interval([g["hex_mean"] for g in grids])[0]
            sm = C.seed_interval([g["square_mean"] for g in grids])[0]
            cells.append(f"{C.fmt(hm)} / {C.fmt(sm)}")
        if rs:
            lines.append(f"| {C.VARIANT_LABELS[v]} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Paper (Supp. Fig. 1a): brain-inspired reaches its low-error regime by ~50k "
        "steps; "
        "rate-based needs ~500k steps for comparable error.",
        "",
    ]
    C.store_figure_data(out_dir, results, ratemap_units=8)
    names = figures(C.load_figure_data(out_dir), out_dir)
    lines += [
        "## Figures",
        "",
        "Error vs steps (Supp. Fig. 1a; train batch: mean over seeds, 95 % t band; "
        f"test: mean, 95 % t interval): ![convergence]({names['convergence']})",
        "",
        "Ratemaps of the 8 most hexagonal units at each evaluation step, seed 0 "
        "(Supp. Fig."
        f" 1b-c): ![ratemaps]({names['ratemaps']})",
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
    steps = sorted({s for r in results for s, _ in r.evals})
    fig, axes = style.figure(1, 1, width=5.2, panel_height=3.0)
    ax = axes[0, 0]
    handles, labels = [], []
    for v in VARIANTS:
        rs = C.select(results, variant=v)
        if not rs:
            continue
        color = style.PI_COLORS[v]
        curves = np.stack([r.history["error_cm"] for r in rs])
        handles.append(style.band(ax, rs[0].step, curves, color))
        labels.append(f"{C.VARIANT_LABELS[v]} (train batch)")
        tests = [C.seed_interval([C.error_at(r, s) for r in rs]) for s in steps]
        handles.append(
            ax.errorbar(
                steps,
                [iv.mean for iv in tests],
                yerr=[C.half_width(iv) for iv in tests],
                fmt="o",
                color=color,
                mec="black",
                mew=0.6,
                capsize=2.5,
                ms=4.5,
            )
        )
        labels.append(f"{C.VARIANT_LABELS[v]} (test)")
        if len(rs) <= style.SEED_POINTS:
            for r in rs:
                ax.plot(
                    steps,
                    [C.error_at(r, s) for s in steps],
                    "o",
                    color="black",
                    alpha=0.3,
                    ms=2,
                )
    ax.set(xlabel="training step", ylabel="decoded error (cm)")
    style.log_axis(ax, "x")
    style.log_axis(ax, "y")
    style.legend(fig, handles, labels, ncol=2)
    names = {"convergence": C.save_figure(fig, out_dir / "convergence.png")}

    fig, axes = style.figure(
        len(VARIANTS) * len(steps), 8, width=5.6, panel_height=0.68
    )
    row = 0
    for v in VARIANTS:
        rs = C.select(results, variant=v, seed=0)
        for s in steps:
            vals = [vals for t, vals in rs[0].evals if t == s] if rs else []
            if vals:
                C.plot_ratemaps(axes[row], vals[0], 8, f"{v}\n{s:,}")
            else:
                for ax in axes[row]:
                    ax.axis("off")
            row += 1
    names["ratemaps"] = C.save_figure(fig, out_dir / "ratemaps.png")
    return names


def redraw(out_dir: Path) -> list[str]:
    """Redraw the figures of the report in ``out_dir`` from its figure data."""
    return list(figures(C.load_figure_data(out_dir), Path(out_dir)).values())


def main(argv=None) -> int:
    return C.main(
        NAME, __doc__, configs, report, argv, eval_steps=eval_steps, redraw=redraw
    )


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
