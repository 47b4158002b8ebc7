"""The host loop of PC training: run directories, epochs, checkpoints and resume.

:func:`train` streams windows from a dataset directory into the jitted step of
:mod:`mpjax.pc.step`, shows a progress bar, checkpoints atomically every
``checkpoint_every`` steps and at each epoch end, validates on held-out trajectories
after every epoch and resumes exactly (batches are a function of
``(seed, epoch, index)``). A run directory holds ``config.json``, ``checkpoint.npz``,
``metrics.csv`` and ``snapshots/epoch_*.npz`` (the final epochs' parameters).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm import tqdm

from mpjax import config as config_lib
from mpjax.errors import require
from mpjax.io import (
    atomic_write_csv,
    atomic_write_json,
    load_checkpoint,
    read_json,
    save_checkpoint,
)
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import data as data_lib
from mpjax.pc import pixels
from mpjax.pc.config import TrainConfig
from mpjax.pc.step import (
    METRIC_NAMES,
    TrainState,
    hparams_from_config,
    init_train_state,
    make_eval_step,
    make_init,
    make_train_gathered,
    make_train_step,
    program_setup,
)

CHECKPOINT = "checkpoint.npz"
SNAPSHOTS = "snapshots"
# train steps per device call on an accelerator (benchmarks/RESULTS.md: the 10-step
# scan is 1.3x one step per call on an H100)
GPU_STEPS = 10


def is_finished(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` holds a checkpoint of a run that reached its last step."""
    run_dir = Path(run_dir)
    config, metrics = run_dir / "config.json", run_dir / "metrics.csv"
    if not ((run_dir / CHECKPOINT).is_file() and config.is_file()):
        return False
    rows = _read_metrics_csv(metrics)
    if not rows:
        return False
    try:
        total = int(json.loads(config.read_text())["total_steps"])
    except (json.JSONDecodeError, KeyError, ValueError):
        return False
    return int(rows[-1]["step"]) >= total


def not_started() -> dict:
    """The training status of a run or group that has not started."""
    return {
        "step": 0,
        "total_steps": None,
        "epochs_done": 0.0,
        "epochs": None,
        "done": False,
    }


