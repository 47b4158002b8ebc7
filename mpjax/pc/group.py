"""Many PC models as one compiled program: ``jit(vmap(train_chunk))`` over a model axis.

Models that share a dataset and a static architecture (a :class:`GroupSetup`) differ
only in data, so they train together:

* **Choices are data.** :class:`ModelHparams` holds, per model, ``lambda``, the
  optimizer's learning rate and decay, and 0/1 weights that pick the constraint's
  source (frozen PI or oracle) and the ``L_geo`` formulation (KL, place MSE, grid
  alignment). ``L_geo = kl KL + mse MSE_place + grid_weight MSE_grid``, the place term
  times ``place_scale`` (1: sum over place cells; ``1 / n_p``: mean), so a model with
  weight 1 on one term computes exactly what :mod:`mpjax.pc.step` computes for it; a
  model without a geometric constraint has ``lambda = 0``.
* **The constraint's targets are an input**: the stacked sources (one frozen PI per
  model, rate or brain, as in :class:`mpjax.pc.constraint.PISource`; oracle centres)
  enter the program as arrays.
* **Own params, optimizer state and batch order.** The carry is a stacked
  :class:`mpjax.pc.step.TrainState`; each model's batches are the windows its own seed
  draws (the index order of :class:`mpjax.pc.data.Loader`), gathered on the device from
  the dataset held there (:class:`WindowData`).
* **One compile, sharded.** Every chunk has the same length; :data:`TRACE_COUNTS`
  counts traces (a test checks compile-once). The model axis is split over a 1-D mesh
  of the visible devices, padded with copies of the last model that are discarded;
  each device runs its own models (``shard_map``, the dataset replicated), so no
  model's arithmetic is partitioned across devices.

``make_group_chunk(gsetup, mesh) -> chunk(states, robots, starts, data, sources,
hparams) -> (states, metrics)``, with ``robots, starts [N, K, B]`` and metrics
``[N, K]``. The host loop (budget, checkpoints, run directories) is
:mod:`mpjax.pc.group_train`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from mpjax import motion, optim
from mpjax.errors import require
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import losses
from mpjax.pc import model as model_lib
from mpjax.pc import step as step_lib

MODEL_AXIS = "model"
#: Python-side trace counters (incremented while JAX traces).
TRACE_COUNTS = {"train": 0}
#: per-step metrics of the group step (each ``[N, K]`` from a chunk)
GROUP_METRICS = (
    "loss",
    "img",
    "geo",
    "head_error",
    "grad_norm",
    "img_term",
    "geo_term",
)


class ModelHparams(NamedTuple):
    """One model's values (``[]`` float32; ``[N]`` stacked).

    Attributes:
        lambda_geo: weight of ``L_geo`` (0 without a geometric constraint).
        learning_rate, weight_decay: the optimizer's peak learning rate and L2 decay.
        kl, mse: 0/1 weights of the KL and place-MSE terms of ``L_geo``.
        grid_weight: weight of the grid-alignment term (0 unless ``mse-grid``).
        pi, oracle: 0/1: the targets come from the frozen PI / the oracle.
        place_scale: the place term's reduction over cells (1: sum, ``1/n_p``: mean).
    """

    lambda_geo: Any
    learning_rate: Any
    weight_decay: Any
    kl: Any
    mse: Any
    grid_weight: Any
    pi: Any
    oracle: Any
    place_scale: Any


def model_hparams(cfg: step_lib.TrainConfig) -> ModelHparams:
    """The :class:`ModelHparams` of one model's (source-adapted) config."""
    kind = cfg.constraint.kind
    geo = kind in constraint_lib.GEO_CONSTRAINTS
    f = np.float32
    return ModelHparams(
        lambda_geo=f(cfg.lambda_geo if geo else 0.0),
        learning_rate=f(cfg.learning_rate),
        weight_decay=f(cfg.weight_decay),
        kl=f(cfg.geo_loss == "kl"),
        mse=f(cfg.geo_loss in ("mse", "mse-grid")),
        grid_weight=f(cfg.grid_weight if cfg.geo_loss == "mse-grid" else 0.0),
        pi=f(kind in constraint_lib.PI_CONSTRAINTS),
        oracle=f(kind == "oracle"),
        place_scale=f(losses.place_scale(cfg.geo_reduction, cfg.model.n_place)),
    )


