"""PI pretraining runs on the host: settings, the run directory, the chunk loop.

A run is :func:`mpjax.pi.step.make_train_chunk` called chunk after chunk; between
chunks the host logs ``metrics.csv`` rows and writes ``checkpoint.npz``, so
``--resume`` continues bit-for-bit (every step samples from ``fold_in(key, step)``).

Run directory::

    RUN_DIR/config.json      the run's configs and hparams (config_record)
    RUN_DIR/metrics.csv      one row per chunk (METRIC_COLUMNS)
    RUN_DIR/checkpoint.npz   the TrainState
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from mpjax.config import from_dict, to_dict
from mpjax.errors import UserError, require
from mpjax.io import (
    atomic_write_csv,
    atomic_write_json,
    load_checkpoint,
    read_json,
    save_checkpoint,
)
from mpjax.motion.place_cells import encode
from mpjax.motion.trajectory import TrajectoryConfig, validate_trajectory_config
from mpjax.pi import model
from mpjax.pi.choices import LOSS_REDUCTIONS
from mpjax.pi.model import PIConfig, PIHparams
from mpjax.pi.step import TrainState, init_train_state, make_train_chunk


@dataclasses.dataclass(frozen=True)
class TrainSettings:
    """Settings of one training run (host loop).

    Attributes:
        variant: one of :data:`mpjax.pi.model.VARIANTS`.
        steps: total training steps (paper default 500k).
        batch_size: trajectories per step (paper: 200).
        seed: run seed (parameters and trajectories).
        chunk_steps: steps per jitted chunk (one metrics.csv row per chunk).
        checkpoint_every: write ``checkpoint.npz`` every this many chunks (and at the
            end).
        alpha, tau_s, threshold_init, surrogate_slope, learning_rate, weight_decay:
            overrides of the variant's defaults (None = :data:`VARIANT_DEFAULTS`).
    """

    variant: str = "brain"
    steps: int = 500_000
    batch_size: int = 200
    seed: int = 0
    chunk_steps: int = 500
    checkpoint_every: int = 10
    alpha: float | None = None
    tau_s: float | None = None
    threshold_init: float | None = None
    surrogate_slope: float | None = None
    learning_rate: float | None = None
    weight_decay: float | None = None

    def hparam_overrides(self) -> dict[str, float | None]:
        return {k: getattr(self, k) for k in model.SCALAR_HPARAMS if hasattr(self, k)}


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that defines a run (written to ``RUN_DIR/config.json``)."""

    train: TrainSettings = TrainSettings()
    model: PIConfig = PIConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()


def validate_run_config(run: RunConfig) -> None:
    """All host-side checks of a run config (a bad value is a :class:`UserError`)."""
    t = run.train
    require(
        t.variant in model.VARIANTS,
        f"unknown variant {t.variant!r} (known: {', '.join(model.VARIANTS)})",
    )
    for name in ("steps", "batch_size", "chunk_steps", "checkpoint_every"):
        value = getattr(t, name)
        require(
            isinstance(value, int) and value > 0,
            f"{name} must be a positive integer, got {value}",
        )
    require(t.seed >= 0, f"seed must be >= 0, got {t.seed}")
    model.validate_config(run.model)
    validate_trajectory_config(run.trajectory)
    model.resolve(run.model, "gpu", run.trajectory.arena_size)  # its error, if any
    model.validate_hparam_values(
        {k: v for k, v in t.hparam_overrides().items() if v is not None}
    )


def run_hparams(run: RunConfig) -> PIHparams:
    """The :class:`PIHparams` of a run (variant defaults + overrides)."""
    return model.hparams_for_variant(
        run.train.variant,
        run.model,
        arena_size=run.trajectory.arena_size,
        **run.train.hparam_overrides(),
    )


def run_keys(seed: int):
    """``(init_key, data_key)`` of a run."""
    init_key, data_key = jax.random.split(jax.random.key(seed))
    return init_key, data_key


def config_record(run: RunConfig, hparams: PIHparams) -> dict:
    """JSON record of a run: configs and the hparams (lists)."""
    return {
        "train": to_dict(run.train),
        "model": to_dict(run.model),
        "trajectory": to_dict(run.trajectory),
        "hparams": {k: np.asarray(v).tolist() for k, v in hparams._asdict().items()},
    }


