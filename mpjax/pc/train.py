"""Training of the PC model with an optional self-motion constraint (paper Methods,
"Training and evaluation of the cognitive map construction"; Supp. Table 3).

``L_total = L_img + lambda L_geo`` (:mod:`mpjax.pc.losses`), averaged over the batch.
Only the PC parameters learn; the PI is frozen (its params enter the jitted step as
arguments under ``stop_gradient``).

Recipes (``RECIPES``):

* ``"simulation"``: SGD, Nesterov momentum, lr 0.1, weight decay 5e-6 (coupled, as
  ``torch.optim.SGD``), OneCycle lr (cosine; momentum cycled 0.95 -> 0.85 -> 0.95 as
  torch's ``OneCycleLR`` does by default), batch 16, 10-frame windows, 200 epochs.
* ``"real"``: Adam lr 1e-3 with OneCycle, 50 epochs (EDEN). The paper also initialises
  the encoder from ImageNet weights; we have none offline, so the encoder trains from
  scratch (documented deviation).

The step is pure: ``train_step(state, batch, source, hparams) -> (state, metrics)``,
with the static configuration closed over by :func:`make_train_step`. Sweepable values
are the :class:`PCHparams` arrays. The host loop streams windows from a dataset
directory, shows a progress bar, checkpoints atomically every ``checkpoint_every``
steps and at each epoch end, validates on held-out trajectories after every epoch and
resumes exactly (batches are a function of ``(seed, epoch, index)``).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mpjax import config as config_lib
from mpjax.errors import UserError, require
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import data as data_lib
from mpjax.pc import losses
from mpjax.pc import model as model_lib

RECIPES = ("simulation", "real")
OPTIMIZERS = ("sgd", "adam")
SCHEDULES = ("onecycle", "constant")
CHECKPOINT = "checkpoint.npz"
SNAPSHOTS = "snapshots"
METRIC_NAMES = ("loss", "img", "geo", "head_error")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that fixes a PC training run (static).

    Attributes:
        model: the PC architecture.
        constraint: the self-motion source.
        geo_loss: ``"kl"`` (primary), ``"mse"`` or ``"mse-grid"``.
        kl_direction: ``"paper"`` (``KL(p_hat || p)``) or ``"forward"``.
        lambda_geo: default ``lambda`` (a sweepable hparam; see :class:`PCHparams`).
        grid_weight: weight of the grid-alignment term of ``mse-grid``.
        recipe: ``"simulation"`` or ``"real"`` (sets the optimizer defaults via
            :func:`recipe_config`; recorded for the run's report).
        optimizer: ``"sgd"`` (Nesterov) or ``"adam"``.
        learning_rate: peak learning rate (OneCycle's ``max_lr``).
        momentum: SGD momentum when ``cycle_momentum`` is False.
        cycle_momentum: SGD momentum follows OneCycle's 0.95 -> 0.85 -> 0.95 cycle.
        weight_decay: L2 coefficient (coupled, as torch's SGD/Adam).
        schedule: ``"onecycle"`` or ``"constant"``.
        epochs: passes over the training windows.
        max_steps: stop after this many steps if > 0 (the schedule spans them).
        batch_size: windows per step.
        window_stride: frames between window starts (0: ``seq_len``, non-overlapping).
        val_fraction: held-out robots (or trailing fraction of a single trajectory).
        val_batches: validation batches per epoch (0: all).
        seed: initialisation and shuffling seed.
        checkpoint_every: steps between checkpoints (plus one at every epoch end).
        log_every: steps between progress-bar updates (one host sync each).
        prefetch: batches read ahead on the loader thread.
        snapshot_epochs: keep the parameters of the last this many epochs in
            ``RUN_DIR/snapshots/`` so that ``mpjax pc eval`` can average the metrics
            over the final epochs as the paper does (H, LCMC and next-image error over
            the final 10, position errors over the final 20); 0: none.
    """

    model: model_lib.PCConfig = model_lib.PCConfig()
    constraint: constraint_lib.ConstraintConfig = constraint_lib.ConstraintConfig()
    geo_loss: str = "kl"
    kl_direction: str = "paper"
    lambda_geo: float = 0.2
    grid_weight: float = 1.0
    recipe: str = "simulation"
    optimizer: str = "sgd"
    learning_rate: float = 0.1
    momentum: float = 0.9
    cycle_momentum: bool = True
    weight_decay: float = 5e-6
    schedule: str = "onecycle"
    epochs: int = 200
    max_steps: int = 0
    batch_size: int = 16
    window_stride: int = 0
    val_fraction: float = 0.1
    val_batches: int = 0
    seed: int = 0
    checkpoint_every: int = 1000
    log_every: int = 20
    prefetch: int = 4
    snapshot_epochs: int = 20

    def validate(self) -> None:
        """Raise :class:`~mpjax.errors.UserError` naming the first bad value."""
        self.model.validate()
        self.constraint.validate()
        require(
            self.geo_loss in losses.GEO_LOSSES,
            f"unknown geo loss {self.geo_loss!r} (choose from "
            f"{', '.join(losses.GEO_LOSSES)})",
        )
        require(
            self.kl_direction in losses.KL_DIRECTIONS,
            f"kl_direction must be one of {losses.KL_DIRECTIONS}, "
            f"got {self.kl_direction!r}",
        )
        require(self.lambda_geo >= 0, f"lambda must be >= 0, got {self.lambda_geo}")
        require(
            self.grid_weight >= 0, f"grid_weight must be >= 0, got {self.grid_weight}"
        )
        require(
            self.recipe in RECIPES,
            f"recipe must be one of {RECIPES}, got {self.recipe!r}",
        )
        require(
            self.optimizer in OPTIMIZERS,
            f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}",
        )
        require(
            self.schedule in SCHEDULES,
            f"schedule must be one of {SCHEDULES}, got {self.schedule!r}",
        )
        require(
            self.learning_rate > 0,
            f"learning_rate must be > 0, got {self.learning_rate}",
        )
        require(
            self.weight_decay >= 0,
            f"weight_decay must be >= 0, got {self.weight_decay}",
        )
        require(self.epochs >= 1, f"epochs must be >= 1, got {self.epochs}")
        require(self.max_steps >= 0, f"max_steps must be >= 0, got {self.max_steps}")
        require(self.batch_size >= 1, f"batch size must be >= 1, got {self.batch_size}")
        require(
            self.window_stride >= 0,
            f"window_stride must be >= 0, got {self.window_stride}",
        )
        require(
            0 <= self.val_fraction < 1,
            f"val_fraction must be in [0, 1), got {self.val_fraction}",
        )
        require(self.checkpoint_every >= 1, "checkpoint_every must be >= 1")
        require(self.log_every >= 1, "log_every must be >= 1")
        require(
            self.snapshot_epochs >= 0,
            f"snapshot_epochs must be >= 0, got {self.snapshot_epochs}",
        )

    @property
    def uses_geo(self) -> bool:
        return self.constraint.kind in constraint_lib.GEO_CONSTRAINTS


