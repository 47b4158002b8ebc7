"""The paper's whole PI study as ONE compiled sweep: Fig. 3, Fig. 4, Supp. Figs. 1-2.

The union of the four experiments' configurations (31 distinct configurations x 3
seeds = 93 trainings, all padded to 256 hidden / 3600 place cells) runs as one
jitted, vmapped, sharded program, evaluated at the Supp. Fig. 1 checkpoints; then each
figure's report is written from its subset of the results, exactly as the single
scripts would. Re-running the same command resumes.

    python -m experiments.pi_study                 # full (GPU)
    python -m experiments.pi_study --steps 50000   # as far as the GPU time allows
    python -m experiments.pi_study --smoke         # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments import _common as C
from experiments import (
    fig3_pi_variants,
    fig4_capacity,
    figS1_convergence,
    figS2_alpha,
)
from mpjax.pi.sweep.spec import PROGRAM_GROUPINGS, program_groups

NAME = "pi_study"
EXPERIMENTS = (fig3_pi_variants, fig4_capacity, figS1_convergence, figS2_alpha)


def _key(config: dict) -> str:
    """Identity of a configuration: without the seed, unset values and
    hyperparameters equal to the variant's default (Supp. Fig. 2's alpha = 0.5 IS
    the default brain-inspired run of Fig. 3, so it is trained once)."""
    from mpjax.pi.model import VARIANT_DEFAULTS

    defaults = VARIANT_DEFAULTS[config["variant"]]
    kept = {
        k: v
        for k, v in config.items()
        if k != "seed" and v is not None and not (k in defaults and defaults[k] == v)
    }
    return repr(sorted(kept.items()))


def union_configs() -> list[dict]:
    seen, out = set(), []
    for exp in EXPERIMENTS:
        for c in exp.configs():
            if _key(c) not in seen:
                seen.add(_key(c))
                out.append(c)
    return out


def subset(results: list, configs: list[dict], smoke: bool) -> list:
    """Results whose configuration (without the seed) is one of ``configs``, each
    relabelled with the configuration asked for (an alpha-0.5 result serves Fig. 3
    without an alpha and Supp. Fig. 2 with one)."""
    wanted = {}
    for c in configs:
        c = C.smoke_size(c) if smoke else c
        wanted[_key(c)] = c
    out = []
    for r in results:
        asked = wanted.get(_key(r.config))
        if asked is not None:
            out.append(r._replace(config={**r.config, **asked}))
    return out


def main(argv=None) -> int:
    p = C.parser(NAME, __doc__.splitlines()[0])
    p.add_argument(
        "--group",
        default="one",
        choices=PROGRAM_GROUPINGS,
        help="how the configurations are split into compiled sweeps, each padded to "
        "its largest (hidden, cells): one (default: all in one) or shape (one per "
        "shape: ~2x fewer padded FLOPs for this study, 8 compiles); with "
        "--time-budget the largest program gets a share by its work (configs x "
        "hidden x cells) and no other trains further than it got, so the figures "
        "compare configurations at one step count",
    )
    p.add_argument(
        "--buckets",
        dest="group",
        action="store_const",
        const="shape",
        help="the same as --group shape",
    )
    p.add_argument(
        "--train-only",
        action="store_true",
        help="train (to --time-budget or the end) and checkpoint, no evaluation at the "
        "stop and no reports: for a call that a later one (the same command without "
        "--train-only) resumes; the scheduled evaluations still run as reached",
    )
    args = p.parse_args(argv)
    steps, _, chunk, _ = C.sizes(args.smoke, args.steps, args.seeds, args.chunk_steps)
    wanted = [-(-s // chunk) * chunk for s in figS1_convergence.eval_steps(steps)]
    configs = union_configs()
    if args.group == "one":
        _, results, meta = C.run(NAME, configs, args, eval_steps=wanted)
    else:
        import copy
        import time

        groups = program_groups(configs, args.group)
        suffix = "-buckets"
        base_out = (
            Path(args.out)
            if args.out
            else C.REPO / "runs" / (NAME + suffix + ("-smoke" if args.smoke else ""))
        )
        order = sorted(groups.items(), reverse=True)  # the largest shape first
        cost = [len(g) * h * n_p for (h, n_p), g in order]  # ~ decoder work per step
        t0 = time.perf_counter()
        results, metas, cap = [], [], None
        for i, ((h, n_p), group) in enumerate(order):
            sub = copy.copy(args)
            sub.out = str(base_out / f"h{h}_p{n_p}")
            if args.time_budget is not None:
                left = max(0.0, args.time_budget - (time.perf_counter() - t0))
                # the first (largest) shape: its share by work, less room for the
                # other shapes' compiles; the rest: what is left, up to its steps
                sub.time_budget = left * 0.85 * cost[0] / sum(cost) if i == 0 else left
            if cap is not None:  # no shape trains further than the first got
                sub.steps = cap
            _, rs, m = C.run(NAME, group, sub, eval_steps=wanted)
            if args.time_budget is not None and cap is None:
                cap = max(m["steps_run"], chunk)
            results += rs
            metas.append(m)
        meta = dict(metas[0])
        meta["n_configs"] = sum(m["n_configs"] for m in metas)
        meta["steps_run"] = min(m["steps_run"] for m in metas)
        meta["steps_evaluated"] = min(m["steps_evaluated"] for m in metas)
        meta["sweep_dir"] = str(base_out)
    if args.train_only:
        print(
            f"trained to step {meta['steps_run']:,} of {meta['steps_planned']:,} in "
            f"{meta['sweep_dir']}: run the same command without --train-only to "
            "resume, evaluate and write the reports"
        )
        return 0
    for exp in EXPERIMENTS:
        part = subset(results, exp.configs(), args.smoke)
        n_cfg = f"{len(part)} (of {meta['n_configs']} in the study sweep"
        n_cfg += f", in {args.group} programs)" if args.group != "one" else ")"
        sub_meta = dict(meta, n_configs=n_cfg)
        if args.group != "one":  # a figure's configurations may span programs
            sub_meta["steps_run"] = min(
                (int(r.step[-1]) for r in part if len(r.step)), default=0
            )
        # --report DIR: one sub-folder per figure (DIR/fig3_pi_variants/, ...)
        out_dir = (
            Path(args.report) / exp.NAME / ("smoke" if args.smoke else "")
            if args.report
            else C.report_dir(exp.NAME, args)
        )
        text = exp.report(part, sub_meta, out_dir)
        print(text.split("## Figures")[0])
    return 0


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
