"""Figure 5: which self-motion source helps most? PC alone, PC + velocity input, PC +
rate-based PI, PC + brain-inspired PI (and the oracle place code of the true
displacement as an upper bound), all in the highly aliased scene.

The PI constraints use KL with lambda = 0.2 on frozen PIs pretrained by
``mpjax pi train`` (rate: lr 1e-4 / wd 1e-4; brain: 1e-3 / 1e-3, paper Supp. Table 4).
Paper: every source helps as a scaffold, the brain-inspired prior most consistently.

    python -m experiments.fig5_constraints            # full (GPU)
    python -m experiments.fig5_constraints --smoke    # CPU pipeline check
    python -m experiments.fig5_constraints --from RECORDS    # from job records

``RECORDS`` is a folder of ``python -m experiments.pc_study`` job records
(``experiments/reports/pc_study/<recipe>-<size>/``); the report goes to
``experiments/reports/fig5_constraints/<recipe>-<size>/`` unless ``--report``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments import _common as C
from experiments import _jobs as J
from experiments import _pc as P
from mpjax.errors import require
from mpjax.pc import summary as S

NAME = "fig5_constraints"
SOURCES = ("none", "velocity", "rate-pi", "brain-pi", "oracle")


def figures(report: Path, scene: str, rows: list) -> None:
    """``neighborhood.png`` (H(k), LCMC(k)) and ``metrics.png`` (four metrics and
    their percentage change from plain PC, paired by seed) of ``rows``
    ``[(label, {seed: summary})]``: means over seeds with 95 % t bands and error
    bars, each seed a faint point."""
    S.curves_figure(report / "neighborhood.png", [(scene, rows)])
    labels = [label for label, _ in rows]
    S.bar_figure(
        report / "metrics.png",
        rows,
        [
            ("H_mean", "H(k) mean"),
            ("LCMC_mean", "LCMC(k) mean"),
            ("position_error_m", "position error (m)"),
            ("next_image_error", "next-image error"),
        ],
        baseline=S.LABELS["none"] if S.LABELS["none"] in labels else None,
    )


def main(argv=None):
    p = C.parser(NAME, __doc__.split("\n\n")[0], "pc")
    p.add_argument("--scene", default="aliased")
    p.add_argument("--sources", default=",".join(SOURCES))
    args = p.parse_args(argv)
    sources = tuple(s for s in args.sources.split(",") if s)
    if args.from_study and (Path(args.from_study) / J.JOBS).is_dir():
        return from_records(args, sources, Path(args.from_study))
    seeds = P.seeds(args)
    sz = P.sizes(args)
    work, report = C.work_dir(NAME, args), C.report_dir(NAME, args)
    progress = not args.no_progress
    data = P.ensure_dataset(args.scene, work, sz, args.seed, progress)
    pis = {}
    if "rate-pi" in sources:
        pis["rate-pi"] = P.ensure_pi(
            "rate", work, sz, args.smoke, progress, args.pi_rate
        )
    if "brain-pi" in sources:
        pis["brain-pi"] = P.ensure_pi(
            "brain", work, sz, args.smoke, progress, args.pi_brain
        )
    runs = {s: (data, dict(constraint=s, pi=pis.get(s))) for s in sources}
    results = P.run_seeds(args, work, sz, runs)
    rows = [(S.LABELS[source], results[source]) for source in sources]
    write(report, args, sz, rows, len(seeds), P.diverged_note(results, args))
    return 0


def from_records(args, sources, folder: Path) -> int:
    """The report of the Fig. 5 job records in ``folder`` (``python -m
    experiments.pc_study``'s, one recipe and size): the scene's models of ``sources``
    over the seeds that have records, the missing ones named."""
    from mpjax.pc import study

    records = J.load_records(folder)
    require(records, f"--from {folder}: no job records in {folder / J.JOBS}")
    sz = P.Sizes(**records[0]["size"])
    evals = J.record_evals(records)
    seeds = sorted({r["model"]["seed"] for r in records})
    # the header names the records' seeds, not this call's
    args = argparse.Namespace(**{**vars(args), "seed": seeds[0], "seeds": len(seeds)})
    models = [
        m
        for m in study.figure_models(seeds[0])["fig5_constraints"]
        if m.scene == args.scene and m.source in sources
    ]
    rows, missing = [], []
    for m in models:
        for _, per_seed in J.seed_rows([m], args.scene, seeds, evals):
            rows.append((S.LABELS[m.source], per_seed))
        missing += [
            f"{S.LABELS[m.source]} seed {s}"
            for s in seeds
            if m._replace(seed=s).name not in evals
        ]
    require(rows, f"--from {folder}: no Fig. 5 records of scene {args.scene}")
    recipe = records[0]["recipe"]
    note = (
        f"\n\n{J.provenance_line(records)} Recipe {recipe['version']} "
        f"({recipe['pixels']} pixels)."
        + (f" Missing jobs: {', '.join(missing)}." if missing else "")
        + "\n"
    )
    if args.report or args.smoke:  # smoke output never lands in the committed reports
        report = C.report_dir(NAME, args)
    else:
        report = C.REPORTS / NAME / folder.name
    write(report, args, sz, rows, len(seeds), note)
    return 0


def write(report: Path, args, sz, rows: list, n_seeds: int, note: str) -> None:
    """The report and its figures of ``rows`` ``[(label, {seed: summary})]``."""
    report.mkdir(parents=True, exist_ok=True)
    figures(report, args.scene, rows)
    baseline = rows[0][1] if rows[0][0] == S.LABELS["none"] else None
    body = (
        f"Scene {args.scene}: {sz.robots} robots x {sz.frames} frames at "
        f"{sz.resolution} px; {sz.epochs} epochs per model; PIs pretrained "
        f"{sz.pi_steps} steps. Changes relative to plain PC of the same seed. "
        f"{S.seeds_note(n_seeds)} Figures: means over seeds with 95 % t intervals, "
        "each seed a point.\n\n"
        + S.seed_table(rows, baseline)
        + "\n\n![H(k), LCMC(k)](neighborhood.png)\n\n![metrics](metrics.png)\n"
        + note
    )
    meta = P.meta(NAME, args, sz)
    path = C.write_report(
        report,
        C.header("Figure 5: self-motion sources as structural priors", meta) + body,
    )
    print(f"report: {path}")


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