def recipe_config(recipe: str, base: TrainConfig | None = None) -> TrainConfig:
    """The paper's optimiser settings for ``recipe`` applied to ``base``."""
    base = TrainConfig() if base is None else base
    require(recipe in RECIPES, f"recipe must be one of {RECIPES}, got {recipe!r}")
    if recipe == "simulation":
        return dataclasses.replace(
            base,
            recipe=recipe,
            optimizer="sgd",
            learning_rate=0.1,
            weight_decay=5e-6,
            epochs=200,
            schedule="onecycle",
        )
    return dataclasses.replace(
        base,
        recipe=recipe,
        optimizer="adam",
        learning_rate=1e-3,
        weight_decay=0.0,
        epochs=50,
        schedule="onecycle",
    )


def smoke_config(base: TrainConfig | None = None) -> TrainConfig:
    """Tiny model, few steps: finishes in about a minute on CPU."""
    base = TrainConfig() if base is None else base
    model = model_lib.smoke_config(
        image_size=base.model.image_size if base.model.image_size <= 32 else 16,
        n_place=base.model.n_place if base.model.n_place <= 400 else 64,
        pos_hidden=base.model.pos_hidden if base.model.pos_hidden <= 64 else 32,
    )
    model = dataclasses.replace(model, seq_len=base.model.seq_len)
    return dataclasses.replace(
        base,
        model=model,
        epochs=min(base.epochs, 2),
        max_steps=base.max_steps or 30,
        checkpoint_every=10,
        log_every=5,
        val_batches=2,
        batch_size=min(base.batch_size, 8),
    )


