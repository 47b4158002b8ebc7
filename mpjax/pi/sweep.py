"""PI sweeps as one compiled program: ``jit(vmap(train_chunk))`` over configurations.

A sweep (see :mod:`mpjax.pi.sweep_spec`) is a list of PI trainings that may differ in
variant, seed, α, τ_s, threshold init, surrogate slope, learning rate, λ_PI, hidden size
and place-cell count. All of them run as **one** jitted, vmapped program:

* **Variants are data.** ``mpjax.pi.model.PIHparams`` holds the variant flags as 0/1
  arrays, so a variant is one more row of the stacked hyperparameters.
* **Shapes are padded.** Every configuration is padded to the largest hidden size and
  place-cell count of the sweep. Each configuration is first initialised at its *own*
  size (so its initial weights are exactly those of an unpadded run) and then
  zero-padded; ``hidden_mask``/``place_mask`` switch the padding off (padded hidden
  units stay 0 and get zero gradient; padded place cells get -inf logits and zero target
  mass) and each configuration keeps its own lattice of centres (padded centres sit
  :data:`FAR_CENTRE` metres away, so even an unmasked Gaussian gives them exactly 0).
* **One compile.** Every chunk has the same length (``chunk_steps``), so the training
  program is traced once however many configurations and chunks there are
  (:data:`TRACE_COUNTS` counts traces; a test checks it).
* **Sharded.** The configuration axis is split over a 1-D ``jax.sharding.Mesh`` of all
  visible devices (``NamedSharding(mesh, P("config"))``); the number of configurations
  is padded to a multiple of the device count with copies that are discarded.

Host side, between chunks: a tqdm bar, metric history, evaluations at ``eval_steps``
(test error, ratemaps and gridness), an atomic sweep checkpoint (``state.npz``) that
``--resume`` continues from bit-exactly, and at the end one run directory per
configuration plus ``sweep.csv``.

Sweep directory layout::

    SWEEP_DIR/sweep.json          resolved spec (checked on --resume)
    SWEEP_DIR/state.npz           stacked, padded train state + key + history (resume)
    SWEEP_DIR/sweep.csv           one row per configuration: axis values and results
    SWEEP_DIR/runs/NAME/          per configuration, unpadded:
        config.json  checkpoint.npz  metrics.csv  eval.json  ratemaps_STEP.npz
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

from mpjax.errors import UserError, require
from mpjax.pi.sweep_spec import (
    HPARAM_AXES,
    SweepSpec,
    load_spec,
    parse_axis_arg,
    parse_set_arg,
)

# Padded place-cell centres are placed this far (metres) from the arena, so that a
# Gaussian place code gives them exactly zero activity even without a mask.
FAR_CENTRE = 1.0e3
# Python-side trace counters (incremented while JAX traces; a test checks compile-once).
TRACE_COUNTS = {"train": 0, "eval": 0}
CONFIG_AXIS = "config"


# ----------------------------------------------------------------------------- plan


class SweepPlan(NamedTuple):
    """What the compiled program needs, built on the host from a :class:`SweepSpec`.

    Attributes:
        spec: the sweep spec.
        cfg: padded ``PIConfig`` (largest hidden size and place-cell count); static.
        traj_cfg: ``TrajectoryConfig`` shared by all configurations; static.
        own_cfgs: each configuration's unpadded ``PIConfig``.
        own_hparams: each configuration's unpadded ``PIHparams``.
        hparams: stacked, padded ``PIHparams`` with a leading axis of ``n_total``.
        n_configs: real configurations.
        n_total: configurations after padding to a multiple of the device count.
        mesh: 1-D mesh over the configuration axis.
        dtype: float dtype of hparams/state (None: the model's).
        group: configurations per program call (None: all ``n_total`` at once).
    """

    spec: SweepSpec
    cfg: Any
    traj_cfg: Any
    own_cfgs: tuple
    own_hparams: tuple
    hparams: Any
    n_configs: int
    n_total: int
    mesh: Any
    dtype: Any = None
    group: int | None = None


def _pi_cfg(n_hidden: int, n_place: int, overrides: dict):
    from mpjax.config import from_dict
    from mpjax.pi import model

    for key in ("n_hidden", "n_place"):
        require(
            key not in overrides, f"settings.model.{key} is a sweep axis, set it there"
        )
    base = from_dict(model.PIConfig, overrides, where="settings.model.")
    return dataclasses.replace(base, n_hidden=n_hidden, n_place=n_place)


def _known_variants() -> tuple[str, ...] | None:
    from mpjax.pi import model

    for name in ("VARIANTS", "VARIANT_NAMES"):
        names = getattr(model, name, None)
        if names:
            return tuple(names)
    return None


def config_hparams(config: dict, spec: SweepSpec, traj_cfg):
    """Unpadded ``(PIConfig, PIHparams)`` of one configuration (axis dict).

    The centres are the configuration's own lattice over the arena of ``traj_cfg``.
    """
    from mpjax.pi import model

    cfg = _pi_cfg(config["n_hidden"], config["n_place"], spec.settings.model)
    model.validate_config(cfg)
    overrides = {k: config[k] for k in HPARAM_AXES if config.get(k) is not None}
    hparams = model.hparams_for_variant(
        config["variant"], cfg, arena_size=traj_cfg.arena_size, **overrides
    )
    return cfg, hparams


def pad_hparams(hparams, n_hidden: int, n_place: int):
    """Pad one configuration's ``PIHparams`` to ``n_hidden`` units / ``n_place`` cells.

    Masks are padded with 0, centres with :data:`FAR_CENTRE`; scalars are unchanged.
    """
    import jax.numpy as jnp

    fields = {}
    for name, value in hparams._asdict().items():
        value = jnp.asarray(value)
        if name == "hidden_mask":
            value = jnp.pad(value, (0, n_hidden - value.shape[0]))
        elif name == "place_mask":
            value = jnp.pad(value, (0, n_place - value.shape[0]))
        elif name == "centres":
            value = jnp.pad(
                value,
                ((0, n_place - value.shape[0]), (0, 0)),
                constant_values=FAR_CENTRE,
            )
        elif value.ndim != 0:
            raise UserError(
                f"cannot pad hyperparameter '{name}' of shape {value.shape}: the sweep "
                "pads only scalars, hidden_mask, place_mask and centres"
            )
        fields[name] = value
    return type(hparams)(**fields)


def pad_tree(tree, like):
    """Zero-pad every leaf of ``tree`` at the end of each axis to the shape in ``like``.

    ``like`` is a pytree of the same structure with the target shapes (arrays or
    ``jax.ShapeDtypeStruct``); typed PRNG keys are passed through.
    """
    import jax
    import jax.numpy as jnp

    def pad(x, target):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return x
        if x.ndim == 0:
            return x
        widths = [(0, t - s) for s, t in zip(x.shape, target.shape, strict=True)]
        require(
            all(w >= 0 for _, w in widths), f"cannot pad {x.shape} to {target.shape}"
        )
        return jnp.pad(x, widths)

    return jax.tree_util.tree_map(pad, tree, like)


def unpad_tree(tree, like):
    """Slice every leaf of ``tree`` down to the shape in ``like`` (undoes pad_tree)."""
    import jax

    def cut(x, target):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return x
        return x[tuple(slice(0, t) for t in target.shape)]

    return jax.tree_util.tree_map(cut, tree, like)


def make_mesh(n_devices: int | None = None):
    """1-D mesh ``"config"`` over the first ``n_devices`` devices (default: all)."""
    import jax
    import numpy as np

    devices = jax.devices()
    if n_devices is not None:
        require(
            1 <= n_devices <= len(devices),
            f"n_devices must be in [1, {len(devices)}], got {n_devices}",
        )
        devices = devices[:n_devices]
    return jax.sharding.Mesh(np.array(devices), (CONFIG_AXIS,))


def config_sharding(mesh):
    """``NamedSharding`` splitting the leading (configuration) axis over ``mesh``."""
    import jax

    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(CONFIG_AXIS))


def _cast_floats(tree, dtype):
    """Cast the floating leaves of ``tree`` to ``dtype`` (None: unchanged)."""
    import jax
    import jax.numpy as jnp

    if dtype is None:
        return tree

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)


def plan_sweep(
    spec: SweepSpec,
    n_devices: int | None = None,
    dtype: Any = None,
    config_group: int | None = None,
) -> SweepPlan:
    """Validate a spec against the model and build the padded, stacked hyperparameters.

    Args:
        spec: the sweep.
        n_devices: devices of the configuration mesh (default: all visible).
        dtype: float dtype of hparams and training state (default: the model's float32;
            tests use ``float64`` under ``jax.enable_x64``).
        config_group: run the compiled program on groups of this many configurations
            one after another (bounds device memory; same compiled program for every
            group). A multiple of the device count; None = all at once.
    """
    import jax
    import jax.numpy as jnp

    from mpjax import motion
    from mpjax.config import from_dict

    variants = _known_variants()
    for i, c in enumerate(spec.configs):
        if variants is not None:
            require(
                c["variant"] in variants,
                f"unknown variant '{c['variant']}' in configuration {i} "
                f"(known: {', '.join(variants)})",
            )
    traj_cfg = from_dict(
        motion.TrajectoryConfig, spec.settings.trajectory, where="settings.trajectory."
    )
    validate = getattr(motion, "validate_trajectory_config", None)
    if validate is not None:
        validate(traj_cfg)
    n_hidden = max(c["n_hidden"] for c in spec.configs)
    n_place = max(c["n_place"] for c in spec.configs)
    from mpjax.pi import model

    mesh = make_mesh(n_devices)
    platform = mesh.devices.flat[0].platform
    cfg = _pi_cfg(n_hidden, n_place, spec.settings.model)
    cfg = model.resolve(cfg, platform, traj_cfg.arena_size)
    own_cfgs, own_hparams, padded = [], [], []
    for c in spec.configs:
        own_cfg, hp = config_hparams(c, spec, traj_cfg)
        hp = _cast_floats(hp, dtype)
        own_cfgs.append(own_cfg)
        own_hparams.append(hp)
        padded.append(pad_hparams(hp, n_hidden, n_place))
    n_dev = mesh.devices.size
    n_configs = len(padded)
    unit = n_dev
    if config_group is not None:
        require(
            config_group >= 1 and config_group % n_dev == 0,
            f"config_group must be a positive multiple of the {n_dev} device(s), "
            f"got {config_group}",
        )
        unit = config_group if config_group < n_configs else n_dev
    n_total = -(-n_configs // unit) * unit
    padded += [padded[-1]] * (n_total - n_configs)  # discarded copies for even shards
    hparams = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *padded)
    hparams = jax.device_put(hparams, config_sharding(mesh))
    return SweepPlan(
        spec=spec,
        cfg=cfg,
        traj_cfg=traj_cfg,
        own_cfgs=tuple(own_cfgs),
        own_hparams=tuple(own_hparams),
        hparams=hparams,
        n_configs=n_configs,
        n_total=n_total,
        mesh=mesh,
        dtype=dtype,
        group=unit if config_group is not None and unit < n_total else None,
    )


# ------------------------------------------------------------------------ the program


class SweepCarry(NamedTuple):
    """Per-configuration training carry (stacked over configurations in a sweep).

    Attributes:
        state: padded ``mpjax.pi.step.TrainState``.
        key: ``[]`` the run's data key; step ``s`` samples with ``fold_in(key, s)``
            exactly as ``mpjax pi train`` does, so a sweep configuration reproduces the
            single run of the same seed.
    """

    state: Any
    key: Any


def init_config_carry(seed: int, own_cfg, own_hparams, cfg, hparams, dtype=None):
    """One configuration's carry: initialised at its OWN size, then zero-padded.

    Args:
        seed: the configuration's seed (keys as ``mpjax.pi.train.run_keys``).
        own_cfg, own_hparams: the configuration's unpadded ``PIConfig``/``PIHparams``.
        cfg, hparams: the padded ``PIConfig`` and this configuration's padded hparams.
        dtype: float dtype of the state (None: as initialised).

    Returns:
        :class:`SweepCarry` with the padded ``TrainState`` and the data key.
    """
    import jax

    from mpjax.pi import step, train

    init_key, data_key = train.run_keys(seed)
    state = _cast_floats(step.init_train_state(init_key, own_cfg, own_hparams), dtype)
    like = jax.eval_shape(lambda: step.init_train_state(init_key, cfg, hparams))
    return SweepCarry(state=pad_tree(state, like), key=data_key)


def sweep_chunk(
    carry: SweepCarry, hparams, cfg, traj_cfg, batch_size: int, n_steps: int
):
    """``n_steps`` training steps of ONE configuration (vmap over configurations).

    Uses ``mpjax.pi.step.train_chunk`` (scans of ``update_on_batch``).

    Returns:
        ``(carry, metrics)``: metrics of the chunk's last step plus ``loss_mean``.
    """
    from mpjax.pi import step

    state, metrics = step.train_chunk(
        carry.state, carry.key, hparams, cfg, traj_cfg, batch_size, n_steps
    )
    return SweepCarry(state=state, key=carry.key), metrics


def shared_sweep_chunk(
    carry: SweepCarry,
    hparams,
    cfg,
    traj_cfg,
    batch_size: int,
    n_steps: int,
    group_of: tuple,
    group_rep: tuple,
):
    """``n_steps`` steps of ALL configurations (stacked), sharing their batches.

    Configurations with the same seed draw the same trajectories (``fold_in(data_key,
    step)``). Those are sampled once per group (``group_rep[g]`` is a member of group
    ``g``; ``group_of[c]`` is the group of configuration ``c``) and gathered per
    configuration; the update itself is vmapped over configurations (each builds its
    own place-code targets inside its fused cross-entropy, see ``mpjax.pi.fused``).
    Results equal :func:`sweep_chunk` (tests compare with ``step.train_chunk``).
    Every configuration of a sweep advances in lockstep, so they share the step count.
    """
    import jax
    import jax.numpy as jnp

    from mpjax.motion import sample_trajectories
    from mpjax.pi import step

    of = jnp.asarray(group_of, jnp.int32)
    rep = jnp.asarray(group_rep, jnp.int32)
    keys = carry.key[rep]  # [G]

    def sample(step):  # the groups' batches, not yet gathered per configuration
        step_keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, step)
        return jax.vmap(sample_trajectories, in_axes=(0, None, None))(
            step_keys, traj_cfg, batch_size
        )

    def body(state, group_traj):
        traj = jax.tree_util.tree_map(lambda x: x[of], group_traj)
        update = jax.vmap(step.update_on_batch, in_axes=(0, 0, None, 0))
        state, loss, _ = update(state, hparams, cfg, traj)
        return state, loss

    state, losses = step.scan_steps(
        body, carry.state, sample, n_steps, lambda st: st.step[0]
    )
    last = jax.tree_util.tree_map(lambda x: x[of], sample(state.step[0] - 1))
    metrics = jax.vmap(step.batch_metrics, in_axes=(0, 0, None, 0))(
        state.params, hparams, cfg, last
    )
    metrics["loss_mean"] = jnp.mean(losses, axis=0)
    return SweepCarry(state=state, key=carry.key), metrics


@functools.lru_cache(maxsize=16)
def _train_program(cfg, traj_cfg, batch_size: int, n_steps: int, mesh, layout=None):
    import jax

    static = dict(cfg=cfg, traj_cfg=traj_cfg, batch_size=batch_size, n_steps=n_steps)
    if layout is None:
        chunk = jax.vmap(functools.partial(sweep_chunk, **static))
    else:
        group_of, group_rep = layout
        chunk = functools.partial(
            shared_sweep_chunk, group_of=group_of, group_rep=group_rep, **static
        )

    def program(carry, hparams):
        TRACE_COUNTS["train"] += 1
        return chunk(carry, hparams)

    sharding = config_sharding(mesh)
    donate = (0,) if jax.default_backend() != "cpu" else ()
    return jax.jit(
        program, in_shardings=sharding, out_shardings=sharding, donate_argnums=donate
    )


def batch_groups(plan: SweepPlan) -> tuple[tuple, tuple]:
    """``(group_of [n_total], group_rep [G])``: configs sharing a seed."""
    groups: list = []
    group_of, group_rep = [], []
    for i, c in enumerate(_padded_list(plan, plan.spec.configs)):
        key = c["seed"]
        if key not in groups:
            groups.append(key)
            group_rep.append(i)
        group_of.append(groups.index(key))
    return tuple(group_of), tuple(group_rep)


def make_train_program(plan: SweepPlan, n_steps: int | None = None, share=True):
    """The compiled sweep chunk ``(carry[C], hparams[C]) -> (carry[C], metrics[C])``.

    With ``share`` (default; not when the plan runs configurations in groups or no
    two configurations share a batch): :func:`shared_sweep_chunk`, which samples
    trajectories once per seed; otherwise
    ``jit(vmap(sweep_chunk))``. Inputs and outputs
    are sharded over the configuration axis, the carry is donated (off CPU). Cached
    per (config, sizes, mesh, layout), so every chunk and every sweep of the same
    shapes in a process reuses one compilation (``TRACE_COUNTS["train"]`` counts
    traces).
    """
    settings = plan.spec.settings
    n_steps = settings.chunk_steps if n_steps is None else n_steps
    layout = batch_groups(plan) if share and plan.group is None else None
    if layout is not None and len(layout[1]) == plan.n_total:
        layout = None  # nothing to share: every configuration has its own batch
    return _train_program(
        plan.cfg, plan.traj_cfg, settings.batch_size, n_steps, plan.mesh, layout
    )


def _padded_list(plan: SweepPlan, items) -> list:
    items = list(items)
    return items + [items[-1]] * (plan.n_total - plan.n_configs)


@functools.lru_cache(maxsize=1)
def _init_program():
    import jax

    return jax.jit(init_config_carry, static_argnums=(1, 3, 5))


def call_grouped(plan: SweepPlan, program, *trees):
    """``program(*trees)`` over all configurations, in groups of ``plan.group``.

    Every group has the same size, so the compiled program is reused; outputs are
    concatenated back along the configuration axis and re-sharded.
    """
    import jax
    import jax.numpy as jnp

    if plan.group is None:
        return program(*trees)
    sharding = config_sharding(plan.mesh)
    outs = []
    for start in range(0, plan.n_total, plan.group):
        part = jax.tree_util.tree_map(lambda x, s=start: x[s : s + plan.group], trees)
        outs.append(program(*jax.device_put(part, sharding)))
    joined = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *outs)
    return jax.device_put(joined, sharding)


def init_sweep_carry(plan: SweepPlan) -> SweepCarry:
    """Stacked, padded, sharded initial carry of every configuration (own seeds)."""
    import jax
    import jax.numpy as jnp

    init = _init_program()
    carries = []
    configs = _padded_list(plan, plan.spec.configs)
    own_cfgs = _padded_list(plan, plan.own_cfgs)
    own_hp = _padded_list(plan, plan.own_hparams)
    for i, config in enumerate(configs):
        hp = jax.tree_util.tree_map(lambda x, i=i: x[i], plan.hparams)
        seed = jnp.asarray(config["seed"], jnp.uint32)
        carries.append(init(seed, own_cfgs[i], own_hp[i], plan.cfg, hp, plan.dtype))
    carry = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *carries)
    return jax.device_put(carry, config_sharding(plan.mesh))


# -------------------------------------------------------------------------- evaluation


def eval_trajectories(settings, traj_cfg):
    """The held-out trajectories shared by every configuration (fixed ``eval_seed``)."""
    import jax

    from mpjax import motion

    key = jax.random.key(settings.eval_seed)
    return motion.sample_trajectories(key, traj_cfg, settings.eval_trajectories)


def evaluate_config(
    params,
    hparams,
    velocity,
    position,
    cfg,
    n_bins: int,
    arena_size: float,
    batch: int = 100,
):
    """Test error, latent ratemaps and gridness of ONE configuration (vmap over them).

    Args:
        params: padded PI params of the configuration.
        hparams: its padded ``PIHparams``.
        velocity: ``[N, T, 2]`` held-out per-step displacements (m).
        position: ``[N, T+1, 2]`` held-out positions (m).
        cfg: padded ``PIConfig`` (static).
        n_bins: ratemap bins per side over ``[-arena/2, arena/2]^2``.
        arena_size: arena side (m).
        batch: trajectories per evaluation batch (bounds the logits' memory).

    Returns:
        dict: ``error_cm`` [] mean top-k decoded error over all predicted steps (the
        training metric ``error_cm`` on held-out data), ``error_cm_t`` [T] per step,
        ``ratemaps`` [n_hidden, n_bins, n_bins] of the latent state ``g``,
        ``hex``/``square`` [n_hidden] gridness (NaN for padded units, and everywhere
        when ``mpjax.metrics.gridness`` is unavailable). All NaN when the parameters
        are not finite (a diverged configuration), whose decoding would otherwise
        report an arbitrary cell's error.
    """
    import jax
    import jax.numpy as jnp

    from mpjax import motion
    from mpjax.pi import model, step

    n, steps = velocity.shape[0], velocity.shape[1]
    n_batches = -(-n // batch)
    pad = n_batches * batch - n
    vel = jnp.pad(velocity, ((0, pad), (0, 0), (0, 0)))
    pos = jnp.pad(position, ((0, pad), (0, 0), (0, 0)))
    vel = vel.reshape(n_batches, batch, steps, 2)
    pos = pos.reshape(n_batches, batch, steps + 1, 2)

    def one_batch(inputs):
        v, p = inputs
        start = step.batch_targets(hparams, cfg, p[:, 0])
        out = jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
            params, hparams, cfg, v, start
        )
        decoded = motion.decode(out.logits, hparams.centres, cfg.decode_k)
        err = jnp.linalg.norm(decoded - p[:, 1:], axis=-1)  # [b, T] metres
        return err, out.latent

    err, latent = jax.lax.map(one_batch, (vel, pos))
    err = err.reshape(-1, steps)[:n]
    latent = latent.reshape(n_batches * batch, steps + 1, -1)[:n]
    result = {
        "error_cm": 100.0 * jnp.mean(err),
        "error_cm_t": 100.0 * jnp.mean(err, axis=0),
    }
    n_hidden = latent.shape[-1]
    half = arena_size / 2
    flat_pos = position.reshape(-1, 2)
    flat_lat = latent.reshape(-1, n_hidden)
    gridness = _gridness_module()
    if gridness is not None:
        maps = gridness.ratemaps(
            flat_pos, flat_lat, bounds=(-half, half, -half, half), n_bins=n_bins
        )
        hexs, squares = jax.vmap(gridness.gridness)(maps)
    else:
        maps = _plain_ratemaps(flat_pos, flat_lat, half, n_bins)
        hexs = squares = jnp.full((n_hidden,), jnp.nan, maps.dtype)
    real = hparams.hidden_mask > 0
    result["ratemaps"] = maps
    result["hex"] = jnp.where(real, hexs, jnp.nan)
    result["square"] = jnp.where(real, squares, jnp.nan)
    finite = jnp.all(
        jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(params)])
    )
    return jax.tree.map(lambda x: jnp.where(finite, x, jnp.nan), result)


def _gridness_module():
    try:
        from mpjax.metrics import gridness
    except ImportError:
        return None
    if not (hasattr(gridness, "ratemaps") and hasattr(gridness, "gridness")):
        return None
    return gridness


def _plain_ratemaps(position, activation, half, n_bins):
    """Mean activation per bin ``[U, n_bins, n_bins]`` (if mpjax.metrics is absent)."""
    import jax
    import jax.numpy as jnp

    scaled = (position + half) / (2 * half) * n_bins
    idx = jnp.clip(scaled.astype(jnp.int32), 0, n_bins - 1)
    flat = idx[:, 1] * n_bins + idx[:, 0]
    n_cells = n_bins * n_bins
    total = jax.ops.segment_sum(activation, flat, num_segments=n_cells)
    count = jax.ops.segment_sum(jnp.ones_like(flat, activation.dtype), flat, n_cells)
    mean = total / jnp.maximum(count, 1.0)[:, None]
    return mean.T.reshape(-1, n_bins, n_bins)


@functools.lru_cache(maxsize=8)
def _eval_program(cfg, traj_cfg, n_trajectories, eval_seed, n_bins, mesh):
    import jax

    from mpjax import motion

    trajs = motion.sample_trajectories(
        jax.random.key(eval_seed), traj_cfg, n_trajectories
    )
    ev = functools.partial(
        evaluate_config,
        velocity=trajs.velocity,
        position=trajs.position,
        cfg=cfg,
        n_bins=n_bins,
        arena_size=traj_cfg.arena_size,
        batch=min(100, n_trajectories),
    )

    def program(params, hparams):
        TRACE_COUNTS["eval"] += 1
        return jax.vmap(ev)(params, hparams)

    sharding = config_sharding(mesh)
    return jax.jit(program, in_shardings=sharding, out_shardings=sharding)


def make_eval_program(plan: SweepPlan):
    """Compiled evaluation of every configuration: ``(params[C], hparams[C]) -> dict``.

    All configurations see the same ``eval_trajectories`` held-out trajectories
    (``eval_seed``), so their errors are directly comparable.
    """
    s = plan.spec.settings
    return _eval_program(
        plan.cfg,
        plan.traj_cfg,
        s.eval_trajectories,
        s.eval_seed,
        s.ratemap_bins,
        plan.mesh,
    )


def summarise_gridness(hex_scores, square_scores, threshold: float = 0.3) -> dict:
    """Per-configuration gridness summary over real units (NaN-aware numpy).

    Returns:
        ``hex_mean``, ``hex_max``, ``hex_frac`` (fraction of units with hex score above
        ``threshold``), and the same for ``square``.
    """
    import numpy as np

    out = {}
    for name, scores in (("hex", hex_scores), ("square", square_scores)):
        scores = np.asarray(scores, np.float64)
        real = scores[np.isfinite(scores)]
        for stat in ("mean", "max", "frac"):
            out[f"{name}_{stat}"] = math.nan
        if real.size:
            out[f"{name}_mean"] = float(real.mean())
            out[f"{name}_max"] = float(real.max())
            out[f"{name}_frac"] = float((real > threshold).mean())
    return out


# ------------------------------------------------------------------------ host loop


def _spec_record(spec: SweepSpec) -> dict:
    """Spec fields that must match on --resume (``steps``/``eval_steps`` may grow)."""
    record = spec.to_dict()
    record["settings"] = {
        k: v for k, v in record["settings"].items() if k not in ("steps", "eval_steps")
    }
    return record


class SweepResult(NamedTuple):
    """What :func:`run_sweep` returns (host numpy).

    Attributes:
        names: run-directory name of each configuration.
        steps: steps completed.
        history: metric -> ``[n_chunks, n_configs]`` per chunk; ``step`` [n_chunks].
        evals: list of ``(step, {error_cm [C], hex_* [C], ...})``.
        carry: final stacked, padded carry (device arrays, includes padding copies).
        plan: the :class:`SweepPlan`.
    """

    names: list
    steps: int
    history: dict
    evals: list
    carry: Any
    plan: SweepPlan


def _history_to_arrays(history: dict, evals: list) -> dict:
    import numpy as np

    flat = {f"history/{k}": np.asarray(v) for k, v in history.items()}
    for i, (step, values) in enumerate(evals):
        flat[f"evals/{i}/step"] = np.asarray(step)
        for k, v in values.items():
            flat[f"evals/{i}/{k}"] = np.asarray(v)
    return flat


def _history_from_arrays(extra: dict) -> tuple[dict, list]:
    history = {
        k[len("history/") :]: list(v)
        for k, v in extra.items()
        if k.startswith("history/")
    }
    evals = {}
    for k, v in extra.items():
        if k.startswith("evals/"):
            _, i, name = k.split("/", 2)
            evals.setdefault(int(i), {})[name] = v
    ordered = []
    for i in sorted(evals):
        values = dict(evals[i])
        step = int(values.pop("step"))
        ordered.append((step, values))
    return history, ordered


def newly_diverged(loss, seen: set[int]) -> list[int]:
    """The configurations whose training loss ``loss [n_configs]`` is not finite and
    that ``seen`` did not hold yet (added to it): the sweep names each once and
    trains the others on (vmapped, a diverged configuration cannot disturb them)."""
    import numpy as np

    new = [int(i) for i in np.flatnonzero(~np.isfinite(loss)) if int(i) not in seen]
    seen.update(new)
    return new


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    resume: bool = False,
    n_devices: int | None = None,
    stop_after_chunks: int | None = None,
    progress: bool = True,
    write_runs: bool = True,
    dtype: Any = None,
    evaluate: bool = True,
    time_budget_s: float | None = None,
    config_group: int | None = None,
    evaluate_on_stop: bool = True,
) -> SweepResult:
    """Train every configuration of ``spec`` as one sharded program into ``out_dir``.

    Args:
        spec: the sweep.
        out_dir: sweep directory (layout in the module docstring).
        resume: continue from ``out_dir/state.npz`` (the spec must match, except that
            ``steps``/``eval_steps`` may grow).
        n_devices: devices of the configuration mesh (default: all visible).
        stop_after_chunks: stop after this many chunks of THIS call (tests, budgets);
            the checkpoint is written so ``resume=True`` continues.
        progress: show a tqdm bar over chunks.
        write_runs: write per-configuration run directories and ``sweep.csv``.
        dtype: float dtype of the training state (see :func:`plan_sweep`).
        evaluate: run the evaluations at ``eval_steps`` (off: training only).
        time_budget_s: stop before a chunk that would end after this many seconds of
            this call (judged by the mean time of this call's chunks after its first,
            which holds the compilation: the second chunk always runs unless the
            first already spent the budget); the sweep is then also
            evaluated at the step reached and checkpointed, so a later call resumes.
        config_group: configurations per program call (see :func:`plan_sweep`); the
            results do not depend on it.
        evaluate_on_stop: off: a stop at ``time_budget_s`` only checkpoints (the
            scheduled ``eval_steps`` are still evaluated as they are reached), for a
            call whose successor resumes the training: a lease of minutes then spends
            none of them evaluating a step that is not the last.

    Returns:
        :class:`SweepResult`.
    """
    import jax
    import numpy as np
    from tqdm import tqdm

    from mpjax.io import atomic_write_json, load_checkpoint, save_checkpoint

    out_dir = Path(out_dir)
    settings = spec.settings
    spec_path, state_path = out_dir / "sweep.json", out_dir / "state.npz"
    record = _spec_record(spec)
    if spec_path.exists() and not resume:
        raise UserError(
            f"{out_dir} already holds a sweep; pass --resume to continue it or choose "
            "another --out"
        )
    if resume and spec_path.exists():
        try:
            old = json.loads(spec_path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise UserError(f"corrupt or unreadable {spec_path}: {err}") from None
        if _spec_record_from_json(old) != json.loads(json.dumps(record)):
            raise UserError(
                f"{out_dir} holds a different sweep than the one given (only steps and "
                "eval_steps may change on --resume)"
            )
    plan = plan_sweep(spec, n_devices=n_devices, dtype=dtype, config_group=config_group)
    names = spec.names()
    carry = init_sweep_carry(plan)
    history: dict[str, list] = {}
    evals: list = []
    if resume and state_path.exists():
        carry, extra = load_checkpoint(state_path, carry)
        carry = jax.device_put(carry, config_sharding(plan.mesh))
        history, evals = _history_from_arrays(extra)
    atomic_write_json(spec_path, spec.to_dict())

    done = int(history["step"][-1]) if history.get("step") else 0
    total_chunks = settings.steps // settings.chunk_steps
    chunk0 = done // settings.chunk_steps
    require(
        done <= settings.steps,
        f"{out_dir} has already run {done} steps, more than steps={settings.steps}",
    )
    eval_at = set(settings.all_eval_steps())
    train_program = make_train_program(plan)
    eval_program = None
    chunks_run = 0
    bar = tqdm(
        total=total_chunks,
        initial=chunk0,
        disable=not progress,
        unit="chunk",
        desc=f"sweep x{plan.n_configs}",
    )
    t_start = time.perf_counter()

    def save():
        save_checkpoint(state_path, carry, **_history_to_arrays(history, evals))

    def evaluate_now(step):
        nonlocal eval_program
        eval_program = eval_program or make_eval_program(plan)
        out = jax.device_get(
            call_grouped(plan, eval_program, carry.state.params, plan.hparams)
        )
        values = {k: np.asarray(v)[: plan.n_configs] for k, v in out.items()}
        evals.append((step, values))
        if write_runs:
            _write_ratemaps(out_dir, names, step, values)

    out_of_time = False
    diverged: set[int] = set()  # configurations whose loss is no longer finite
    t_chunks = 0.0  # time of the chunks after this process's first (compiles)
    for chunk in range(chunk0, total_chunks):
        if stop_after_chunks is not None and chunks_run >= stop_after_chunks:
            break
        if time_budget_s is not None and chunks_run:
            # the next chunk is projected from the chunks after the first, whose time
            # holds the compilation; so after one chunk, only a spent budget stops
            per_chunk = t_chunks / (chunks_run - 1) if chunks_run > 1 else 0.0
            if time.perf_counter() - t_start + per_chunk > time_budget_s:
                out_of_time = True
                break
        t_chunk = time.perf_counter()
        carry, metrics = call_grouped(plan, train_program, carry, plan.hparams)
        metrics = jax.device_get(metrics)
        step = (chunk + 1) * settings.chunk_steps
        history.setdefault("step", []).append(np.asarray(step))
        for k, v in metrics.items():
            history.setdefault(k, []).append(np.asarray(v)[: plan.n_configs])
        if chunks_run:
            t_chunks += time.perf_counter() - t_chunk
        if evaluate and step in eval_at and not any(s == step for s, _ in evals):
            evaluate_now(step)
        chunks_run += 1
        bar.update(1)
        loss = metrics.get("loss")
        if loss is not None:
            loss = np.asarray(loss)[: plan.n_configs]
            for i in newly_diverged(loss, diverged):
                tqdm.write(
                    f"sweep: configuration {names[i]} diverged by step {step} (loss "
                    f"{loss[i]}); the other configurations go on",
                    file=sys.stderr,
                )
            finite = loss[np.isfinite(loss)]
            mean = f"{float(np.mean(finite)):.4f}" if finite.size else "nan"
            shown = {"loss": mean, **({"diverged": len(diverged)} if diverged else {})}
            bar.set_postfix(**shown)
        if chunks_run % settings.checkpoint_every == 0 or chunk + 1 == total_chunks:
            save()
    bar.close()
    if out_of_time and evaluate and evaluate_on_stop and history.get("step"):
        last = int(history["step"][-1])
        if not any(s == last for s, _ in evals):
            evaluate_now(last)
    if (stop_after_chunks is not None or out_of_time) and chunks_run:
        save()
    elapsed = time.perf_counter() - t_start
    steps_done = int(history["step"][-1]) if history.get("step") else 0
    result = SweepResult(
        names=names,
        steps=steps_done,
        history={k: np.stack(v) for k, v in history.items()},
        evals=evals,
        carry=carry,
        plan=plan,
    )
    if write_runs and steps_done == settings.steps:
        write_run_dirs(out_dir, result, elapsed_s=elapsed)
    return result


def _spec_record_from_json(spec_json: dict) -> dict:
    record = json.loads(json.dumps(spec_json))
    record["settings"] = {
        k: v
        for k, v in record.get("settings", {}).items()
        if k not in ("steps", "eval_steps")
    }
    return record


def _write_ratemaps(out_dir: Path, names, step: int, values: dict) -> None:
    import numpy as np

    from mpjax.io import atomic_save_npz

    for i, name in enumerate(names):
        atomic_save_npz(
            out_dir / "runs" / name / f"ratemaps_{step}.npz",
            ratemaps=np.asarray(values["ratemaps"][i], np.float32),
            hex=values["hex"][i],
            square=values["square"][i],
            step=np.asarray(step),
        )


def config_state(result: SweepResult, index: int):
    """Unpadded ``TrainState`` of configuration ``index`` (a slice of the carry)."""
    import jax

    from mpjax.pi import step

    plan = result.plan
    state = jax.tree_util.tree_map(lambda x: x[index], result.carry.state)
    like = jax.eval_shape(
        lambda: step.init_train_state(
            jax.random.key(0), plan.own_cfgs[index], plan.own_hparams[index]
        )
    )
    return unpad_tree(state, like)


def run_record(plan: SweepPlan, index: int, steps: int) -> dict:
    """``config.json`` of configuration ``index`` in ``mpjax pi train``'s format.

    So ``mpjax.pi.load_run(SWEEP_DIR/runs/NAME)`` loads a sweep configuration like any
    single run (and ``mpjax pi train --resume`` could continue it); the sweep's own
    record is added under ``"sweep"``.
    """
    import jax

    from mpjax.config import from_dict, to_dict
    from mpjax.pi import train

    config = plan.spec.configs[index]
    settings = plan.spec.settings
    fields = {f.name for f in dataclasses.fields(train.TrainSettings)}
    values = {
        "variant": config["variant"],
        "steps": steps,
        "batch_size": settings.batch_size,
        "seed": config["seed"],
        "chunk_steps": settings.chunk_steps,
        "checkpoint_every": settings.checkpoint_every,
        **{k: config[k] for k in HPARAM_AXES if config.get(k) is not None},
    }
    run_settings = from_dict(
        train.TrainSettings, {k: v for k, v in values.items() if k in fields}
    )
    run = train.RunConfig(
        train=run_settings, model=plan.own_cfgs[index], trajectory=plan.traj_cfg
    )
    hparams = jax.device_get(_cast_floats(plan.own_hparams[index], "float32"))
    record = train.config_record(run, hparams)
    record["sweep"] = {
        "config": dict(config),
        "settings": to_dict(settings),
        "index": index,
        "padded_to": {"n_hidden": plan.cfg.n_hidden, "n_place": plan.cfg.n_place},
    }
    return record


def write_run_dirs(
    out_dir: str | Path, result: SweepResult, elapsed_s: float = math.nan
):
    """One run directory per configuration plus ``sweep.csv`` (all atomic)."""
    import jax
    import numpy as np

    from mpjax.io import atomic_write_json, atomic_write_text, save_checkpoint

    out_dir = Path(out_dir)
    plan = result.plan
    rows = []
    for i, name in enumerate(result.names):
        run = out_dir / "runs" / name
        config = plan.spec.configs[i]
        state = jax.device_get(config_state(result, i))
        record = run_record(plan, i, result.steps)
        atomic_write_json(run / "config.json", record)
        save_checkpoint(run / "checkpoint.npz", state)
        buffer = io.StringIO()
        keys = [k for k in result.history if k != "step"]
        writer = csv.writer(buffer)
        writer.writerow(["step", *keys])
        for j, step in enumerate(result.history["step"]):
            writer.writerow(
                [int(step), *(f"{float(result.history[k][j][i]):.6g}" for k in keys)]
            )
        atomic_write_text(run / "metrics.csv", buffer.getvalue())
        evals = []
        for step, values in result.evals:
            entry = {
                "step": step,
                "error_cm": float(values["error_cm"][i]),
                "error_cm_t": np.asarray(values["error_cm_t"][i]).tolist(),
            }
            entry.update(summarise_gridness(values["hex"][i], values["square"][i]))
            evals.append(entry)
        atomic_write_json(run / "eval.json", {"evals": evals})
        row = {
            "name": name,
            **{k: config.get(k) for k in sorted(config)},
            "steps": result.steps,
        }
        for k in keys:
            row[f"final_{k}"] = float(result.history[k][-1][i])
        if evals:
            row.update(
                {k: v for k, v in evals[-1].items() if k not in ("step", "error_cm_t")}
            )
        rows.append(row)
    fields = list(dict.fromkeys(k for r in rows for k in r))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    for r in rows:
        writer.writerow(
            {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()}
        )
    atomic_write_text(out_dir / "sweep.csv", buffer.getvalue())
    atomic_write_json(
        out_dir / "summary.json",
        {
            "steps": result.steps,
            "n_configs": plan.n_configs,
            "n_devices": int(plan.mesh.devices.size),
            "device": str(jax.devices()[0].device_kind),
            "elapsed_s": elapsed_s,
        },
    )


# ------------------------------------------------------------------------------- CLI


def register_sweep(pi_subparsers) -> None:
    """Add ``mpjax pi sweep`` to the ``mpjax pi`` sub-parsers (from mpjax.pi.cli)."""
    parser = pi_subparsers.add_parser(
        "sweep",
        help="train a grid of PI configurations as one compiled, sharded program",
        description=(
            "Train every configuration of a sweep spec (TOML and/or --axis) as one "
            "jitted, vmapped program sharded over all visible devices. Writes "
            "SWEEP_DIR/runs/NAME/ "
            "per configuration and SWEEP_DIR/sweep.csv."
        ),
    )
    parser.add_argument(
        "spec", nargs="?", default=None, help="sweep spec TOML (optional)"
    )
    parser.add_argument("--out", required=True, help="sweep directory")
    parser.add_argument(
        "--axis",
        action="append",
        default=[],
        metavar="NAME=V1,V2",
        help="add/replace a sweep axis (variant, seed, alpha, tau_s, threshold_init, "
        "surrogate_slope, learning_rate, weight_decay|lambda_pi, n_hidden, n_place)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a setting (steps, batch_size, chunk_steps, ...) or a base "
        "axis value",
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="training steps per config"
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue a stopped sweep"
    )
    parser.add_argument(
        "--devices", type=int, default=None, help="devices to shard over"
    )
    parser.add_argument(
        "--config-group",
        type=int,
        default=None,
        metavar="N",
        help="run the program on N configurations at a time (bounds device memory)",
    )
    parser.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop before exceeding this training time (resumable with --resume)",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="CPU check: hidden 256/128 -> 16/8, cells 400..3600 -> 9..36, 40 steps "
        "in chunks of 20, batch 16",
    )
    parser.set_defaults(func=_sweep_command)


# Paper sizes -> CPU smoke sizes (keeps the ordering of the paper's grid).
SMOKE_HIDDEN = {256: 16, 128: 8}
SMOKE_PLACE = {400: 9, 900: 16, 1600: 25, 3600: 36}


def smoke_spec(spec: SweepSpec) -> SweepSpec:
    """Shrink a spec to CPU-smoke sizes (hidden/cell axes are capped, not dropped)."""
    settings = dataclasses.replace(
        spec.settings,
        steps=40,
        chunk_steps=20,
        batch_size=16,
        eval_trajectories=32,
        ratemap_bins=12,
        eval_steps=tuple(s for s in (20,) if s <= 40),
    )
    configs = []
    seen = set()
    for c in spec.configs:
        c = dict(c)
        c["n_hidden"] = SMOKE_HIDDEN.get(c["n_hidden"], min(c["n_hidden"], 16))
        c["n_place"] = SMOKE_PLACE.get(c["n_place"], min(c["n_place"], 36))
        key = repr(sorted(c.items()))
        if key not in seen:
            seen.add(key)
            configs.append(c)
    return SweepSpec(settings=settings, configs=tuple(configs))


def _sweep_command(args) -> int:
    axes = [parse_axis_arg(a) for a in args.axis]
    sets = [parse_set_arg(s) for s in args.set]
    if args.steps is not None:
        require(args.steps >= 1, f"--steps must be >= 1, got {args.steps}")
        sets.append(("steps", str(args.steps)))
    spec = load_spec(args.spec, axes=axes, sets=sets)
    if args.smoke:
        spec = smoke_spec(spec)
    if args.time_budget is not None:
        require(
            args.time_budget >= 0,
            f"--time-budget must be >= 0 seconds, got {args.time_budget}",
        )
    result = run_sweep(
        spec,
        args.out,
        resume=args.resume,
        n_devices=args.devices,
        time_budget_s=args.time_budget,
        config_group=args.config_group,
    )
    print(
        f"sweep: {result.plan.n_configs} configurations, {result.steps} steps "
        f"-> {args.out}"
    )
    if result.evals:
        step, values = result.evals[-1]
        print(f"| config | test error (cm) @ {step} |")
        print("| --- | --- |")
        for i, name in enumerate(result.names):
            print(f"| {name} | {float(values['error_cm'][i]):.2f} |")
    return 0
