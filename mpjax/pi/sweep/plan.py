"""A sweep's plan, built on the host from a :class:`~mpjax.pi.sweep.spec.SweepSpec`:
the padded static config, every configuration's own and padded hyperparameters
stacked over a leading configuration axis, and the 1-D device mesh that axis is
sharded over (``NamedSharding(mesh, P("config"))``; the number of configurations is
padded to a multiple of the device count with copies that are discarded).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.config import from_dict
from mpjax.errors import require
from mpjax.motion.trajectory import TrajectoryConfig, validate_trajectory_config
from mpjax.pi import model
from mpjax.pi.sweep.padding import cast_floats, pad_hparams
from mpjax.pi.sweep.spec import HPARAM_AXES, SweepSpec

CONFIG_AXIS = "config"


class SweepPlan(NamedTuple):
    """What the compiled program needs, built on the host from a :class:`SweepSpec`.

    Attributes:
        spec: the sweep spec.
        cfg: padded ``PIConfig`` (largest hidden size and place-cell count), resolved
            for the mesh's backend (:func:`mpjax.pi.model.resolve`); static.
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


def pi_config(n_hidden: int, n_place: int, overrides: dict) -> model.PIConfig:
    """The ``PIConfig`` of ``settings.model`` overrides at the given sizes."""
    for key in ("n_hidden", "n_place"):
        require(
            key not in overrides, f"settings.model.{key} is a sweep axis, set it there"
        )
    base = from_dict(model.PIConfig, overrides, where="settings.model.")
    return dataclasses.replace(base, n_hidden=n_hidden, n_place=n_place)


def config_hparams(config: dict, spec: SweepSpec, traj_cfg):
    """Unpadded ``(PIConfig, PIHparams)`` of one configuration (axis dict).

    The centres are the configuration's own lattice over the arena of ``traj_cfg``.
    """
    cfg = pi_config(config["n_hidden"], config["n_place"], spec.settings.model)
    model.validate_config(cfg)
    overrides = {k: config[k] for k in HPARAM_AXES if config.get(k) is not None}
    hparams = model.hparams_for_variant(
        config["variant"], cfg, arena_size=traj_cfg.arena_size, **overrides
    )
    return cfg, hparams


def make_mesh(n_devices: int | None = None):
    """1-D mesh ``"config"`` over the first ``n_devices`` devices (default: all)."""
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
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(CONFIG_AXIS))


def padded_list(plan: SweepPlan, items) -> list:
    """``items`` (one per real configuration) with the last repeated for the
    discarded copies, ``plan.n_total`` in all."""
    items = list(items)
    return items + [items[-1]] * (plan.n_total - plan.n_configs)


def plan_sweep(
    spec: SweepSpec,
    n_devices: int | None = None,
    dtype: Any = None,
    config_group: int | None = None,
) -> SweepPlan:
    """Build the padded, stacked hyperparameters of a spec (validated by
    :func:`mpjax.pi.sweep.spec.build_spec`).

    Args:
        spec: the sweep.
        n_devices: devices of the configuration mesh (default: all visible).
        dtype: float dtype of hparams and training state (default: the model's float32;
            tests use ``float64`` under ``jax.enable_x64``).
        config_group: run the compiled program on groups of this many configurations
            one after another (bounds device memory; same compiled program for every
            group). A multiple of the device count; None = all at once.
    """
    traj_cfg = from_dict(
        TrajectoryConfig, spec.settings.trajectory, where="settings.trajectory."
    )
    validate_trajectory_config(traj_cfg)
    n_hidden = max(c["n_hidden"] for c in spec.configs)
    n_place = max(c["n_place"] for c in spec.configs)
    mesh = make_mesh(n_devices)
    platform = mesh.devices.flat[0].platform
    cfg = pi_config(n_hidden, n_place, spec.settings.model)
    cfg = model.resolve(cfg, platform, traj_cfg.arena_size)
    own_cfgs, own_hparams, padded = [], [], []
    for c in spec.configs:
        own_cfg, hp = config_hparams(c, spec, traj_cfg)
        hp = cast_floats(hp, dtype)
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