class PCHparams(NamedTuple):
    """Sweepable values (``[]`` float32 arrays; vmap over a leading axis to sweep)."""

    lambda_geo: Any
    learning_rate: Any
    weight_decay: Any
    grid_weight: Any


def hparams_from_config(cfg: TrainConfig) -> PCHparams:
    import jax.numpy as jnp

    return PCHparams(
        jnp.float32(cfg.lambda_geo),
        jnp.float32(cfg.learning_rate),
        jnp.float32(cfg.weight_decay),
        jnp.float32(cfg.grid_weight),
    )


class TrainState(NamedTuple):
    """``params`` (trained), ``model_state`` (BatchNorm statistics), ``opt_state``,
    ``step`` (``[]`` int32, completed updates)."""

    params: Any
    model_state: Any
    opt_state: Any
    step: Any


@dataclasses.dataclass(frozen=True)
class Setup:
    """Static context of a run: config, total steps and the frozen PI's static parts."""

    cfg: TrainConfig
    total_steps: int
    pi_cfg: Any = None
    place_cfg: Any = None


def make_optimizer(setup: Setup, hparams: PCHparams):
    """The optimizer of ``setup.cfg`` with ``hparams``' learning rate and decay."""
    from mpjax import optim

    cfg = setup.cfg
    total = max(setup.total_steps, 2)
    if cfg.schedule == "onecycle":
        lr = optim.onecycle(hparams.learning_rate, total)
    else:
        lr = hparams.learning_rate
    if cfg.optimizer == "sgd":
        momentum = (
            optim.onecycle_momentum(total)
            if (cfg.cycle_momentum and cfg.schedule == "onecycle")
            else cfg.momentum
        )
        return optim.sgd(
            lr, momentum=momentum, nesterov=True, weight_decay=hparams.weight_decay
        )
    return optim.adam(lr, weight_decay=hparams.weight_decay)


@functools.lru_cache(maxsize=8)
def make_init(model_cfg: model_lib.PCConfig, optimizer: str):
    """Jitted ``init(key, hparams) -> TrainState``, compiled once per architecture and
    optimizer type (the optimizer state's structure depends on nothing else)."""
    import jax

    base = dataclasses.replace(TrainConfig(), model=model_cfg, optimizer=optimizer)
    setup = Setup(base, 2)
    return jax.jit(lambda key, hparams: init_train_state(key, setup, hparams))


def init_train_state(key, setup: Setup, hparams: PCHparams) -> TrainState:
    """Fresh params, BatchNorm state, optimizer state and step 0."""
    import jax.numpy as jnp

    params, model_state = model_lib.init(key, setup.cfg.model)
    opt_state = make_optimizer(setup, hparams).init(params)
    return TrainState(params, model_state, opt_state, jnp.zeros((), jnp.int32))


def _centres(setup: Setup, source):
    kind = setup.cfg.constraint.kind
    if kind in constraint_lib.PI_CONSTRAINTS:
        return source.hparams.centres
    if kind == "oracle":
        return source.centres
    return None


def geo_targets(setup: Setup, source, batch: dict):
    """The self-motion source's :class:`~mpjax.pc.losses.GeoTarget` for a batch
    (``[B, T-1, ...]``), or None without a geometric constraint."""
    import jax

    ccfg = setup.cfg.constraint
    if ccfg.kind in constraint_lib.PI_CONSTRAINTS:
        return jax.vmap(
            lambda v, t: constraint_lib.pi_target(source, setup.pi_cfg, ccfg, v, t)
        )(batch["velocity"], batch["time"])
    if ccfg.kind == "oracle":
        return jax.vmap(
            lambda p, h: constraint_lib.oracle_target(
                source, setup.place_cfg, ccfg, p, h
            )
        )(batch["position"], batch["heading"])
    return None


