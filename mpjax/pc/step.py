"""The pure training step of the PC model with an optional self-motion constraint
(paper Methods, "Training and evaluation of the cognitive map construction"; Supp.
Table 3).

``L_total = L_img + lambda L_geo`` (:mod:`mpjax.pc.losses`), averaged over the batch.
Only the PC parameters learn; the PI is frozen (its params enter the jitted step as
arguments under ``stop_gradient``).

The run's static settings and the paper's recipes are :mod:`mpjax.pc.config`.

``init_train_state(key, setup, hparams) -> TrainState`` and
``train_step(state, batch, source, hparams) -> (state, metrics)``, with the static
:class:`Setup` closed over by :func:`make_train_step`; :func:`make_train_gathered`
scans the step over batches it gathers from trajectories held on the device.
Sweepable values are the :class:`PCHparams` arrays. The host loop (epochs,
checkpoints, resume) is :mod:`mpjax.pc.train`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mpjax import motion, optim
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import data as data_lib
from mpjax.pc import losses
from mpjax.pc import model as model_lib
from mpjax.pc.config import TrainConfig

METRIC_NAMES = ("loss", "img", "geo", "head_error", "img_term", "geo_term")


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
    if kind in constraint_lib.ORACLES:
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
    if ccfg.kind == "oracle-absolute":
        return jax.vmap(
            lambda p: constraint_lib.absolute_target(source, setup.place_cfg, ccfg, p)
        )(batch["position"])
    return None


def head_errors(setup: Setup, source, logits, target) -> jax.Array:
    """``[B, T-1]`` distance (PI arena units) between the positions decoded from the
    position head's ``logits`` and from the target code (top-3 place-cell decoding,
    :func:`mpjax.motion.decode`)."""
    centres = place_centres(setup, source)
    decoded = motion.decode(logits, centres)
    wanted = motion.decode(target.log_prob, centres)
    return jnp.linalg.norm(decoded - wanted, axis=-1)


def batch_losses(
    params, model_state, batch, source, hparams, setup: Setup, train: bool
):
    """Loss terms of a batch.

    Returns:
        ``(total [], (metrics dict of [] arrays, new_model_state, outputs))``.
    """
    cfg = setup.cfg
    frames = model_lib.input_frames(batch["frames"], cfg.model)  # [B, T, H, W, 3]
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
        metrics["head_error"] = jnp.mean(head_errors(setup, source, out.logits, target))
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
def make_train_gathered(setup: Setup, length: int):
    """Jitted ``train(state, data, robot, start, source, hparams) -> (state,
    metrics)``: the train steps of windows ``(robot [K, B], start [K, B])`` gathered
    from device-resident trajectories (:func:`mpjax.pc.data.device_trajectories`)
    inside the program, as a ``lax.scan`` (metrics stacked ``[K]``). The host sends
    only indices; the state is donated."""
    step = make_train_step(setup, jit=False)

    def train(state: TrainState, data, robot, start, source, hparams: PCHparams):
        def body(st, rs):
            batch = data_lib.gather_windows(data, rs[0], rs[1], length)
            return step(st, batch, source, hparams)

        return jax.lax.scan(body, state, (robot, start))

    return jax.jit(train, donate_argnums=(0,))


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
