"""The compiled sweep program: ``jit(vmap(train_chunk))`` over configurations.

Variants are data (0/1 hparam arrays) and shapes are padded
(:mod:`mpjax.pi.sweep.padding`), so every configuration is a row of the same
program. Every chunk has the same length, so the program is traced once however
many configurations and chunks there are (:data:`TRACE_COUNTS` counts traces; a test
checks it). Inputs and outputs are sharded over the plan's configuration mesh and
the carry is donated (off CPU).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mpjax.motion.trajectory import sample_trajectories
from mpjax.pi import step, train
from mpjax.pi.sweep.padding import cast_floats, pad_tree
from mpjax.pi.sweep.plan import SweepPlan, config_sharding, padded_list

# Python-side trace counters (incremented while JAX traces; a test checks compile-once).
TRACE_COUNTS = {"train": 0, "eval": 0}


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
    init_key, data_key = train.run_keys(seed)
    state = cast_floats(step.init_train_state(init_key, own_cfg, own_hparams), dtype)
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
    of = jnp.asarray(group_of, jnp.int32)
    rep = jnp.asarray(group_rep, jnp.int32)
    keys = carry.key[rep]  # [G]

    def sample(index):  # the groups' batches, not yet gathered per configuration
        step_keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, index)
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
    donate = (0,) if mesh.devices.flat[0].platform != "cpu" else ()
    return jax.jit(
        program, in_shardings=sharding, out_shardings=sharding, donate_argnums=donate
    )


def batch_groups(plan: SweepPlan) -> tuple[tuple, tuple]:
    """``(group_of [n_total], group_rep [G])``: configs sharing a seed."""
    groups: list = []
    group_of, group_rep = [], []
    for i, c in enumerate(padded_list(plan, plan.spec.configs)):
        key = c["seed"]
        if key not in groups:
            groups.append(key)
            group_rep.append(i)
        group_of.append(groups.index(key))
    return tuple(group_of), tuple(group_rep)


def make_train_program(plan: SweepPlan, n_steps: int | None = None):
    """The compiled sweep chunk ``(carry[C], hparams[C]) -> (carry[C], metrics[C])``.

    :func:`shared_sweep_chunk`, which samples trajectories once per seed; when the
    plan runs configurations in groups or no two configurations share a batch,
    ``jit(vmap(sweep_chunk))``. Cached per
    (config, sizes, mesh, layout), so every chunk and every sweep of the same shapes
    in a process reuses one compilation (``TRACE_COUNTS["train"]`` counts traces).
    """
    settings = plan.spec.settings
    n_steps = settings.chunk_steps if n_steps is None else n_steps
    layout = batch_groups(plan) if plan.group is None else None
    if layout is not None and len(layout[1]) == plan.n_total:
        layout = None  # nothing to share: every configuration has its own batch
    return _train_program(
        plan.cfg, plan.traj_cfg, settings.batch_size, n_steps, plan.mesh, layout
    )


@functools.lru_cache(maxsize=1)
def _init_program():
    return jax.jit(init_config_carry, static_argnums=(1, 3, 5))


def call_grouped(plan: SweepPlan, program, *trees):
    """``program(*trees)`` over all configurations, in groups of ``plan.group``.

    Every group has the same size, so the compiled program is reused; outputs are
    concatenated back along the configuration axis and re-sharded.
    """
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
    init = _init_program()
    carries = []
    configs = padded_list(plan, plan.spec.configs)
    own_cfgs = padded_list(plan, plan.own_cfgs)
    own_hp = padded_list(plan, plan.own_hparams)
    for i, config in enumerate(configs):
        hp = jax.tree_util.tree_map(lambda x, i=i: x[i], plan.hparams)
        seed = jnp.asarray(config["seed"], jnp.uint32)
        carries.append(init(seed, own_cfgs[i], own_hp[i], plan.cfg, hp, plan.dtype))
    carry = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *carries)
    return jax.device_put(carry, config_sharding(plan.mesh))
