"""One PC model from a dataset to its reported metrics: configure, train (or resume),
evaluate; a finished run and a current ``eval.json`` are reused, not recomputed.

The reported metrics average over the final epochs as the paper does (final 10 / 20
of 200 epochs), scaled down for shorter runs so that the window never reaches into the
first 90 % of training; runs of under 20 epochs report their final checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from mpjax.pc import config, evaluate
from mpjax.pc import train as train_lib


def train_config(
    data_dir: str | Path,
    *,
    recipe: str = "simulation",
    smoke: bool = False,
    cpu: bool = False,
    constraint: str = "none",
    pi: str | Path | None = None,
    geo_loss: str = "kl",
    lambda_geo: float = 0.2,
    epochs: int | None = None,
    max_steps: int | None = None,
    seed: int = 0,
) -> config.TrainConfig:
    """The paper's ``recipe`` (tiny with ``smoke``, the CPU reduced-size model with
    ``cpu``) for the dataset in ``data_dir``, with ``constraint`` (``pi``: the frozen
    PI's run directory), the geometric loss and its ``lambda``; ``epochs`` /
    ``max_steps`` override the recipe's when given (:func:`mpjax.pc.config.build`)."""
    return config.build(
        data_dir,
        recipe=recipe,
        smoke=smoke,
        cpu=cpu,
        constraint=constraint,
        pi=pi,
        geo_loss=geo_loss,
        lambda_geo=lambda_geo,
        epochs=epochs,
        max_steps=max_steps,
        seed=seed,
    )


def eval_config(
    cfg: config.TrainConfig,
    smoke: bool = False,
    save_latents: bool = False,
    cpu: bool = False,
) -> evaluate.EvalConfig:
    """Evaluation settings matching ``cfg``'s snapshot window (the final epochs); a
    smoke evaluation writes no figures (``mpjax pc eval --smoke`` still does)."""
    ecfg = evaluate.EvalConfig()
    if smoke:
        ecfg = evaluate.smoke_config()
    elif cpu:
        ecfg = evaluate.cpu_config()
    window = cfg.snapshot_epochs
    return dataclasses.replace(
        ecfg,
        figures=not smoke,
        save_latents=save_latents,
        map_epochs=min(ecfg.map_epochs, max(1, window // 2)),
        position_epochs=min(ecfg.position_epochs, max(1, window)),
    )


def fit(
    cfg: config.TrainConfig,
    data_dir: str | Path,
    run_dir: str | Path,
    ecfg: evaluate.EvalConfig,
    progress: bool = True,
) -> dict:
    """Train (or resume) ``cfg`` on ``data_dir`` into ``run_dir`` and evaluate it.

    Returns:
        The run's ``eval.json`` with the reported metrics
        (:func:`mpjax.pc.evaluate.reported_metrics`).
    """
    run_dir = Path(run_dir)
    if not train_lib.is_finished(run_dir):
        train_lib.train(cfg, data_dir, run_dir, progress=progress)
    return evaluate_all([run_dir], [data_dir], [ecfg], progress)[0]


def current_evaluation(run_dir: str | Path, ecfg: evaluate.EvalConfig) -> dict | None:
    """``run_dir``'s ``eval.json`` when it is at least as new as the checkpoint (and
    ``latents.npz`` exists where ``ecfg`` asks for it), else ``None``."""
    run_dir = Path(run_dir)
    summary_path = run_dir / "eval.json"
    checkpoint = run_dir / train_lib.CHECKPOINT
    current = (
        summary_path.is_file()
        and summary_path.stat().st_mtime >= checkpoint.stat().st_mtime
        and (not ecfg.save_latents or (run_dir / "latents.npz").is_file())
    )
    return json.loads(summary_path.read_text()) if current else None


def evaluate_all(
    run_dirs: list[str | Path],
    data_dirs: list[str | Path],
    ecfgs: list[evaluate.EvalConfig],
    progress: bool = True,
) -> list[dict]:
    """The reported metrics (:func:`mpjax.pc.evaluate.reported_metrics`) of finished
    runs: a current ``eval.json`` is reused, the other runs are evaluated together
    (:func:`mpjax.pc.evaluate.evaluate_runs`: their probes in batched programs)."""
    summaries = [
        current_evaluation(run, ecfg) for run, ecfg in zip(run_dirs, ecfgs, strict=True)
    ]
    todo = [i for i, summary in enumerate(summaries) if summary is None]
    if todo:
        fresh = evaluate.evaluate_runs(
            [run_dirs[i] for i in todo],
            [data_dirs[i] for i in todo],
            [ecfgs[i] for i in todo],
            progress=progress,
        )
        for i, summary in zip(todo, fresh, strict=True):
            summaries[i] = summary
    return [evaluate.reported_metrics(summary) for summary in summaries]