@dataclasses.dataclass(frozen=True)
class GroupSetup:
    """Static context shared by a group's models.

    Attributes:
        setup: the shared :class:`mpjax.pc.step.Setup` (architecture, optimizer type,
            schedule length, the PIs' static config, the oracle's place-cell config).
        has_pi, has_oracle, has_grid: whether any model uses a frozen PI, the oracle,
            the grid-alignment term (terms no model uses are not computed).
    """

    setup: step_lib.Setup
    has_pi: bool = False
    has_oracle: bool = False
    has_grid: bool = False


class GroupSource(NamedTuple):
    """Stacked targets' sources (``[N, ...]``): ``pi`` a
    :class:`~mpjax.pc.constraint.PISource` or None, ``oracle`` an
    :class:`~mpjax.pc.constraint.OracleSource` or None."""

    pi: Any
    oracle: Any


class WindowData(NamedTuple):
    """A whole dataset on the device: ``frames`` uint8 ``[R, S, H, W, 3]``,
    ``velocity [R, S, 3]``, ``position [R, S, 2]``, ``heading [R, S]``, ``time [R, S]``
    (float32; ``S`` frames per robot)."""

    frames: Any
    velocity: Any
    position: Any
    heading: Any
    time: Any


def load_window_data(traj) -> WindowData:
    """Every robot's whole trajectory of an opened dataset, as host arrays."""
    items = [traj.read(r, 0, traj.n_steps) for r in range(traj.n_robots)]
    stack = {k: np.stack([it[k] for it in items]) for k in WindowData._fields}
    return WindowData(
        frames=stack["frames"],
        **{k: stack[k].astype(np.float32) for k in WindowData._fields[1:]},
    )


def gather_batch(data: WindowData, robot, start, length: int) -> dict:
    """The batch of windows ``(robot [B], start [B])`` of ``length`` frames, as
    :func:`mpjax.pc.data.read_batch` reads it (``[B, T, ...]``)."""

    def window(r, s):
        return {
            k: jax.lax.dynamic_slice_in_dim(getattr(data, k)[r], s, length, axis=0)
            for k in WindowData._fields
        }

    return jax.vmap(window)(robot, start)


def batch_indices(loader, steps: range) -> tuple[np.ndarray, np.ndarray]:
    """``(robot [K, B], start [K, B])`` of the training steps ``steps`` as ``loader``
    (a :class:`mpjax.pc.data.Loader`) orders them: step ``s`` is batch ``s % E`` of
    epoch ``s // E`` (``E`` batches per epoch)."""
    per_epoch, size = loader.batches_per_epoch, loader.batch_size
    orders: dict[int, np.ndarray] = {}
    robots, starts = [], []
    for s in steps:
        epoch, b = divmod(s, per_epoch)
        if epoch not in orders:
            orders[epoch] = loader.order(epoch)
        idx = orders[epoch][b * size : (b + 1) * size]
        robots.append(loader.windows.robot[idx])
        starts.append(loader.windows.start[idx])
    return np.stack(robots).astype(np.int32), np.stack(starts).astype(np.int32)


