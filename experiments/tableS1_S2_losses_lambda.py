"""Supplementary Tables 1-2 (and Figs S3-S4): the brain-inspired constraint under three
geometric-loss formulations (place MSE, place MSE + grid alignment, place KL; lambda
0.2) and three strengths of the KL constraint (lambda = 0.1, 0.2, 0.3), in the highly
aliased scene, against plain PC.

Paper (Tables S1-S2): next-image error PC 0.0661 vs 0.0373 / 0.0373 / 0.0385 (MSE /
MSE+grid / KL) and 0.0376 / 0.0385 / 0.0385 (lambda 0.1 / 0.2 / 0.3); absolute-position
error PC 0.0497 vs 0.0512 / 0.0429 / 0.0427 and 0.0453 / 0.0427 / 0.0480. Next-image
errors are averaged over the final 10 epochs and position errors over the final 20, as
in the paper (scaled down for shorter runs, :mod:`mpjax.pc.fit`).

    python -m experiments.tableS1_S2_losses_lambda            # full (GPU)
    python -m experiments.tableS1_S2_losses_lambda --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments import _common as C
from experiments import _pc as P
from mpjax.pc import summary as S

NAME = "tableS1_S2_losses_lambda"
PAPER_S1 = {
    "none": (0.0661, 0.0497),
    "mse": (0.0373, 0.0512),
    "mse-grid": (0.0373, 0.0429),
    "kl": (0.0385, 0.0427),
}
PAPER_S2 = {0.1: (0.0376, 0.0453), 0.2: (0.0385, 0.0427), 0.3: (0.0385, 0.0480)}
GEO_LABELS = {"mse": "place, MSE", "mse-grid": "place and grid, MSE", "kl": "place, KL"}
#: the tables' columns: the paper's two metrics first
TABLE_METRICS = (
    S.Metric("next_image_error", "next-image error", False, 4),
    S.Metric("position_error_m", "position error (m)", False, 4),
    S.Metric("H_mean", "H(k) mean", True, 4),
    S.Metric("LCMC_mean", "LCMC(k) mean", True, 4),
)


def figures(report: Path, s1: list, s2: list) -> None:
    """``figS3_S4.png``: H(k) and LCMC(k) of the loss formulations (``s1``) and
    constraint strengths (``s2``), rows ``(label, {seed: summary}, paper)``: means
    over seeds with 95 % t bands, each seed a faint point."""
    S.curves_figure(
        report / "figS3_S4.png",
        [
            ("loss formulation (Fig. S3)", [(label, r) for label, r, _ in s1]),
            ("lambda (Fig. S4)", [(label, r) for label, r, _ in s2]),
        ],
    )


def main(argv=None):
    p = C.parser(NAME, __doc__.split("\n\n")[0], "pc")
    p.add_argument("--scene", default="aliased")
    args = p.parse_args(argv)
    seeds = P.seeds(args)
    sz = P.sizes(args)
    work, report = C.work_dir(NAME, args), C.report_dir(NAME, args)
    progress = not args.no_progress
    data = P.ensure_dataset(args.scene, work, sz, args.seed, progress)
    pi = P.ensure_pi("brain", work, sz, args.smoke, progress, args.pi_brain)
    brain = dict(constraint="brain-pi", pi=pi)
    runs = {"pc": (data, {})}
    for geo in ("mse", "mse-grid", "kl"):
        runs[f"brain_{geo}_0.2"] = (data, dict(brain, geo_loss=geo, lambda_geo=0.2))
    for lam in (0.1, 0.2, 0.3):
        runs[f"brain_kl_{lam}"] = (data, dict(brain, geo_loss="kl", lambda_geo=lam))
    results = P.run_seeds(args, work, sz, runs)
    base = results["pc"]
    s1 = [("PC", base, PAPER_S1["none"])]
    for geo in ("mse", "mse-grid", "kl"):
        s1.append(
            (f"PC + brain PI ({GEO_LABELS[geo]})", results[f"brain_{geo}_0.2"])
            + (PAPER_S1[geo],)
        )
    s2 = [("PC", base, PAPER_S2.get(None, PAPER_S1["none"]))]
    for lam in (0.1, 0.2, 0.3):
        s2.append(
            (f"PC + brain PI (lambda={lam})", results[f"brain_kl_{lam}"], PAPER_S2[lam])
        )

    def table(rows):
        paper = {
            label: {"next_image_error": p_img, "position_error_m": p_pos}
            for label, _, (p_img, p_pos) in rows
        }
        return S.seed_table(
            [(label, per_seed) for label, per_seed, _ in rows],
            base,
            TABLE_METRICS,
            percent=False,
            paper=paper,
        )

    report.mkdir(parents=True, exist_ok=True)
    figures(report, s1, s2)
    body = (
        f"Scene {args.scene}: {sz.robots} robots x {sz.frames} frames at "
        f"{sz.resolution} px; {sz.epochs} epochs per model; brain PI pretrained "
        f"{sz.pi_steps} steps. Metrics on held-out robots, averaged over the final "
        "epochs (the final checkpoint for runs under 20 epochs); paper "
        "values in their own columns (their position errors are in Minecraft-world "
        "units and not directly comparable in scale). 'vs PC': the absolute change "
        f"from plain PC of the same seed. {S.seeds_note(len(seeds))} Figures: means "
        "over seeds.\n\n"
        "## Table S1: geometric-loss formulation (lambda 0.2)\n\n"
        + table(s1)
        + "\n\n## Table S2: constraint strength (KL)\n\n"
        + table(s2)
        + "\n\n![H(k), LCMC(k)](figS3_S4.png)\n"
        + P.diverged_note(results, args)
    )
    title = "Supplementary Tables 1-2: loss formulations and constraint strength"
    meta = P.meta(NAME, args, sz)
    path = C.write_report(report, C.header(title, meta) + body)
    print(f"report: {path}")


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
