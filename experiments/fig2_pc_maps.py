"""Figure 2: predictive coding with vs without the brain-inspired self-motion constraint
in the three simulated scenes (highly aliased, dynamic indoor, forest-cave-river).

For each scene: a dataset of robots walking between random waypoints
(``mpjax data generate``), a PC model trained without constraint and one with the
brain-inspired PI constraint (KL, lambda = 0.2; the frozen PI pretrained by
``mpjax pi train --variant brain``). Reported per scene: H(k) and LCMC(k) curves (Fig.
2b), absolute-position probe error (Fig. 2c) and next-image error (Fig. 2d). Paper: the
constraint reduces position error by 14.1 % / 5.1 % / 16.0 % and next-image error by up
to 41.8 % (aliased); H(k) and LCMC(k) improve in every scene.

    python -m experiments.fig2_pc_maps            # full (GPU): 200 epochs per model
    python -m experiments.fig2_pc_maps --smoke    # CPU pipeline check, aliased only
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments import _common as C
from experiments import _pc as P
from mpjax.pc import summary as S

NAME = "fig2_pc_maps"
SCENES = ("aliased", "dynamic_indoor", "forest_cave_river")
PAPER_POSITION = {"aliased": -14.1, "dynamic_indoor": -5.1, "forest_cave_river": -16.0}


def figures(report: Path, panels: list) -> None:
    """``neighborhood.png`` (H(k), LCMC(k) per scene) and ``errors.png`` (position and
    next-image errors per scene, with their change from plain PC) of ``panels``
    ``[(scene, [(label, {seed: summary})])]``: means over seeds with 95 % t bands and
    error bars, each seed a faint point."""
    S.curves_figure(report / "neighborhood.png", panels)
    S.grouped_bar_figure(
        report / "errors.png",
        panels,
        [
            ("position_error_m", "position error (m)"),
            ("next_image_error", "next-image error"),
        ],
        baseline=S.LABELS["none"],
    )


def main(argv=None):
    p = C.parser(NAME, __doc__.split("\n\n")[0], "pc")
    p.add_argument(
        "--scenes",
        default=None,
        help="comma-separated scenes (default: all three; --smoke: aliased)",
    )
    args = p.parse_args(argv)
    default = "aliased" if args.smoke else ",".join(SCENES)
    scenes = tuple(s for s in (args.scenes or default).split(",") if s)
    seeds = P.seeds(args)
    sz = P.sizes(args)
    work, report = C.work_dir(NAME, args), C.report_dir(NAME, args)
    progress = not args.no_progress
    pi = P.ensure_pi("brain", work, sz, args.smoke, progress, args.pi_brain)
    runs = {}
    for scene in scenes:
        data = P.ensure_dataset(scene, work, sz, args.seed, progress)
        runs[f"{scene}/pc"] = (data, {})
        runs[f"{scene}/pc_brain"] = (data, dict(constraint="brain-pi", pi=pi))
    results = P.run_seeds(args, work, sz, runs)
    panels, body = [], []
    for scene in scenes:
        base = results[f"{scene}/pc"]
        rows = [
            (S.LABELS["none"], base),
            (S.LABELS["brain-pi"], results[f"{scene}/pc_brain"]),
        ]
        panels.append((scene, rows))
        paper = PAPER_POSITION.get(scene)
        body += [
            f"## {scene}\n",
            S.seed_table(rows, base),
            "",
            f"Paper (position error change with the constraint): {paper:+.1f}%."
            if paper is not None
            else "",
            "",
        ]
    report.mkdir(parents=True, exist_ok=True)
    figures(report, panels)
    intro = (
        f"PC vs PC + brain-inspired PI (KL, lambda 0.2) in {len(scenes)} scene(s); "
        f"{sz.robots} robots x {sz.frames} frames at {sz.resolution} px per scene, "
        f"{sz.epochs} epochs{f' (max {sz.max_steps} steps)' if sz.max_steps else ''}"
        f", PI pretrained {sz.pi_steps} steps. Metrics on held-out robots; changes "
        f"relative to plain PC of the same seed. {S.seeds_note(len(seeds))} "
        "Figures: means over seeds.\n\n"
        "![H(k), LCMC(k)](neighborhood.png)\n\n![errors](errors.png)\n\n"
    )
    title = (
        "Figure 2: cognitive maps with and without the brain-inspired self-motion "
        "constraint"
    )
    meta = P.meta(NAME, args, sz)
    text = C.header(title, meta) + intro + "\n".join(body)
    path = C.write_report(report, text + P.diverged_note(results, args))
    print(f"report: {path}")


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