def _select(flag, a, b):
    """``a`` where ``flag`` (a ``[]`` 0/1 array) is set, else ``b`` (pytrees)."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(flag > 0, x, y), a, b)


def group_targets(gsetup: GroupSetup, source: GroupSource, hp: ModelHparams, batch):
    """One model's :class:`~mpjax.pc.losses.GeoTarget` ``[B, T-1, ...]`` and place
    centres ``[n_p, 2]`` (its PI's or the oracle's), or ``(None, None)``."""
    setup = gsetup.setup
    ccfg = setup.cfg.constraint
    pi_target = oracle_target = None
    if gsetup.has_pi:
        pi_target = jax.vmap(
            lambda v, t: constraint_lib.pi_target(source.pi, setup.pi_cfg, ccfg, v, t)
        )(batch["velocity"], batch["time"])
        pi_centres = source.pi.hparams.centres
    if gsetup.has_oracle:
        oracle_target = jax.vmap(
            lambda p, h: constraint_lib.oracle_target(
                source.oracle, setup.place_cfg, ccfg, p, h
            )
        )(batch["position"], batch["heading"])
        oracle_centres = source.oracle.centres
    if pi_target is not None and oracle_target is not None:
        latent = jnp.zeros_like(pi_target.latent)
        oracle_target = oracle_target._replace(latent=latent)
        return (
            _select(hp.pi, pi_target, oracle_target),
            _select(hp.pi, pi_centres, oracle_centres),
        )
    if pi_target is not None:
        return pi_target, pi_centres
    if oracle_target is not None:
        return oracle_target, oracle_centres
    return None, None


def mixed_geo_loss(gsetup: GroupSetup, hp: ModelHparams, logits, hidden, target):
    """``L_geo`` of one sequence as the weighted sum of the formulations' terms."""
    direction = gsetup.setup.cfg.kl_direction
    place = hp.kl * losses.kl_loss(logits, target.log_prob, direction)
    place = place + hp.mse * losses.place_mse_loss(logits, target.log_prob)
    out = hp.place_scale * place
    if gsetup.has_grid:
        out = out + hp.grid_weight * losses.grid_alignment_loss(hidden, target.latent)
    return out


def model_losses(params, model_state, batch, source, hp, gsetup: GroupSetup, train):
    """One model's loss terms of a batch, as :func:`mpjax.pc.step.batch_losses`.

    Returns:
        ``(total [], (metrics dict of [] arrays, new_model_state))``; ``img_term`` is
        the batch mean of ``L_img``, ``geo_term`` that of ``lambda L_geo``.
    """
    cfg = gsetup.setup.cfg
    frames = batch["frames"].astype(jnp.float32) / 255.0  # [B, T, H, W, 3]
    velocity = batch["velocity"] if cfg.model.velocity_input else None
    out, new_state = model_lib.apply(
        params, model_state, frames, cfg.model, train, velocity
    )
    steps = frames.shape[1] - 1
    l_img = jax.vmap(losses.image_loss)(out.predicted, frames[:, 1:])  # [B]
    img = jnp.mean(l_img)
    metrics = {"img": img / steps, "img_term": img}
    total = img
    target, centres = group_targets(gsetup, source, hp, batch)
    if target is not None:
        l_geo = jax.vmap(lambda lg, hd, tg: mixed_geo_loss(gsetup, hp, lg, hd, tg))(
            out.logits, out.hidden, target
        )  # [B]
        geo_term = hp.lambda_geo * jnp.mean(l_geo)
        total = total + geo_term
        uses = (hp.lambda_geo > 0).astype(jnp.float32)
        metrics["geo"] = uses * jnp.mean(l_geo) / steps
        metrics["geo_term"] = geo_term
        decoded = motion.decode(out.logits, centres)
        wanted = motion.decode(target.log_prob, centres)
        error = jnp.mean(jnp.linalg.norm(decoded - wanted, axis=-1))
        metrics["head_error"] = uses * error
    else:
        metrics["geo"] = metrics["geo_term"] = metrics["head_error"] = jnp.zeros(())
    metrics["loss"] = total
    return total, (metrics, new_state)