# PIConfig fields of older records that name implementation choices no longer
# offered (all gave the same values): read as the default path
RETIRED_MODEL_KEYS = ("recurrence", "loss_kernel", "loss_fence", "time_major")
RETIRED_MODEL_KEYS += ("leak_grads",)


def model_record(part):
    """A ``config.json`` ``model`` part without retired keys; a loss reduction that
    is no longer offered reads as "auto"; anything not a dict unchanged."""
    if not isinstance(part, dict):
        return part
    part = {k: v for k, v in part.items() if k not in RETIRED_MODEL_KEYS}
    if part.get("loss_reduction", "auto") not in LOSS_REDUCTIONS:
        part["loss_reduction"] = "auto"
    return part


def _with_defaults(cls, part):
    """A ``config.json`` part as :func:`config_record` writes it today: settings
    added since it was written at their defaults and retired ones dropped, so a run
    made by an older mpjax still resumes; ``part`` itself if it does not parse."""
    if cls is PIConfig:
        part = model_record(part)
    try:
        return to_dict(from_dict(cls, part))
    except (UserError, TypeError, AttributeError):
        return part


def run_config_from_record(record: dict) -> RunConfig:
    """Inverse of :func:`config_record` (configs only)."""
    try:
        return RunConfig(
            train=from_dict(TrainSettings, record["train"]),
            model=from_dict(PIConfig, model_record(record["model"])),
            trajectory=from_dict(TrajectoryConfig, record["trajectory"]),
        )
    except (KeyError, TypeError) as err:
        raise UserError(f"config.json is incomplete or malformed: {err}") from None


def hparams_from_record(record: dict) -> PIHparams:
    """The :class:`PIHparams` stored in a config record."""
    try:
        values = record["hparams"]
        return PIHparams(
            **{k: jnp.asarray(values[k], jnp.float32) for k in PIHparams._fields}
        )
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"config.json has malformed hparams: {err}") from None


METRIC_COLUMNS = (
    "step",
    "loss",
    "loss_mean",
    "ce",
    "kl",
    "l2",
    "error_cm",
    "spike_rate",
    "wall_s",
)