def batch_losses(
    params, model_state, batch, source, hparams, setup: Setup, train: bool
):
    """Loss terms of a batch.

    Returns:
        ``(total [], (metrics dict of [] arrays, new_model_state, outputs))``.
    """
    import jax
    import jax.numpy as jnp

    from mpjax import motion

    cfg = setup.cfg
    frames = batch["frames"].astype(jnp.float32) / 255.0  # [B, T, H, W, 3]
    velocity = batch["velocity"] if cfg.model.velocity_input else None
    out, new_state = model_lib.apply(
        params, model_state, frames, cfg.model, train, velocity
    )
    steps = frames.shape[1] - 1
    l_img = jax.vmap(losses.image_loss)(out.predicted, frames[:, 1:])  # [B]
    metrics = {"img": jnp.mean(l_img) / steps}
    total = jnp.mean(l_img)
    target = geo_targets(setup, source, batch)
    if target is not None:
        l_geo = jax.vmap(
            lambda lg, hd, tg: losses.geo_loss(
                cfg.geo_loss, lg, hd, tg, hparams.grid_weight, cfg.kl_direction
            )
        )(out.logits, out.hidden, target)
        total = total + hparams.lambda_geo * jnp.mean(l_geo)
        metrics["geo"] = jnp.mean(l_geo) / steps
        centres = _centres(setup, source)
        decoded = motion.decode(out.logits, centres)
        wanted = motion.decode(target.log_prob, centres)
        metrics["head_error"] = jnp.mean(jnp.linalg.norm(decoded - wanted, axis=-1))
    else:
        metrics["geo"] = jnp.zeros(())
        metrics["head_error"] = jnp.zeros(())
    metrics["loss"] = total
    return total, (metrics, new_state, out)


@functools.lru_cache(maxsize=8)
def make_train_step(setup: Setup, jit: bool = True):
    """``train_step(state, batch, source, hparams) -> (state, metrics)`` for ``setup``.

    ``batch`` holds ``frames`` uint8 ``[B, T, H, W, 3]``, ``velocity [B, T, 3]``,
    ``position [B, T, 2]``, ``heading [B, T]``, ``time [B, T]``; ``source`` is the
    constraint's array pytree (None, a ``PISource`` or an ``OracleSource``).
    """
    import jax

    from mpjax import optim

    def train_step(state: TrainState, batch, source, hparams: PCHparams):
        grad_fn = jax.grad(
            lambda p: batch_losses(
                p, state.model_state, batch, source, hparams, setup, True
            ),
            has_aux=True,
        )
        grads, (metrics, new_model_state, _) = grad_fn(state.params)
        optimizer = make_optimizer(setup, hparams)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optim.apply_updates(state.params, updates)
        metrics = {**metrics, "grad_norm": optim.global_norm(grads)}
        return TrainState(params, new_model_state, opt_state, state.step + 1), metrics

    return jax.jit(train_step, donate_argnums=(0,)) if jit else train_step


@functools.lru_cache(maxsize=8)
def make_train_chunk(setup: Setup):
    """Jitted ``train_chunk(state, batches, source, hparams) -> (state, metrics)``: a
    ``lax.scan`` of the train step over stacked batches (leading axis ``K``; metrics
    come back stacked ``[K]``). One dispatch per ``K`` steps; the state is donated."""
    import jax

    step = make_train_step(setup, jit=False)

    def train_chunk(state: TrainState, batches, source, hparams: PCHparams):
        return jax.lax.scan(lambda st, b: step(st, b, source, hparams), state, batches)

    return jax.jit(train_chunk, donate_argnums=(0,))


@functools.lru_cache(maxsize=8)
def make_eval_step(setup: Setup):
    """Jitted ``eval_step(params, model_state, batch, source, hparams) -> metrics``
    (BatchNorm in evaluation mode)."""
    import jax

    def eval_step(params, model_state, batch, source, hparams):
        _, (metrics, _, _) = batch_losses(
            params, model_state, batch, source, hparams, setup, False
        )
        return metrics

    return jax.jit(eval_step)


