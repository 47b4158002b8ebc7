"""PI pretraining: loss, a pure per-config train step, scanned chunks, the host loop.

Loss (paper eq. loss_pi), averaged over the batch and the T predicted steps:

    L = CE(p_hat, p) + lambda_PI ||W_rec||_2^2,   CE = -sum_i p_i log softmax(D(g))_i

Logged: KL = CE - H(p) (>= 0, 0 for a perfect prediction), the decoded position error in
cm (top-k decoding of the prediction vs the true position) and the spike rate (fraction
of units with a non-zero output per step). Every training step samples its own
trajectories on device from ``fold_in(key, step)``, so a run is a pure function of
(seed, step) and ``--resume`` continues bit-for-bit.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import math
import time
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax import optim
from mpjax.config import from_dict, to_dict
from mpjax.errors import UserError, require
from mpjax.motion.place_cells import decode, encode
from mpjax.motion.trajectory import (
    Trajectory,
    TrajectoryConfig,
    sample_trajectories,
    validate_trajectory_config,
)
from mpjax.pi import fused, model
from mpjax.pi.choices import LOSS_REDUCTIONS
from mpjax.pi.loss import cross_entropy, recurrent_l2, target_entropy
from mpjax.pi.model import PIConfig, PIHparams


class TrainState(NamedTuple):
    """Everything that changes during training.

    Attributes:
        params: model parameters (see :func:`mpjax.pi.model.init`).
        opt_state: Adam state.
        step: ``[]`` int32, completed training steps.
    """

    params: dict
    opt_state: Any
    step: jax.Array


def make_optimizer(hparams: PIHparams) -> optim.Optimizer:
    """Adam with the hparams' learning rate (the L2 term lives in the loss)."""
    return optim.adam(hparams.learning_rate)


def init_train_state(key: jax.Array, cfg: PIConfig, hparams: PIHparams) -> TrainState:
    """Fresh parameters, Adam state and step 0."""
    params = model.init(key, cfg, hparams)
    return TrainState(
        params, make_optimizer(hparams).init(params), jnp.zeros((), jnp.int32)
    )


def batch_targets(hparams: PIHparams, cfg: PIConfig, position: jax.Array) -> jax.Array:
    """Place codes ``[..., n_p]`` of positions ``[..., 2]`` (padded cells exactly 0)."""
    return encode(
        position, hparams.centres, cfg.place_cell_config(), hparams.place_mask
    )


def decoded_error_cm(logits, position, hparams: PIHparams, cfg: PIConfig):
    """Mean Euclidean error (cm) of top-k decoding ``logits [..., n_p]`` vs
    ``position``."""
    decoded = decode(logits, hparams.centres, cfg.decode_k)
    return 100.0 * jnp.mean(jnp.linalg.norm(decoded - position, axis=-1))


def loss_fn(params, hparams: PIHparams, cfg: PIConfig, traj: Trajectory):
    """Training loss and auxiliary values (``ce``, ``l2``, ``spike_rate``,
    ``logits [B, T, n_p]``) for one batch.

    With ``cfg.gradient == "fused"`` the targets of steps 2..T+1 are never stored: the
    cross-entropy rebuilds them inside its kernels (:mod:`mpjax.pi.fused`); its
    ``cfg.loss_reduction`` must be resolved (:func:`mpjax.pi.model.resolve`).
    """
    start_code = batch_targets(hparams, cfg, traj.position[:, 0])  # [B, n_p]
    fast = cfg.gradient == "fused"
    position = traj.position[:, 1:]
    outputs = model.apply(
        params, hparams, cfg, traj.velocity, start_code, mask_logits=not fast
    )
    spikes, logits = outputs.spikes, outputs.logits
    if fast:  # the fused loss masks padded cells inside its own kernels
        ce = fused_cross_entropy(logits, position, hparams, cfg)
        logits = model.mask_padded_cells(logits, hparams)  # metrics only
    else:
        targets = batch_targets(hparams, cfg, position)
        ce = cross_entropy(logits, targets, hparams.place_mask)
    l2 = recurrent_l2(params, hparams)
    loss = ce + hparams.weight_decay * l2
    n_real = jnp.maximum(jnp.sum(hparams.hidden_mask), 1.0)
    active = jnp.sum((spikes > 0).astype(jnp.float32), axis=-1)
    spike_rate = jnp.mean(active) / n_real
    aux = dict(ce=ce, l2=l2, spike_rate=spike_rate, logits=logits)
    return loss, aux