def run_status(run_dir: str | Path) -> dict:
    """``{"step", "total_steps", "epochs_done", "epochs", "done"}`` of the run in
    ``run_dir`` at its last finished epoch (zeros and None before it starts)."""
    run_dir = Path(run_dir)
    try:
        record = json.loads((run_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        record = None
    if record is None:
        return not_started()
    rows = _read_metrics_csv(run_dir / "metrics.csv")
    step = int(float(rows[-1]["step"])) if rows else 0
    total, per_epoch = int(record["total_steps"]), int(record["batches_per_epoch"])
    return {
        "step": step,
        "total_steps": total,
        "epochs_done": step / per_epoch,
        "epochs": -(-total // per_epoch),
        "done": step >= total,
    }


def prepare_source(cfg: TrainConfig):
    """Load/build the constraint's source and adapt the model to it.

    Returns:
        ``(cfg, source, pi_cfg, place_cfg)``: ``cfg`` with ``model.n_place`` set to the
        PI's place-cell count (and ``model.pos_hidden`` to its latent width for
        ``mse-grid``) and ``model.velocity_input`` set for the ``velocity`` constraint.
    """
    kind = cfg.constraint.kind
    model = dataclasses.replace(cfg.model, velocity_input=(kind == "velocity"))
    source = pi_cfg = place_cfg = None
    if kind in constraint_lib.PI_CONSTRAINTS:
        source, pi_cfg, place_cfg = constraint_lib.load_pi_source(cfg.constraint)
        n_place = int(source.start_code.shape[-1])
        n_latent = int(pi_cfg.n_hidden)
        model = dataclasses.replace(model, n_place=n_place)
        if cfg.geo_loss == "mse-grid":
            model = dataclasses.replace(model, pos_hidden=n_latent)
        cfg = dataclasses.replace(
            cfg,
            constraint=dataclasses.replace(
                cfg.constraint, n_place=n_place, n_latent=n_latent
            ),
        )
    elif kind in constraint_lib.ORACLES:
        require(
            cfg.geo_loss != "mse-grid",
            "--geo-loss mse-grid needs a PI latent; the oracle has none",
        )
        require(
            kind == "oracle" or len(cfg.constraint.bounds) == 4,
            "--constraint oracle-absolute needs the scene's bounds (training reads "
            "them from the dataset's meta.json)",
        )
        ccfg = dataclasses.replace(
            cfg.constraint, n_place=cfg.model.n_place, n_latent=cfg.model.pos_hidden
        )
        cfg = dataclasses.replace(cfg, constraint=ccfg)
        source, place_cfg = constraint_lib.make_oracle_source(ccfg)
    return dataclasses.replace(cfg, model=model), source, pi_cfg, place_cfg


def _read_metrics_csv(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open() as f:
        return [dict(r) for r in csv.DictReader(f)]


# ResNetConfig fields of older records that name implementation choices no longer
# offered (all computed the same model): dropped when a record is read
RETIRED_ENCODER_KEYS = ("conv", "conv_transpose_method", "bn_statistics")


def config_from_record(config: dict) -> TrainConfig:
    """The :class:`TrainConfig` of a ``config.json``'s ``config`` part, retired keys
    dropped, so a run made by an older mpjax still loads; a model recorded before
    pixel standardisation trained on ``[0, 1]`` pixels (``pixels="unit"``)."""
    model = config.get("model")
    if isinstance(model, dict) and isinstance(model.get("encoder"), dict):
        encoder = model["encoder"]
        encoder = {k: v for k, v in encoder.items() if k not in RETIRED_ENCODER_KEYS}
        model = {**model, "encoder": encoder}
    if isinstance(model, dict):
        config = {**config, "model": {"pixels": "unit", **model}}
    return config_lib.from_dict(TrainConfig, config)


@functools.lru_cache(maxsize=16)
def _dataset_stats(data_dir: str, val_fraction: float) -> tuple[tuple, tuple]:
    return pixels.dataset_stats(data_lib.open_trajectories(data_dir), val_fraction)


def dataset_pixel_stats(data_dir, val_fraction: float) -> tuple[tuple, tuple]:
    """``(mean, std)`` per channel (0-255) of ``data_dir``'s training split
    (:func:`mpjax.pc.pixels.dataset_stats`), measured once per dataset and split in a
    process."""
    return _dataset_stats(str(Path(data_dir).resolve()), val_fraction)


def with_scene_bounds(cfg: TrainConfig, meta: dict) -> TrainConfig:
    """``cfg`` with the scene's ``bounds`` (the dataset meta's ``scene.bounds``) when
    its constraint is the absolute-position oracle and has none yet."""
    ccfg = cfg.constraint
    if ccfg.kind != "oracle-absolute" or ccfg.bounds:
        return cfg
    bounds = (meta.get("scene") or {}).get("bounds")
    require(
        bounds is not None and len(bounds) == 4,
        "--constraint oracle-absolute: the dataset's meta.json has no scene bounds",
    )
    bounds = tuple(float(b) for b in bounds)
    return dataclasses.replace(cfg, constraint=dataclasses.replace(ccfg, bounds=bounds))


def with_pixel_stats(cfg: TrainConfig, data_dir) -> TrainConfig:
    """``cfg`` with the training split's per-channel pixel statistics
    (:func:`mpjax.pc.pixels.dataset_stats`) when its model standardises pixels and
    has none yet; measured once per dataset and split in a process."""
    model = cfg.model
    if model.pixels != "standardised" or model.pixel_mean:
        return cfg
    mean, std = dataset_pixel_stats(data_dir, cfg.val_fraction)
    return dataclasses.replace(
        cfg, model=dataclasses.replace(model, pixel_mean=mean, pixel_std=std)
    )


def load_run(run_dir: str | Path):
    """Load a finished (or interrupted) run.

    Returns:
        ``(cfg, state, record)``: the run's :class:`TrainConfig` (model adapted to its
        source), its :class:`TrainState` and the parsed ``config.json``.
    """

    run_dir = Path(run_dir)
    require(run_dir.is_dir(), f"run directory not found: {run_dir}")
    record = read_json(
        run_dir / "config.json", f"not a PC run directory (no config.json): {run_dir}"
    )
    cfg = config_from_record(record["config"])
    setup = program_setup(cfg, int(record["total_steps"]))
    template = jax.eval_shape(
        lambda k: init_train_state(k, setup, hparams_from_config(cfg)),
        jax.random.key(0),
    )
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    state, _ = load_checkpoint(run_dir / CHECKPOINT, template)
    return cfg, state, record


def load_snapshots(
    run_dir: str | Path, state: TrainState, last: int
) -> list[tuple[int, Any]]:
    """``[(epoch, state)]`` for the ``last`` (> 0) newest snapshots of ``run_dir``
    (oldest first): ``state`` with the snapshot's ``params`` and ``model_state``."""
    folder = Path(run_dir) / SNAPSHOTS
    if not folder.is_dir():
        return []
    template = {"params": state.params, "model_state": state.model_state}
    out = []
    for path in sorted(folder.glob("epoch_*.npz"))[-last:]:
        tree, _ = load_checkpoint(path, template)
        epoch = int(path.stem.split("_")[1])
        out.append((epoch, state._replace(**tree)))
    return out


def train(
    cfg: TrainConfig,
    data_dir: str | Path,
    out_dir: str | Path,
    *,
    resume: bool = True,
    progress: bool = True,
    stop_after: int | None = None,
    deadline: float | None = None,
    steps_per_call: int | None = None,
) -> dict:
    """Train (or resume) a PC model and write its run directory.

    Args:
        cfg: the run's configuration (validated here, before JAX sees it).
        data_dir: an ``mpjax data generate`` dataset directory.
        out_dir: run directory (``config.json``, ``checkpoint.npz``, ``metrics.csv``).
        resume: continue from ``out_dir/checkpoint.npz`` when it exists.
        progress: show a tqdm bar.
        stop_after: stop (with a checkpoint) once this many total steps are done, as if
            interrupted; the schedule still spans the full run.
        deadline: stop (with a checkpoint) after the first call of steps that ends
            past this ``time.time()``; a later call resumes.
        steps_per_call: train steps per device call. Above 1, the dataset is put on
            the device (where it takes at most half its memory) and each call gathers
            and trains that many batches of windows in a ``lax.scan``: the same steps
            as one per call, to float32 rounding. ``None``: :data:`GPU_STEPS` on an
            accelerator, 1 on a CPU (where XLA runs convolutions in a loop body on a
            slow path; host batches, one step per call).

    Returns:
        Summary dict: ``steps``, ``epochs_done``, the last epoch's metrics.
    """

    cfg.validate()
    out_dir = Path(out_dir)
    traj = data_lib.open_trajectories(data_dir)
    cfg = with_pixel_stats(with_scene_bounds(cfg, traj.meta), data_dir)
    length = cfg.model.seq_len
    require(
        traj.resolution == (cfg.model.image_size, cfg.model.image_size),
        f"dataset frames are {traj.resolution[0]}x{traj.resolution[1]} but the model "
        f"expects image_size={cfg.model.image_size}",
    )
    stride = cfg.window_stride or length
    train_windows = data_lib.split_windows(
        traj, length, "train", cfg.val_fraction, stride
    )
    val_windows = data_lib.split_windows(traj, length, "val", cfg.val_fraction, length)
    cfg, source, pi_cfg, place_cfg = prepare_source(cfg)

    def to_device(batch):
        return jax.device_put(batch)

    loader = data_lib.Loader(
        traj,
        train_windows,
        length,
        cfg.batch_size,
        seed=cfg.seed,
        prefetch=cfg.prefetch,
    )
    loader.transform = to_device
    per_epoch = loader.batches_per_epoch
    total_steps = cfg.max_steps if cfg.max_steps > 0 else cfg.epochs * per_epoch
    total_steps = min(total_steps, cfg.epochs * per_epoch)
    setup = program_setup(cfg, total_steps, pi_cfg, place_cfg)
    hparams = hparams_from_config(cfg)
    val_loader = None
    if val_windows.robot.size > 0:
        val_loader = data_lib.Loader(
            traj,
            val_windows,
            length,
            min(cfg.batch_size, val_windows.robot.size),
            seed=cfg.seed,
            shuffle=False,
            prefetch=cfg.prefetch,
        )
        val_loader.transform = to_device

    # RBG keys: the jitted init compiles ~2x faster than with threefry on CPU.
    key = jax.random.key(cfg.seed, impl="rbg")
    state = make_init(cfg.model, cfg.optimizer)(key, hparams)
    sums = np.zeros(len(METRIC_NAMES) + 1, np.float64)  # running epoch sums + count
    ckpt = out_dir / CHECKPOINT
    rows = []
    if resume and ckpt.is_file():
        state, extra = load_checkpoint(ckpt, state)
        saved = np.asarray(extra.get("epoch_sums", sums), np.float64)
        if saved.shape == sums.shape:  # older runs summed fewer metrics
            sums = saved
        rows = _read_metrics_csv(out_dir / "metrics.csv")
    record = {
        "config": config_lib.to_dict(cfg),
        "total_steps": total_steps,
        "batches_per_epoch": per_epoch,
        "data": str(Path(data_dir).resolve()),
        "dataset_meta": traj.meta,
        "train_windows": int(train_windows.robot.size),
        "val_windows": int(val_windows.robot.size),
        "pi": None
        if pi_cfg is None
        else config_lib.to_dict(pi_cfg)
        if dataclasses.is_dataclass(pi_cfg)
        else str(pi_cfg),
    }
    atomic_write_json(out_dir / "config.json", record)

    step_fn = make_train_step(setup)
    eval_fn = make_eval_step(setup)
    per_call = steps_per_call or (1 if jax.default_backend() == "cpu" else GPU_STEPS)
    step = int(state.step)
    stop = total_steps if stop_after is None else min(stop_after, total_steps)
    bar = tqdm(
        total=total_steps,
        initial=step,
        disable=not progress,
        desc="pc train",
        dynamic_ncols=True,
    )
    pending = []
    t0 = time.time()

    def save():
        save_checkpoint(ckpt, state, epoch_sums=sums)

    def flush():
        """Adds the pending metrics (each ``[steps]`` of one call) to the sums."""
        nonlocal pending
        for m in jax.device_get(pending):
            sums[: len(METRIC_NAMES)] += [float(np.sum(m[k])) for k in METRIC_NAMES]
            sums[-1] += len(m["loss"])
        if pending:
            last = jax.device_get(pending[-1])
            bar.set_postfix(
                loss=f"{float(last['loss'][-1]):.4f}",
                img=f"{float(last['img'][-1]):.4f}",
            )
        pending = []

    def boundaries():
        """After a group of steps: the epoch's row, checkpoints, the deadline."""
        nonlocal stop
        if step // cfg.log_every != (step - done) // cfg.log_every:
            flush()
        end_of_epoch = step % per_epoch == 0
        if end_of_epoch or step == total_steps:
            flush()
            epoch = (step - 1) // per_epoch
            row = {"epoch": epoch + 1, "step": step}
            count = max(sums[-1], 1)
            row.update(
                {f"train_{k}": sums[i] / count for i, k in enumerate(METRIC_NAMES)}
            )
            img_term = row["train_img_term"]
            row["geo_img_ratio"] = (
                row["train_geo_term"] / img_term if img_term > 0 else float("nan")
            )
            row.update(_validate(eval_fn, state, val_loader, source, hparams, cfg))
            row["wall_s"] = time.time() - t0
            rows.append(row)
            atomic_write_csv(out_dir / "metrics.csv", list(rows[0]), rows)
            sums[:] = 0
            total_epochs = -(-total_steps // per_epoch)
            if epoch + 1 > total_epochs - cfg.snapshot_epochs:
                save_checkpoint(
                    out_dir / SNAPSHOTS / f"epoch_{epoch + 1:04d}.npz",
                    {"params": state.params, "model_state": state.model_state},
                )
            save()
        elif step % cfg.checkpoint_every == 0 or step == stop:
            flush()
            save()
        if step < stop and deadline is not None and time.time() >= deadline:
            stop = step

    def group_size():
        """Steps of the next call: ``steps_per_call`` where no epoch end, checkpoint
        or stop falls inside, else 1 (two compiled programs in all)."""
        room = min(
            per_epoch - step % per_epoch,
            cfg.checkpoint_every - step % cfg.checkpoint_every,
            stop - step,
        )
        return per_call if room >= per_call else 1

    if per_call > 1 and step < stop and _fits_on_device(traj):
        data = data_lib.device_trajectories(traj)
        gathered = make_train_gathered(setup, length)
        batches = loader.slices

        def run(state, group):
            robot, start = zip(
                *(data_lib.window_indices(train_windows, idx) for idx in group),
                strict=True,
            )
            robot, start = np.stack(robot), np.stack(start)
            return gathered(state, data, robot, start, source, hparams)

    else:
        per_call, batches = 1, loader.epoch

        def run(state, group):
            state, metrics = step_fn(state, group[0], source, hparams)
            return state, jax.tree.map(lambda m: m[None], metrics)

    group, done = [], 0
    while step < stop:
        epoch, start_batch = divmod(step, per_epoch)
        for batch in batches(epoch, start_batch):
            group.append(batch)
            if len(group) < group_size():
                continue
            state, metrics = run(state, group)
            pending.append(metrics)
            done, group = len(group), []
            step += done
            bar.update(done)
            boundaries()
            if step >= stop:
                break
    flush()
    bar.close()
    save()
    return {
        "steps": step,
        "total_steps": total_steps,
        "epochs_done": len(rows),
        "last": rows[-1] if rows else {},
    }


def _fits_on_device(traj, share: float = 0.5) -> bool:
    """Whether the whole dataset takes at most ``share`` of the default device's
    memory (unknown memory: yes)."""
    first = np.zeros(1, np.int64)
    frame = data_lib.read_batch(traj, data_lib.Windows(first, first), first, 1)
    nbytes = traj.n_robots * traj.n_steps * sum(v.nbytes for v in frame.values())
    stats = jax.devices()[0].memory_stats() or {}
    limit = stats.get("bytes_limit")
    return limit is None or nbytes <= share * limit


def _validate(eval_fn, state, val_loader, source, hparams, cfg: TrainConfig) -> dict:
    if val_loader is None:
        return {f"val_{k}": float("nan") for k in METRIC_NAMES}
    totals = {k: 0.0 for k in METRIC_NAMES}
    count, outs = 0, []
    for b, batch in enumerate(val_loader.epoch(0)):
        if cfg.val_batches and b >= cfg.val_batches:
            break
        m = eval_fn(state.params, state.model_state, batch, source, hparams)
        outs.append((int(batch["frames"].shape[0]), m))  # one host sync at the end
    for n, m in jax.device_get(outs):
        for k in METRIC_NAMES:
            totals[k] += float(m[k]) * n
        count += n
    return {f"val_{k}": totals[k] / max(count, 1) for k in METRIC_NAMES}
