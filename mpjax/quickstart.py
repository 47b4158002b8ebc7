"""``mpjax quickstart``: a small end-to-end run on CPU in a few minutes.

Stage 1 (path integration): pretrains a small brain-inspired and a small rate-based PI
on simulated rodent trajectories (paper hyperparameters per variant, reduced sizes),
evaluates both on fresh trajectories, prints a comparison table and writes, under
``--out`` (default ``./mpjax-quickstart/``)::

    pi/brain/  pi/rate/     config.json, checkpoint.npz, metrics.csv, eval.json,
                            ratemaps.png, trajectories.png, training.png
    pi_comparison.png       training curves of both variants
    eval.json               the comparison table as JSON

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
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_bytes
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
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(out / "pi_comparison.png", buffer.getvalue())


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


def run(args: argparse.Namespace) -> int:
    from mpjax.io import atomic_write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = pi_stage(out, smoke=args.smoke, progress=not args.no_progress)
    table = format_table(results)
    print(
        "\nPath-integration pretraining (small sizes; paper: hidden 256, 3600 cells, "
        "500k steps)\n"
    )
    print(table)
    atomic_write_json(out / "eval.json", {"pi": results})
    print(f"\nfigures and eval.json in {out}/")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "quickstart",
        help="small end-to-end run on CPU (a few minutes): PI pretraining comparison",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--out", default="mpjax-quickstart", help="output folder")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (~1 minute)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


__all__ = ["register", "pi_stage", "format_table", "dataclasses"]