def fused_cross_entropy(logits, position, hparams: PIHparams, cfg: PIConfig):
    """:func:`mpjax.pi.fused.place_cross_entropy` of ``logits [..., n_p]`` against
    the codes of ``position [..., 2]`` (the same leading axes), as the fused
    training loss calls it.

    Raises:
        ValueError: ``cfg.loss_reduction`` is still "auto" (not resolved on the host).
    """
    if cfg.loss_reduction == "auto":
        raise ValueError(
            "PIConfig.loss_reduction 'auto' reached traced code: resolve the config "
            "with mpjax.pi.model.resolve(cfg, backend) when the program is built"
        )
    return fused.place_cross_entropy(
        logits,
        position,
        hparams.centres,
        hparams.place_mask,
        cfg.place_cell_config(),
        cfg.loss_reduction,
    )


def kl_and_error(aux, hparams: PIHparams, cfg: PIConfig, traj: Trajectory) -> dict:
    """KL (CE minus the targets' entropy) and decoded error (cm) from
    :func:`loss_fn`'s aux."""
    position = traj.position[:, 1:]
    targets = batch_targets(hparams, cfg, position)
    return dict(
        kl=aux["ce"] - target_entropy(targets, hparams.place_mask),
        error_cm=decoded_error_cm(aux["logits"], position, hparams, cfg),
    )


