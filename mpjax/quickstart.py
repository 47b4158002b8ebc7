"""``mpjax quickstart``: a small end-to-end run on CPU in a few minutes.

Stage 1 (path integration): pretrains a small brain-inspired and a small rate-based PI
on simulated rodent trajectories (paper hyperparameters per variant, reduced sizes),
evaluates both on fresh trajectories, prints a comparison table and writes, under
``--out`` (default ``./mpjax-quickstart/``)::

    pi/brain/  pi/rate/     config.json, checkpoint.npz, metrics.csv, eval.json,
                            ratemaps.png, trajectories.png, training.png
    pi_comparison.png       training curves of both variants
    eval.json               the comparison table as JSON

Stage 2 (cognitive map, skipped with ``--pi-only``): a tiny quadruped dataset in the
highly aliased scene (``mpjax data generate``), then two tiny predictive-coding models
trained on it, without and with the brain-inspired PI of stage 1 as self-motion
constraint (KL, lambda 0.2), evaluated on held-out robots (H(k), LCMC(k), position-probe
error, next-image error)::

    map/data_aliased/       the dataset (shards + meta.json)
    map/pc/  map/pc_brain/  PC runs with eval.json and figures
    map_comparison.png      H(k) and LCMC(k) curves of both models

Re-running continues from the checkpoints already there.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

SIZES = {
    # hidden, place cells, batch, steps, chunk
    "full": dict(n_hidden=64, n_place=400, batch_size=64, steps=2000, chunk_steps=250),
    "smoke": dict(n_hidden=32, n_place=144, batch_size=32, steps=200, chunk_steps=50),
}
VARIANTS = ("brain", "rate")
# the map stage: dataset robots x frames at a resolution; PC epochs capped at max_steps
MAP_SIZES = {
    "full": dict(robots=4, frames=120, resolution=16, epochs=4, max_steps=80),
    "smoke": dict(robots=3, frames=40, resolution=16, epochs=2, max_steps=12),
}


def pi_stage(out: Path, smoke: bool = False, progress: bool = True, log=print) -> dict:
    """Train + evaluate the quickstart PI variants; returns ``{variant: summary}``."""
    from mpjax.pi.evaluate import EvalSettings, evaluate_run
    from mpjax.pi.model import PIConfig
    from mpjax.pi.train import RunConfig, TrainSettings, train_run

    size = SIZES["smoke" if smoke else "full"]
    settings = EvalSettings(
        n_trajectories=200 if smoke else 1000,
        ratemap_trajectories=1000 if smoke else 10000,
        batch_size=200 if smoke else 500,
        bins=16 if smoke else 24,
    )
    results = {}
    for variant in VARIANTS:
        run = RunConfig(
            train=TrainSettings(
                variant=variant,
                steps=size["steps"],
                batch_size=size["batch_size"],
                chunk_steps=size["chunk_steps"],
                checkpoint_every=2,
            ),
            model=PIConfig(n_hidden=size["n_hidden"], n_place=size["n_place"]),
        )
        run_dir = out / "pi" / variant
        resume = (run_dir / "checkpoint.npz").is_file()
        log(
            f"[pi] {variant}: hidden {size['n_hidden']}, "
            f"{size['n_place']} place cells, "
            f"{size['steps']} steps of {size['batch_size']} trajectories -> {run_dir}"
        )
        t0 = time.perf_counter()
        _, rows = train_run(run, run_dir, resume=resume, progress=progress, log=log)
        train_s = time.perf_counter() - t0
        result = evaluate_run(run_dir, settings)
        results[variant] = {
            "steps": result["step"],
            "test_error_cm": result["error_cm"],
            "decoding_floor_cm": result["decoding_floor_cm"],
            "final_kl": rows[-1]["kl"] if rows else float("nan"),
            "spike_rate": rows[-1]["spike_rate"] if rows else float("nan"),
            "gridness_hexagonal_mean": result.get("gridness_hexagonal_mean"),
            "gridness_square_mean": result.get("gridness_square_mean"),
            "train_wall_s": train_s,
            "run_dir": str(run_dir),
        }
    _plot_comparison(out, results)
    return results


def _plot_comparison(out: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_figure
    from mpjax.pi.train import read_metrics

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for variant, summary in results.items():
        rows = read_metrics(Path(summary["run_dir"]) / "metrics.csv")
        steps = [r["step"] for r in rows]
        axes[0].plot(steps, [r["kl"] for r in rows], label=variant)
        axes[1].plot(steps, [r["error_cm"] for r in rows], label=variant)
    axes[0].set_ylabel("KL to the place code (nats)")
    axes[1].set_ylabel("decoded error (cm)")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("training step")
        ax.legend()
    fig.tight_layout()
    atomic_write_figure(out / "pi_comparison.png", fig, bbox_inches=None)
    plt.close(fig)


def format_table(results: dict) -> str:
    """Markdown table of the PI stage."""
    lines = [
        "| PI variant | steps | test error (cm) | decoding floor (cm) | KL (nats) | "
        "spike rate | hex. gridness (mean) | sq. gridness (mean) | train time (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def fmt(v, spec=".3f"):
        return "n/a" if v is None else format(v, spec)

    for variant, r in results.items():
        lines.append(
            f"| {variant} | {r['steps']} | {r['test_error_cm']:.2f} | "
            f"{r['decoding_floor_cm']:.2f} | {r['final_kl']:.3f} | "
            f"{r['spike_rate']:.3f} | "
            f"{fmt(r['gridness_hexagonal_mean'])} | {fmt(r['gridness_square_mean'])} | "
            f"{r['train_wall_s']:.0f} |"
        )
    return "\n".join(lines)


def map_stage(out: Path, smoke: bool = False, progress: bool = True) -> dict:
    """Dataset -> PC without / with the brain-PI constraint -> map metrics.

    Uses stage 1's brain PI (``out/pi/brain``) as the frozen self-motion prior and the
    tiny PC model of ``mpjax pc train --smoke``. Returns ``{"none": eval, "brain-pi":
    eval, "table": markdown}`` (each eval the run's reported ``eval.json``).
    """
    from mpjax.pc import fit, summary
    from mpjax.sim import generate
    from mpjax.sim.dataset import read_meta

    size = MAP_SIZES["smoke" if smoke else "full"]
    root = out / "map"
    data = root / "data_aliased"
    if not ((data / "meta.json").is_file() and read_meta(data).get("complete")):
        config = generate.GenerateConfig(
            scene="aliased",
            robots=size["robots"],
            steps=size["frames"],
            resolution=size["resolution"],
            chunk=min(100, max(10, size["frames"] // 2)),
        )
        generate.generate(config, data, progress=progress)
    results = {}
    for constraint, name in (("none", "pc"), ("brain-pi", "pc_brain")):
        cfg = fit.train_config(
            data,
            smoke=True,
            constraint=constraint,
            pi=out / "pi" / "brain" if constraint == "brain-pi" else None,
            epochs=size["epochs"],
            max_steps=size["max_steps"],
        )
        # the tiny model's evaluation; --smoke leaves out the figures and baselines
        ecfg = dataclasses.replace(
            fit.eval_config(cfg, smoke=True), figures=not smoke, baselines=not smoke
        )
        results[constraint] = fit.fit(cfg, data, root / name, ecfg, progress=progress)
    rows = [(summary.LABELS[k], v) for k, v in results.items()]
    summary.curves_figure(out / "map_comparison.png", [("aliased (tiny)", rows)])
    return {**results, "table": summary.results_table(rows, results["none"])}


def run(args: argparse.Namespace) -> int:
    from mpjax.io import atomic_write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    results = pi_stage(out, smoke=args.smoke, progress=progress)
    record = {"pi": results}
    tables = [
        "Path-integration pretraining (small sizes; paper: hidden 256, 3600 cells, "
        "500k steps)\n",
        format_table(results),
    ]
    if not args.pi_only:
        maps = map_stage(out, smoke=args.smoke, progress=progress)
        record["map"] = {k: maps[k] for k in ("none", "brain-pi")}
        tables += [
            "\nCognitive map in the aliased scene, PC without / with the brain-PI "
            "constraint (tiny sizes: a pipeline demonstration, not the paper's "
            "result)\n",
            maps["table"],
        ]
    atomic_write_json(out / "eval.json", record)
    print("\n" + "\n".join(tables))
    print(f"\nfigures and eval.json in {out}/")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "quickstart",
        help="small end-to-end run on CPU: PI pretraining, dataset, PC maps, metrics",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--out", default="mpjax-quickstart", help="output folder")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (~1 minute)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument(
        "--pi-only", action="store_true", help="stage 1 only (no dataset / PC model)"
    )
    parser.set_defaults(func=run)


__all__ = ["register", "pi_stage", "map_stage", "format_table"]
