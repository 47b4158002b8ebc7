"""Figure 3c-d: the five PI variants at 256 hidden units / 3600 place cells.

Test error and training curves per variant, ratemaps of the most grid-like units,
hexagonal vs square gridness. Paper: the brain-inspired PI has the lowest error and the
fastest convergence, -67.8 % test error vs spike-based and -19.1 % vs rate-based; LT and
AM alone reduce the spike-based error by 49.2 % and 53.8 %; brain and spike+LT form
hexagonal grids, rate forms square ones.

    python experiments/fig3_pi_variants.py            # full (GPU): 5 variants x 3 seeds
    python experiments/fig3_pi_variants.py --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from experiments import _common as C  # noqa: E402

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
    plt = C.pyplot()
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

    # training curves
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for v, rs in by_variant.items():
        for key, ax in zip(("error_cm", "loss_mean"), axes, strict=True):
            curves = np.stack([r.history[key] for r in rs])
            ax.plot(rs[0].step, curves.mean(0), label=C.VARIANT_LABELS[v])
    axes[0].set(xlabel="training step", ylabel="decoded error (cm, training batch)")
    axes[1].set(xlabel="training step", ylabel="loss (chunk mean)", yscale="log")
    axes[0].legend(fontsize=7)
    curves = C.save_figure(fig, out_dir / "curves.png")

    # ratemaps: 16 most hexagonal units per variant (seed 0)
    fig, axes = plt.subplots(
        len(by_variant), 16, figsize=(16, 1.15 * len(by_variant)), squeeze=False
    )
    for row, (v, rs) in zip(axes, by_variant.items(), strict=True):
        if rs[0].evals:
            C.plot_ratemaps(row, rs[0].evals[-1][1], 16, C.VARIANT_LABELS[v])
    maps = C.save_figure(fig, out_dir / "ratemaps.png")

    # gridness distributions
    fig, axes = plt.subplots(1, 2, figsize=(10, 3))
    for v, rs in by_variant.items():
        for key, ax in zip(("hex", "square"), axes, strict=True):
            scores = np.concatenate([r.evals[-1][1][key] for r in rs if r.evals])
            scores = scores[np.isfinite(scores)]
            if scores.size:
                ax.hist(scores, bins=30, histtype="step", label=C.VARIANT_LABELS[v])
    axes[0].set(xlabel="hexagonal gridness", ylabel="units")
    axes[1].set(xlabel="square gridness")
    axes[0].legend(fontsize=7)
    hist = C.save_figure(fig, out_dir / "gridness.png")
    lines += [
        "## Figures",
        "",
        f"Training curves (mean over seeds): ![curves]({curves})",
        "",
        "Ratemaps of the 16 most hexagonal units per variant (seed 0, number = hex "
        "score;"
        f" paper Fig. 3d): ![ratemaps]({maps})",
        "",
        f"Gridness distributions over units: ![gridness]({hist})",
        "",
        "Paper, Fig. 3d: brain-inspired and spike + LT form hexagonal grids; spike and "
        "spike + AM do not; rate-based forms square patterns.",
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