# --------------------------------------------------------------------------------------
# Host side: sources, run directories, the training loop
# --------------------------------------------------------------------------------------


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
    elif kind == "oracle":
        require(
            cfg.geo_loss != "mse-grid",
            "--geo-loss mse-grid needs a PI latent; the oracle has none",
        )
        ccfg = dataclasses.replace(
            cfg.constraint, n_place=cfg.model.n_place, n_latent=cfg.model.pos_hidden
        )
        cfg = dataclasses.replace(cfg, constraint=ccfg)
        source, place_cfg = constraint_lib.make_oracle_source(ccfg)
    return dataclasses.replace(cfg, model=model), source, pi_cfg, place_cfg


def _write_metrics_csv(path: Path, rows: list[dict]) -> None:
    from mpjax.io import atomic_write_text

    if not rows:
        return
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


def _read_metrics_csv(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open() as f:
        return [dict(r) for r in csv.DictReader(f)]


def load_run(run_dir: str | Path):
    """Load a finished (or interrupted) run.

    Returns:
        ``(cfg, state, record)``: the run's :class:`TrainConfig` (model adapted to its
        source), its :class:`TrainState` and the parsed ``config.json``.
    """
    import jax

    from mpjax.io import load_checkpoint

    run_dir = Path(run_dir)
    require(run_dir.is_dir(), f"run directory not found: {run_dir}")
    cfg_path = run_dir / "config.json"
    require(cfg_path.is_file(), f"not a PC run directory (no config.json): {run_dir}")
    try:
        record = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"corrupt {cfg_path}: {err}") from None
    cfg = config_lib.from_dict(TrainConfig, record["config"])
    setup = Setup(cfg, int(record["total_steps"]))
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
    from mpjax.io import load_checkpoint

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

    Returns:
        Summary dict: ``steps``, ``epochs_done``, the last epoch's metrics.
    """
    import jax
    from tqdm import tqdm

    from mpjax.io import atomic_write_json, load_checkpoint, save_checkpoint

    cfg.validate()
    out_dir = Path(out_dir)
    traj = data_lib.open_trajectories(data_dir)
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
    setup = Setup(cfg, total_steps, pi_cfg, place_cfg)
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
        sums = np.asarray(extra.get("epoch_sums", sums), np.float64)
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
        nonlocal pending
        for m in jax.device_get(pending):
            sums[: len(METRIC_NAMES)] += [float(m[k]) for k in METRIC_NAMES]
            sums[-1] += 1
        if pending:
            last = jax.device_get(pending[-1])
            bar.set_postfix(
                loss=f"{float(last['loss']):.4f}", img=f"{float(last['img']):.4f}"
            )
        pending = []

    while step < stop:
        epoch, start_batch = divmod(step, per_epoch)
        for batch in loader.epoch(epoch, start_batch):
            state, metrics = step_fn(state, batch, source, hparams)
            pending.append(metrics)
            step += 1
            bar.update(1)
            if step % cfg.log_every == 0:
                flush()
            end_of_epoch = step % per_epoch == 0
            if end_of_epoch or step == total_steps:
                flush()
                row = {"epoch": epoch + 1, "step": step}
                count = max(sums[-1], 1)
                row.update(
                    {f"train_{k}": sums[i] / count for i, k in enumerate(METRIC_NAMES)}
                )
                row.update(_validate(eval_fn, state, val_loader, source, hparams, cfg))
                row["wall_s"] = time.time() - t0
                rows.append(row)
                _write_metrics_csv(out_dir / "metrics.csv", rows)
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


def _validate(eval_fn, state, val_loader, source, hparams, cfg: TrainConfig) -> dict:
    import jax

    if val_loader is None:
        return {f"val_{k}": float("nan") for k in METRIC_NAMES}
    totals = {k: 0.0 for k in METRIC_NAMES}
    count = 0
    for b, batch in enumerate(val_loader.epoch(0)):
        if cfg.val_batches and b >= cfg.val_batches:
            break
        m = jax.device_get(
            eval_fn(state.params, state.model_state, batch, source, hparams)
        )
        n = int(batch["frames"].shape[0])
        for k in METRIC_NAMES:
            totals[k] += float(m[k]) * n
        count += n
    return {f"val_{k}": totals[k] / max(count, 1) for k in METRIC_NAMES}