def model_step(state, batch, source, hp: ModelHparams, gsetup: GroupSetup):
    """One training step of one model (the update of :mod:`mpjax.pc.step`)."""
    grads, (metrics, new_model_state) = jax.grad(
        lambda p: model_losses(p, state.model_state, batch, source, hp, gsetup, True),
        has_aux=True,
    )(state.params)
    pc_hp = step_lib.PCHparams(
        hp.lambda_geo, hp.learning_rate, hp.weight_decay, hp.grid_weight
    )
    optimizer = step_lib.make_optimizer(gsetup.setup, pc_hp)
    updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    params = optim.apply_updates(state.params, updates)
    metrics = {**metrics, "grad_norm": optim.global_norm(grads)}
    new = step_lib.TrainState(params, new_model_state, opt_state, state.step + 1)
    return new, metrics


def make_mesh(n_devices: int | None = None):
    """1-D mesh :data:`MODEL_AXIS` over the first ``n_devices`` devices (all)."""
    devices = jax.devices()
    if n_devices is not None:
        require(
            1 <= n_devices <= len(devices),
            f"devices must be in [1, {len(devices)}], got {n_devices}",
        )
        devices = devices[:n_devices]
    return jax.sharding.Mesh(np.array(devices), (MODEL_AXIS,))


def model_sharding(mesh):
    """Split the leading (model) axis over ``mesh``."""
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MODEL_AXIS))


def replicated(mesh):
    """The same array on every device of ``mesh``."""
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def place_inputs(mesh, states, robots, starts, data, sources, hparams) -> tuple:
    """The arguments of :func:`make_group_chunk`'s program on ``mesh``: every
    per-model tree split along the model axis, the window data replicated."""
    shard = model_sharding(mesh)
    return (
        jax.device_put(states, shard),
        jax.device_put(robots, shard),
        jax.device_put(starts, shard),
        jax.device_put(data, replicated(mesh)),
        jax.device_put(sources, shard),
        jax.device_put(hparams, shard),
    )


def padded_count(n_models: int, mesh) -> int:
    """``n_models`` rounded up to a multiple of the mesh's devices."""
    n_dev = mesh.devices.size
    return -(-n_models // n_dev) * n_dev


def stack_trees(trees: list, n_total: int | None = None):
    """Stack pytrees on a new leading axis, padded to ``n_total`` with the last."""
    trees = list(trees)
    if n_total is not None:
        trees += [trees[-1]] * (n_total - len(trees))
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *trees)


def unstack_tree(tree, index: int):
    """Model ``index`` of a stacked pytree (host arrays)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x[index]), tree)


@functools.lru_cache(maxsize=8)
def make_group_chunk(gsetup: GroupSetup, mesh):
    """Jitted ``chunk(states, robots, starts, data, sources, hparams) -> (states,
    metrics)``: every model scans its own ``K`` batches (``robots, starts [N, K, B]``
    window indices into ``data``); metrics ``{name: [N, K]}`` (:data:`GROUP_METRICS`).
    The model axis is sharded over ``mesh``, ``data`` replicated; the carry is donated
    off CPU."""
    length = gsetup.setup.cfg.model.seq_len

    def one_model(state, robots, starts, data, source, hp):
        def body(st, idx):
            batch = gather_batch(data, idx[0], idx[1], length)
            return model_step(st, batch, source, hp, gsetup)

        return jax.lax.scan(body, state, (robots, starts))

    def local(states, robots, starts, data, sources, hparams):
        return jax.vmap(one_model, in_axes=(0, 0, 0, None, 0, 0))(
            states, robots, starts, data, sources, hparams
        )

    models, everywhere = P(MODEL_AXIS), P()
    per_device = jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(models, models, models, everywhere, models, models),
        out_specs=models,
    )

    def chunk(states, robots, starts, data, sources, hparams):
        TRACE_COUNTS["train"] += 1
        return per_device(states, robots, starts, data, sources, hparams)

    platform = mesh.devices.flat[0].platform
    donate = (0,) if platform != "cpu" else ()
    shard = model_sharding(mesh)
    return jax.jit(
        chunk,
        in_shardings=(shard, shard, shard, replicated(mesh), shard, shard),
        out_shardings=shard,
        donate_argnums=donate,
    )
