"""The pure training step of the PC model with an optional self-motion constraint
(paper Methods, "Training and evaluation of the cognitive map construction"; Supp.
Table 3).

``L_total = L_img + lambda L_geo`` (:mod:`mpjax.pc.losses`), averaged over the batch.
Only the PC parameters learn; the PI is frozen (its params enter the jitted step as
arguments under ``stop_gradient``).

Recipes (``RECIPES``):

* ``"simulation"``: SGD, Nesterov momentum, lr 0.1, weight decay 5e-6 (coupled, as
  ``torch.optim.SGD``), OneCycle lr (cosine; momentum cycled 0.95 -> 0.85 -> 0.95 as
  torch's ``OneCycleLR`` does by default), batch 16, 10-frame windows, 200 epochs.
* ``"real"``: Adam lr 1e-3 with OneCycle, 50 epochs (EDEN). The paper also initialises
  the encoder from ImageNet weights; none is available offline, so the encoder trains
  from scratch.

``init_train_state(key, setup, hparams) -> TrainState`` and
``train_step(state, batch, source, hparams) -> (state, metrics)``, with the static
:class:`Setup` closed over by :func:`make_train_step`; :func:`make_train_chunk` scans
the step over stacked batches. Sweepable values are the :class:`PCHparams` arrays. The
host loop (epochs, checkpoints, resume) is :mod:`mpjax.pc.train`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mpjax import motion, optim
from mpjax.errors import require
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import losses
from mpjax.pc import model as model_lib

RECIPES = ("simulation", "real")
OPTIMIZERS = ("sgd", "adam")
SCHEDULES = ("onecycle", "constant")
METRIC_NAMES = ("loss", "img", "geo", "head_error", "img_term", "geo_term")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that fixes a PC training run (static).

    Attributes:
        model: the PC architecture.
        constraint: the self-motion source.
        geo_loss: ``"kl"`` (primary), ``"mse"`` or ``"mse-grid"``.
        kl_direction: ``"forward"`` (``KL(p || p_hat)``, default) or ``"paper"``
            (``KL(p_hat || p)`` as written); see :mod:`mpjax.pc.losses`.
        geo_reduction: the place term of ``L_geo`` over the cells: ``"sum"`` (the
            KL itself) or ``"mean"`` (divided by ``n_p``); see :mod:`mpjax.pc.losses`.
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
    kl_direction: str = "forward"
    geo_reduction: str = "sum"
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
        require(
            self.geo_reduction in losses.GEO_REDUCTIONS,
            f"geo_reduction must be one of {losses.GEO_REDUCTIONS}, "
            f"got {self.geo_reduction!r}",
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


def cpu_config(base: TrainConfig | None = None) -> TrainConfig:
    """``base`` with the CPU reduced-size model (:func:`mpjax.pc.model.cpu_config`);
    the optimiser recipe and the epochs stay ``base``'s."""
    base = TrainConfig() if base is None else base
    model = model_lib.cpu_config(
        image_size=min(base.model.image_size, 32),
        n_place=min(base.model.n_place, 900),
        pos_hidden=min(base.model.pos_hidden, 128),
    )
    model = dataclasses.replace(model, seq_len=base.model.seq_len)
    return dataclasses.replace(base, model=model)


class PCHparams(NamedTuple):
    """Sweepable values (``[]`` float32 arrays; vmap over a leading axis to sweep)."""

    lambda_geo: Any
    learning_rate: Any
    weight_decay: Any
    grid_weight: Any


def hparams_from_config(cfg: TrainConfig) -> PCHparams:
    """The :class:`PCHparams` of ``cfg``'s scalar settings."""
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


# TrainConfig fields the compiled step never reads: the run's bookkeeping, its seed
# (the key is an input), and the values it takes from PCHparams
_RUN_ONLY = (
    "seed", "lambda_geo", "learning_rate", "weight_decay", "grid_weight", "recipe",
    "epochs", "max_steps", "batch_size", "window_stride", "val_fraction",
    "val_batches", "checkpoint_every", "log_every", "prefetch", "snapshot_epochs",
)  # fmt: skip