def read_metrics(path: str | Path) -> list[dict]:
    """Rows of a ``metrics.csv`` (floats; ``step`` int)."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        return [
            {k: (int(v) if k == "step" else float(v)) for k, v in r.items()}
            for r in rows
        ]
    except (TypeError, ValueError) as err:
        raise UserError(f"corrupt metrics file {path}: {err}") from None


def train_run(
    run: RunConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    log: Any = print,
) -> tuple[TrainState, list[dict]]:
    """Train one PI model, writing ``config.json``, ``metrics.csv``, ``checkpoint.npz``.

    Args:
        run: the run's configs (validated here).
        out: run directory (created).
        resume: continue from ``out/checkpoint.npz`` (bit-exact; configs must match).
        progress: show a tqdm bar.
        log: function for one-line messages.

    Returns:
        ``(final_state, metric_rows)``.
    """
    validate_run_config(run)
    out = Path(out)
    hparams = run_hparams(run)
    record = config_record(run, hparams)
    ckpt_path = out / "checkpoint.npz"
    init_key, data_key = run_keys(run.train.seed)
    state = init_train_state(init_key, run.model, hparams)
    rows: list[dict] = []
    if resume:
        require(ckpt_path.is_file(), f"--resume: no checkpoint found at {ckpt_path}")
        config_path = out / "config.json"
        if config_path.is_file():
            old = read_json(config_path)
            for part, cls in (("model", PIConfig), ("trajectory", TrajectoryConfig)):
                require(
                    _with_defaults(cls, old.get(part)) == record[part],
                    f"--resume: {part} config differs from the run in {out}",
                )
            same_train = {
                k: v for k, v in old.get("train", {}).items() if k not in ("steps",)
            } == {k: v for k, v in record["train"].items() if k not in ("steps",)}
            require(
                same_train, f"--resume: training settings differ from the run in {out}"
            )
        state, _ = load_checkpoint(ckpt_path, state)
        done = int(state.step)
        rows = [r for r in read_metrics(out / "metrics.csv") if r["step"] <= done]
        log(f"resuming {out} at step {done}")
    else:
        require(
            not ckpt_path.exists(),
            f"{out} already holds a run (checkpoint.npz): pass --resume to continue it "
            "or choose another --out",
        )
        out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "config.json", record)

    total = run.train.steps
    chunk = run.train.chunk_steps
    chunks: dict[int, Any] = {}
    done = int(state.step)
    bar = tqdm(
        total=total, initial=done, disable=not progress, unit="step", dynamic_ncols=True
    )
    t0 = time.perf_counter() - (rows[-1]["wall_s"] if rows else 0.0)
    n_chunks = 0
    try:
        while done < total:
            n = min(chunk, total - done)
            if n not in chunks:
                chunks[n] = make_train_chunk(
                    run.model, run.trajectory, run.train.batch_size, n
                )
            state, metrics = chunks[n](state, data_key, hparams)
            metrics = jax.device_get(metrics)
            done = int(state.step)
            row = {k: float(metrics[k]) for k in METRIC_COLUMNS if k in metrics}
            row.update(step=done, wall_s=time.perf_counter() - t0)
            rows.append(row)
            n_chunks += 1
            bar.update(n)
            bar.set_postfix(loss=f"{row['loss']:.4f}", err_cm=f"{row['error_cm']:.2f}")
            require(
                math.isfinite(row["loss"]),
                f"training diverged at step {done} (loss nan)",
            )
            if n_chunks % run.train.checkpoint_every == 0 or done >= total:
                save_checkpoint(ckpt_path, state)
                atomic_write_csv(out / "metrics.csv", METRIC_COLUMNS, rows)
    finally:
        bar.close()
    if not rows or n_chunks == 0:
        atomic_write_csv(out / "metrics.csv", METRIC_COLUMNS, rows)
    return state, rows


def load_run(run_dir: str | Path) -> tuple[PIConfig, PIHparams, dict]:
    """Load a trained PI run for downstream use (e.g. a frozen PI in the PC model).

    Args:
        run_dir: folder with ``config.json`` and ``checkpoint.npz``.

    Returns:
        ``(cfg, hparams, params)``.
    """
    cfg, hparams, state, _ = load_run_full(run_dir)
    return cfg, hparams, state.params


class PISource(NamedTuple):
    """A frozen PI module: its params and hparams (array pytrees) and the place code
    it starts from."""

    params: Any
    hparams: Any
    start_code: jax.Array  # [n_p] place code of pos_1


def load_frozen_pi(run_dir: str | Path, origin: tuple[float, float] = (0.0, 0.0)):
    """Load a trained PI run on the host as a frozen module started at ``origin``.

    Args:
        run_dir: folder with ``config.json`` and ``checkpoint.npz``.
        origin: ``pos_1`` in PI arena coordinates (m).

    Returns:
        ``(PISource, pi_cfg, place_cfg)``.
    """
    pi_cfg, hparams, params = load_run(run_dir)
    centres = jnp.asarray(hparams.centres)
    place_cfg = pi_cfg.place_cell_config()
    start = jnp.asarray(origin, centres.dtype)  # [2]
    start_code = encode(start, centres, place_cfg)  # [n_p]
    return PISource(params, hparams, start_code), pi_cfg, place_cfg


def read_run_record(run_dir) -> dict:
    """``config.json`` of a PI run (a missing or corrupt file is a
    :class:`UserError`)."""
    return read_json(
        Path(run_dir) / "config.json", f"no config.json in PI run {run_dir}"
    )


def load_run_full(run_dir: str | Path):
    """``(PIConfig, PIHparams, TrainState, RunConfig)`` of a run directory."""
    run_dir = Path(run_dir)
    require(run_dir.is_dir(), f"run directory not found: {run_dir}")
    config_path = run_dir / "config.json"
    record = read_json(config_path, f"no config.json in {run_dir}")
    require(isinstance(record, dict), f"corrupt {config_path}: not a JSON object")
    run = run_config_from_record(record)
    hparams = hparams_from_record(record)
    template = jax.eval_shape(
        lambda: init_train_state(jax.random.key(0), run.model, hparams)
    )
    template = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), template)
    state, _ = load_checkpoint(run_dir / "checkpoint.npz", template)
    return run.model, hparams, state, run
