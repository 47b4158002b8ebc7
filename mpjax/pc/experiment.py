"""Shared plumbing of the PC experiment scripts (``experiments/fig2_pc_maps.py``,
``fig5_constraints.py``, ``tableS1_S2_losses_lambda.py``, ``fig6_eden.py``).

Every stage is resumable and reused when already complete: datasets
(``mpjax data generate``), PI pretraining (``mpjax pi train``), PC training
(``mpjax pc train``, exact resume) and evaluation (``eval.json``). Work goes to
``runs/<experiment>/`` (``--out``), reports to ``experiments/reports/<experiment>/``
(``--report``; ``--smoke`` reports go to ``.../smoke/`` and say so in their first line).

Sizes: full runs use the paper's recipe (SGD 0.1 Nesterov, OneCycle, batch 16, 10-frame
windows, 200 epochs; EDEN: Adam 1e-3, 50 epochs) on datasets of ``--robots`` x
``--steps`` frames at 64 x 64, and PIs pretrained for ``--pi-steps`` (paper: 500k) with
256 units and 3600 place cells. ``--smoke`` shrinks everything to finish in minutes on
CPU (tiny datasets and models; numbers are then meaningless and marked so).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import io
import json
import platform
from pathlib import Path

import numpy as np

from mpjax.errors import require

REPO = Path(__file__).resolve().parent.parent.parent
LABELS = {
    "none": "PC",
    "velocity": "PC + velocity input",
    "rate-pi": "PC + rate-based PI",
    "brain-pi": "PC + brain-inspired PI",
    "oracle": "PC + oracle place code",
}


def parser(name: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"experiments/{name}.py", description=description)
    p.add_argument("--smoke", action="store_true", help="tiny CPU run (minutes)")
    p.add_argument("--out", default=None, help=f"work directory (default runs/{name})")
    p.add_argument("--report", default=None, help="report directory")
    p.add_argument("--epochs", type=int, default=None, help="PC epochs (paper 200/50)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on PC steps")
    p.add_argument("--robots", type=int, default=None, help="dataset robots (64)")
    p.add_argument("--steps", type=int, default=None, help="frames per robot (2000)")
    p.add_argument("--pi-steps", type=int, default=None, help="PI steps (500000)")
    p.add_argument("--pi-brain", default=None, help="existing brain-PI run directory")
    p.add_argument("--pi-rate", default=None, help="existing rate-PI run directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    return p


@dataclasses.dataclass(frozen=True)
class Sizes:
    robots: int
    steps: int
    resolution: int
    pi_steps: int
    epochs: int
    max_steps: int


def sizes(args, real: bool = False) -> Sizes:
    if args.smoke:
        base = Sizes(
            robots=3, steps=40, resolution=16, pi_steps=200, epochs=2, max_steps=12
        )
    else:
        base = Sizes(
            robots=64,
            steps=2000,
            resolution=64,
            pi_steps=500_000,
            epochs=50 if real else 200,
            max_steps=0,
        )
    changes = {
        k: getattr(args, k)
        for k in ("robots", "steps", "pi_steps", "epochs", "max_steps")
        if getattr(args, k, None) is not None
    }
    out = dataclasses.replace(base, **changes)
    require(out.robots >= 1 and out.steps >= 12, "need >= 1 robot and >= 12 frames")
    require(out.epochs >= 1, f"--epochs must be >= 1, got {out.epochs}")
    require(out.max_steps >= 0, f"--max-steps must be >= 0, got {out.max_steps}")
    require(out.pi_steps >= 0, f"--pi-steps must be >= 0, got {out.pi_steps}")
    return out


def dirs(name: str, args) -> tuple[Path, Path]:
    work = Path(args.out) if args.out else REPO / "runs" / name
    report = (
        Path(args.report) if args.report else REPO / "experiments" / "reports" / name
    )
    if args.smoke:
        report = report / "smoke"
        work = work / "smoke"
    return work, report


def _complete_dataset(path: Path) -> bool:
    meta = path / "meta.json"
    if not meta.is_file():
        return False
    try:
        return bool(json.loads(meta.read_text()).get("complete"))
    except json.JSONDecodeError:
        return False


def ensure_dataset(
    scene: str,
    root: Path,
    sz: Sizes,
    seed: int,
    progress: bool,
    robots: int | None = None,
) -> Path:
    """``mpjax data generate`` for ``scene`` (resumes; reused when complete)."""
    from mpjax.cli import main

    path = root / f"data_{scene}"
    if _complete_dataset(path):
        return path
    argv = [
        "data",
        "generate",
        "--scene",
        scene,
        "--robots",
        str(robots or sz.robots),
        "--steps",
        str(sz.steps),
        "--resolution",
        str(sz.resolution),
        "--seed",
        str(seed),
        "--out",
        str(path),
        "--chunk",
        str(min(100, max(10, sz.steps // 2))),
    ]
    if not progress:
        argv.append("--no-progress")
    status = main(argv)
    require(status == 0, f"mpjax data generate failed for scene {scene}")
    return path


def ensure_pi(
    variant: str,
    root: Path,
    sz: Sizes,
    smoke: bool,
    progress: bool,
    existing: str | None = None,
) -> Path:
    """A pretrained PI (``rate`` / ``brain``): ``existing`` or ``mpjax pi train``."""
    from mpjax.cli import main

    if existing:
        return Path(existing)
    path = root / f"pi_{variant}"
    if (path / "checkpoint.npz").is_file() and (path / "metrics.csv").is_file():
        rows = (path / "metrics.csv").read_text().strip().splitlines()
        done = rows and rows[-1].split(",")
        header = rows[0].split(",") if rows else []
        if (
            done
            and "step" in header
            and int(float(done[header.index("step")])) >= (sz.pi_steps)
        ):
            return path
    argv = [
        "pi",
        "train",
        "--variant",
        variant,
        "--out",
        str(path),
        "--steps",
        str(sz.pi_steps),
    ]
    if smoke:
        argv.append("--smoke")
    if not progress:
        argv.append("--no-progress")
    if (path / "checkpoint.npz").is_file():
        argv.append("--resume")
    status = main(argv)
    require(status == 0, f"mpjax pi train failed for variant {variant}")
    return path


def run_pc(
    data: Path,
    out: Path,
    *,
    constraint: str = "none",
    pi: Path | None = None,
    geo_loss: str = "kl",
    lambda_geo: float = 0.2,
    sz: Sizes,
    smoke: bool,
    recipe: str = "simulation",
    seed: int = 0,
    progress: bool = True,
    save_latents: bool = False,
) -> dict:
    """Train (or resume) and evaluate one PC model; returns its ``eval.json`` with the
    reported metrics averaged over the final epochs (``evaluate.reported_metrics``)."""
    from mpjax.pc import cli as pc_cli
    from mpjax.pc import evaluate
    from mpjax.pc import train as train_lib

    args = argparse.Namespace(
        recipe=recipe,
        smoke=smoke,
        config=None,
        geo_loss=geo_loss,
        lambda_geo=lambda_geo,
        epochs=sz.epochs,
        max_steps=sz.max_steps or None,
        batch_size=None,
        seed=seed,
        constraint=constraint,
        pi=str(pi) if pi else None,
        velocity_scale=None,
    )
    cfg = pc_cli._match_resolution(pc_cli.build_config(args), data, smoke)
    # Final-epoch averaging as the paper (final 10 / 20 of 200 epochs), scaled down for
    # shorter runs so that it never reaches into the first 90 % of training; runs of
    # under 20 epochs report their final checkpoint.
    window = min(20, cfg.epochs // 10)
    cfg = dataclasses.replace(cfg, snapshot_epochs=window if window > 1 else 0)
    ev_path = out / "eval.json"
    ckpt = out / train_lib.CHECKPOINT
    finished = False
    if ckpt.is_file() and (out / "config.json").is_file():
        record = json.loads((out / "config.json").read_text())
        rows = (
            (out / "metrics.csv").read_text().splitlines()
            if (out / "metrics.csv").is_file()
            else []
        )
        finished = bool(rows) and int(rows[-1].split(",")[1]) >= record["total_steps"]
    if not finished:
        train_lib.train(cfg, data, out, progress=progress)
    if (
        ev_path.is_file()
        and ev_path.stat().st_mtime >= ckpt.stat().st_mtime
        and not (save_latents and not (out / "latents.npz").is_file())
    ):
        return evaluate.reported_metrics(json.loads(ev_path.read_text()))
    ecfg = pc_cli._eval_config(smoke, None, None, False)
    ecfg = dataclasses.replace(
        ecfg,
        save_latents=save_latents,
        map_epochs=min(ecfg.map_epochs, max(1, window // 2)),
        position_epochs=min(ecfg.position_epochs, window),
    )
    summary = evaluate.evaluate(out, data, ecfg, progress=progress)
    return evaluate.reported_metrics(summary)


def relative_change(value: float, baseline: float, higher_is_better: bool) -> str:
    if baseline == 0 or value is None or baseline is None:
        return "n/a"
    change = (value - baseline) / abs(baseline) * 100
    good = change > 0 if higher_is_better else change < 0
    return f"{change:+.1f}%{'' if good else ' (worse)'}"


def results_table(rows: list[tuple[str, dict]], baseline: dict | None = None) -> str:
    """Markdown table of eval summaries (``rows``: label, eval.json); changes are
    relative to ``baseline``."""
    metrics = (
        ("H_mean", True, 4),
        ("LCMC_mean", True, 4),
        ("position_error_m", False, 4),
        ("next_image_error", False, 5),
    )
    lines = [
        "| model | H(k) mean | LCMC(k) mean | position error (m) | next-image error |",
        "|---|---|---|---|---|",
    ]
    for label, s in rows:
        cells = []
        for key, higher, digits in metrics:
            cell = f"{s[key]:.{digits}f}"
            if baseline is not None and s is not baseline:
                cell += f" ({relative_change(s[key], baseline[key], higher)})"
            cells.append(cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curves_figure(path: Path, panels: list[tuple[str, list[tuple[str, dict]]]]) -> None:
    """H(k), LCMC(k) curves: one column per panel (e.g. scene), a line per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_bytes

    fig, axes = plt.subplots(
        2, len(panels), figsize=(4.2 * len(panels), 6.4), squeeze=False
    )
    for col, (title, rows) in enumerate(panels):
        for label, s in rows:
            axes[0, col].plot(s["ks"], s["H"], marker=".", label=label)
            axes[1, col].plot(s["ks"], s["LCMC"], marker=".", label=label)
        axes[0, col].set(title=title, ylabel="H(k)")
        axes[1, col].set(xlabel="k", ylabel="LCMC(k)")
    axes[0, 0].legend(fontsize=7)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def bar_figure(path: Path, rows: list[tuple[str, dict]], keys: list[tuple[str, str]]):
    """Bars of summary values (``keys``: eval.json key, axis label) per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_bytes

    fig, axes = plt.subplots(
        1, len(keys), figsize=(3.6 * len(keys), 3.4), squeeze=False
    )
    labels = [label for label, _ in rows]
    for ax, (key, name) in zip(axes[0], keys, strict=True):
        ax.bar(range(len(rows)), [s[key] for _, s in rows], color="C0")
        ax.set_xticks(range(len(rows)), labels, rotation=30, ha="right", fontsize=7)
        ax.set(ylabel=name)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def write_report(report: Path, title: str, body: str, smoke: bool) -> Path:
    import jax

    from mpjax.io import atomic_write_text

    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = []
    if smoke:
        head.append(
            "**SMOKE RUN: tiny data and models, numbers are not meaningful.**\n"
        )
    head.append(f"# {title}\n")
    head.append(
        f"Generated {stamp} on {jax.devices()[0].device_kind} "
        f"(JAX {jax.__version__}, Python {platform.python_version()}).\n"
    )
    path = report / "report.md"
    atomic_write_text(path, "\n".join(head) + "\n" + body.strip() + "\n")
    return path


def fmt_list(values, digits: int = 4) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in np.asarray(values, np.float64))