def program_setup(
    cfg: TrainConfig, total_steps: int, pi_cfg: Any = None, place_cfg: Any = None
) -> Setup:
    """The :class:`Setup` of the compiled step: ``cfg`` with the fields the step never
    reads (:data:`_RUN_ONLY` and ``constraint.pi_run``) at their defaults, so runs that
    differ only there (seeds, lambda, learning rate, PI run folders) share one
    compile. The values themselves travel in :class:`PCHparams` and the sources."""
    default = TrainConfig()
    kept = dataclasses.replace(
        cfg,
        constraint=dataclasses.replace(cfg.constraint, pi_run=None),
        **{name: getattr(default, name) for name in _RUN_ONLY},
    )
    return Setup(kept, total_steps, pi_cfg, place_cfg)


def make_optimizer(setup: Setup, hparams: PCHparams):
    """The optimizer of ``setup.cfg`` with ``hparams``' learning rate and decay."""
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
    base = dataclasses.replace(TrainConfig(), model=model_cfg, optimizer=optimizer)
    setup = Setup(base, 2)
    return jax.jit(lambda key, hparams: init_train_state(key, setup, hparams))


def init_train_state(key, setup: Setup, hparams: PCHparams) -> TrainState:
    """Fresh params, BatchNorm state, optimizer state and step 0."""
    params, model_state = model_lib.init(key, setup.cfg.model)
    opt_state = make_optimizer(setup, hparams).init(params)
    return TrainState(params, model_state, opt_state, jnp.zeros((), jnp.int32))


def place_centres(setup: Setup, source):
    """Place-cell centres ``[N, 2]`` of the constraint's code (None without one)."""
    kind = setup.cfg.constraint.kind
    if kind in constraint_lib.PI_CONSTRAINTS:
        return source.hparams.centres
    if kind == "oracle":
        return source.centres
    return None


def geo_targets(setup: Setup, source, batch: dict):
    """The self-motion source's :class:`~mpjax.pc.losses.GeoTarget` for a batch
    (``[B, T-1, ...]``), or None without a geometric constraint."""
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
    cfg = setup.cfg
    frames = batch["frames"].astype(jnp.float32) / 255.0  # [B, T, H, W, 3]
    velocity = batch["velocity"] if cfg.model.velocity_input else None
    out, new_state = model_lib.apply(
        params, model_state, frames, cfg.model, train, velocity
    )
    steps = frames.shape[1] - 1
    l_img = jax.vmap(losses.image_loss)(out.predicted, frames[:, 1:])  # [B]
    metrics = {"img": jnp.mean(l_img) / steps, "img_term": jnp.mean(l_img)}
    total = jnp.mean(l_img)
    target = geo_targets(setup, source, batch)
    if target is not None:
        scale = losses.place_scale(cfg.geo_reduction, cfg.model.n_place)
        l_geo = jax.vmap(
            lambda lg, hd, tg: losses.geo_loss(
                cfg.geo_loss, lg, hd, tg, hparams.grid_weight, cfg.kl_direction, scale
            )
        )(out.logits, out.hidden, target)
        total = total + hparams.lambda_geo * jnp.mean(l_geo)
        metrics["geo"] = jnp.mean(l_geo) / steps
        metrics["geo_term"] = hparams.lambda_geo * jnp.mean(l_geo)
        centres = place_centres(setup, source)
        decoded = motion.decode(out.logits, centres)
        wanted = motion.decode(target.log_prob, centres)
        metrics["head_error"] = jnp.mean(jnp.linalg.norm(decoded - wanted, axis=-1))
    else:
        metrics["geo"] = jnp.zeros(())
        metrics["geo_term"] = jnp.zeros(())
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
    step = make_train_step(setup, jit=False)

    def train_chunk(state: TrainState, batches, source, hparams: PCHparams):
        return jax.lax.scan(lambda st, b: step(st, b, source, hparams), state, batches)

    return jax.jit(train_chunk, donate_argnums=(0,))


@functools.lru_cache(maxsize=8)
def make_eval_step(setup: Setup):
    """Jitted ``eval_step(params, model_state, batch, source, hparams) -> metrics``
    (BatchNorm in evaluation mode)."""

    def eval_step(params, model_state, batch, source, hparams):
        _, (metrics, _, _) = batch_losses(
            params, model_state, batch, source, hparams, setup, False
        )
        return metrics

    return jax.jit(eval_step)
