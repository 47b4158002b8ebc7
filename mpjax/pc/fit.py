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

from mpjax.pc import constraint as constraint_lib
from mpjax.pc import evaluate
from mpjax.pc import step as step_lib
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
) -> step_lib.TrainConfig:
    """The paper's ``recipe`` (tiny with ``smoke``, the CPU reduced-size model with
    ``cpu``) for the dataset in ``data_dir``,
    with ``constraint`` (``pi``: the frozen PI's run directory), the geometric loss and
    its ``lambda``; ``epochs`` / ``max_steps`` override the recipe's when given."""
    cfg = step_lib.recipe_config(recipe)
    if smoke:
        cfg = step_lib.smoke_config(cfg)
    elif cpu:
        cfg = step_lib.cpu_config(cfg)
    changes = {"epochs": epochs, "max_steps": max_steps}
    cfg = dataclasses.replace(
        cfg,
        geo_loss=geo_loss,
        lambda_geo=lambda_geo,
        seed=seed,
        constraint=constraint_lib.ConstraintConfig(
            kind=constraint, pi_run=str(pi) if pi else None
        ),
        **{k: v for k, v in changes.items() if v is not None},
    )
    cfg.validate()
    cfg = train_lib.match_resolution(cfg, data_dir, smoke)
    window = min(20, cfg.epochs // 10)
    return dataclasses.replace(cfg, snapshot_epochs=window if window > 1 else 0)


def eval_config(
    cfg: step_lib.TrainConfig,
    smoke: bool = False,
    save_latents: bool = False,
    cpu: bool = False,
) -> evaluate.EvalConfig:
    """Evaluation settings matching ``cfg``'s snapshot window (the final epochs)."""
    ecfg = evaluate.EvalConfig()
    if smoke:
        ecfg = evaluate.smoke_config()
    elif cpu:
        ecfg = evaluate.cpu_config()
    window = cfg.snapshot_epochs
    return dataclasses.replace(
        ecfg,
        save_latents=save_latents,
        map_epochs=min(ecfg.map_epochs, max(1, window // 2)),
        position_epochs=min(ecfg.position_epochs, max(1, window)),
    )


def fit(
    cfg: step_lib.TrainConfig,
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
    summary_path = run_dir / "eval.json"
    checkpoint = run_dir / train_lib.CHECKPOINT
    current = (
        summary_path.is_file()
        and summary_path.stat().st_mtime >= checkpoint.stat().st_mtime
        and (not ecfg.save_latents or (run_dir / "latents.npz").is_file())
    )
    if current:
        return evaluate.reported_metrics(json.loads(summary_path.read_text()))
    summary = evaluate.evaluate(run_dir, data_dir, ecfg, progress=progress)
    return evaluate.reported_metrics(summary)