def update_on_batch(state: TrainState, hparams: PIHparams, cfg: PIConfig, traj):
    """One Adam step on the given batch: ``(new_state, loss, aux)`` (``aux`` as
    :func:`loss_fn`'s). Shared by :func:`train_chunk` and the sweeps, which sample
    batches once for all configurations that share a seed."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, hparams, cfg, traj
    )
    updates, opt_state = make_optimizer(hparams).update(
        grads, state.opt_state, state.params
    )
    params = optim.apply_updates(state.params, updates)
    return TrainState(params, opt_state, state.step + 1), loss, aux


def batch_metrics(params, hparams: PIHparams, cfg: PIConfig, traj: Trajectory) -> dict:
    """Loss terms, KL, decoded error (cm) and spike rate of ``params`` on a batch."""
    loss, aux = loss_fn(params, hparams, cfg, traj)
    return dict(
        loss=loss,
        ce=aux["ce"],
        l2=aux["l2"],
        spike_rate=aux["spike_rate"],
        **kl_and_error(aux, hparams, cfg, traj),
    )


SAMPLE_BLOCK = 50  # training steps whose batches are drawn by one sampler call


def scan_steps(update, state, sample, n_steps: int, step_of, block=SAMPLE_BLOCK):
    """``n_steps`` updates as scans, the batches of ``block`` consecutive steps drawn
    by ONE vmapped sampler call.

    The trajectory sampler is a sequential loop over the T time steps of tiny
    ``[B, 2]`` operations; called once per training step, each of its T iterations
    costs a GPU kernel launch or more per step. Sampling ``block`` steps' batches at
    once pays that loop once per block, on ``block`` times wider arrays. The batches
    are the same as sampling each step alone (step ``s`` still uses its own key).

    Args:
        update: ``(state, batch) -> (state, loss)``, one training step.
        state: the training state (a pytree).
        sample: ``step -> batch`` for a traced int32 global step.
        n_steps: number of updates (static).
        step_of: ``state -> []`` the global step of the next update.
        block: steps per sampler call (static; at most ``n_steps``).

    Returns:
        ``(state, losses [n_steps, ...])``.
    """
    block = max(1, min(block, n_steps))

    def run_block(state, length):
        first = step_of(state)
        batches = jax.vmap(sample)(first + jnp.arange(length, dtype=first.dtype))
        return jax.lax.scan(update, state, batches)

    n_blocks, tail = divmod(n_steps, block)
    state, losses = jax.lax.scan(
        lambda st, _: run_block(st, block), state, None, length=n_blocks
    )
    losses = losses.reshape((n_blocks * block,) + losses.shape[2:])
    if tail:
        state, tail_losses = run_block(state, tail)
        losses = jnp.concatenate([losses, tail_losses])
    return state, losses


def train_chunk(
    state: TrainState,
    key: jax.Array,
    hparams: PIHparams,
    cfg: PIConfig,
    traj_cfg: TrajectoryConfig,
    batch_size: int,
    n_steps: int,
):
    """``n_steps`` training steps as one ``lax.scan`` (jit with
    :func:`make_train_chunk`).

    Step ``s`` (global count) trains on the batch sampled from ``fold_in(key, s)``
    (drawn in blocks, :func:`scan_steps`). After the scan, the full metrics are
    computed once (forward only) for the updated parameters on the chunk's last
    training batch, so the top-k decoding is not paid every step. ``cfg`` is
    resolved (:func:`mpjax.pi.model.resolve`) for ``traj_cfg``'s arena.

    Returns:
        ``(state, metrics)``: :func:`batch_metrics` after the chunk, plus ``loss_mean``
        (mean training loss over the chunk's steps).
    """

    def sample(step):
        return sample_trajectories(jax.random.fold_in(key, step), traj_cfg, batch_size)

    def update(carry, traj):
        carry, loss, _ = update_on_batch(carry, hparams, cfg, traj)
        return carry, loss

    state, losses = scan_steps(update, state, sample, n_steps, lambda s: s.step)
    metrics = batch_metrics(state.params, hparams, cfg, sample(state.step - 1))
    metrics["loss_mean"] = jnp.mean(losses)
    return state, metrics


@functools.lru_cache(maxsize=32)
def make_train_chunk(
    cfg: PIConfig, traj_cfg: TrajectoryConfig, batch_size: int, n_steps: int
):
    """Jitted :func:`train_chunk` with the state donated: ``(state, key, hparams) ->
    ...``.

    Cached per (configs, batch size, chunk length), so runs in one process share the
    compiled program. ``cfg`` is resolved here, on the host, for the default backend
    and ``traj_cfg``'s arena.
    """
    cfg = model.resolve(cfg, jax.default_backend(), traj_cfg.arena_size)
    return jax.jit(
        partial(
            train_chunk,
            cfg=cfg,
            traj_cfg=traj_cfg,
            batch_size=batch_size,
            n_steps=n_steps,
        ),
        donate_argnums=(0,),
    )


# ----------------------------------------------------------------------------- host
# side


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


def _write_metrics(path: Path, rows: list[dict]) -> None:
    from mpjax.io import atomic_write_text

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=METRIC_COLUMNS)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row[k] for k in METRIC_COLUMNS})
    atomic_write_text(path, buffer.getvalue())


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
    from tqdm import tqdm

    from mpjax.io import atomic_write_json, load_checkpoint, save_checkpoint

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
            try:
                old = json.loads(config_path.read_text())
            except json.JSONDecodeError as err:
                raise UserError(f"corrupt {config_path}: {err}") from None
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
                _write_metrics(out / "metrics.csv", rows)
    finally:
        bar.close()
    if not rows or n_chunks == 0:
        _write_metrics(out / "metrics.csv", rows)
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


def load_run_full(run_dir: str | Path):
    """``(PIConfig, PIHparams, TrainState, RunConfig)`` of a run directory."""
    from mpjax.io import load_checkpoint

    run_dir = Path(run_dir)
    require(run_dir.is_dir(), f"run directory not found: {run_dir}")
    config_path = run_dir / "config.json"
    require(config_path.is_file(), f"no config.json in {run_dir}")
    try:
        record = json.loads(config_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"corrupt {config_path}: {err}") from None
    require(isinstance(record, dict), f"corrupt {config_path}: not a JSON object")
    run = run_config_from_record(record)
    hparams = hparams_from_record(record)
    template = jax.eval_shape(
        lambda: init_train_state(jax.random.key(0), run.model, hparams)
    )
    template = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), template)
    state, _ = load_checkpoint(run_dir / "checkpoint.npz", template)
    return run.model, hparams, state, run
