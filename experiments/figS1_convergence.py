"""Supplementary Figure 1: convergence of brain-inspired vs rate-based PI (256 / 3600).

Test errors at 10k / 50k / 100k / 500k steps and ratemaps at each. Paper: the
brain-inspired PI reaches a low-error regime by ~50k steps (and already shows hexagonal
grids there); the rate-based PI needs ~500k steps and shows only blurry square patterns.

    python experiments/figS1_convergence.py            # full (GPU)
    python experiments/figS1_convergence.py --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from experiments import _common as C  # noqa: E402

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
    plt = C.pyplot()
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
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for v in VARIANTS:
        rs = C.select(results, variant=v)
        if rs:
            curve = np.stack([r.history["error_cm"] for r in rs]).mean(0)
            ax.plot(rs[0].step, curve, label=f"{C.VARIANT_LABELS[v]} (train batch)")
            ev = [C.seed_interval([C.error_at(r, s) for r in rs])[0] for s in steps]
            ax.plot(steps, ev, "o", label=f"{C.VARIANT_LABELS[v]} (test)")
    ax.set(
        xlabel="training step", ylabel="decoded error (cm)", xscale="log", yscale="log"
    )
    ax.legend(fontsize=7)
    curves = C.save_figure(fig, out_dir / "convergence.png")
    fig, axes = plt.subplots(
        len(VARIANTS) * len(steps),
        8,
        figsize=(8, 1.1 * len(VARIANTS) * len(steps)),
        squeeze=False,
    )
    row = 0
    for v in VARIANTS:
        rs = C.select(results, variant=v, seed=0)
        for s in steps:
            vals = [vals for t, vals in rs[0].evals if t == s] if rs else []
            if vals:
                C.plot_ratemaps(axes[row], vals[0], 8, f"{v}\n{s:,}")
            row += 1
    maps = C.save_figure(fig, out_dir / "ratemaps.png")
    lines += [
        "## Figures",
        "",
        f"Error vs steps (Supp. Fig. 1a): ![convergence]({curves})",
        "",
        "Ratemaps of the 8 most hexagonal units at each evaluation step, seed 0 "
        "(Supp. Fig."
        f" 1b-c): ![ratemaps]({maps})",
        "",
    ]
    text = "\n".join(lines)
    C.write_report(out_dir, text)
    return text


def main(argv=None) -> int:
    return C.main(NAME, __doc__, configs, report, argv, eval_steps=eval_steps)


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
