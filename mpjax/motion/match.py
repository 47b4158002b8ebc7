"""Per-step speed and turn-rate statistics of planar displacement streams, and a
:class:`~mpjax.motion.trajectory.TrajectoryConfig` whose walk matches them.

A stream is ``displacement [..., T, 2]`` (metres per step, any frame: both statistics
are rotation invariant) with step durations ``dt [..., T]`` (s). For step ``t``:

    speed_t     = |d_t| / dt_t                                              (m/s)
    turn_rate_t = wrap(angle(d_{t+1}) - angle(d_t)) / dt_{t+1}              (rad/s)

the quantities the trajectory generator draws (Rayleigh speed, Normal angular
velocity). A turn is counted only where both steps move more than ``min_speed`` (the
direction of a standing step is undefined). The same function measures the robot's
stream and the pretraining walk, so their histograms compare like with like.

Matching (host side): ``speed_scale`` is set so that the Rayleigh mean
``speed_scale sqrt(pi / 2)`` equals the measured mean speed; ``turn_mean`` and
``turn_std`` are the median and the robust standard deviation ``1.4826 MAD`` of the
turn rate (the plain standard deviation is dominated by slow steps, whose direction is
nearly undefined, and by the generator's own wall turns: measured on the paper's walk it
gives 2.85 rad/s for ``turn_std = 2.304``, the robust one 2.25); ``dt`` is the stream's
median step duration. Everything else (arena, walls, ``n_steps``) is kept.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require
from mpjax.motion.trajectory import TrajectoryConfig, sample_trajectories


class StepKinematics(NamedTuple):
    """Per-step kinematics of streams ``[..., T, 2]``.

    Attributes:
        speed: ``[..., T]`` m/s.
        turn_rate: ``[..., T-1]`` rad/s between consecutive steps.
        turn_valid: ``[..., T-1]`` 1 where both steps move (else the turn is 0).
    """

    speed: jax.Array
    turn_rate: jax.Array
    turn_valid: jax.Array


def step_kinematics(
    displacement: jax.Array, dt: jax.Array, min_speed: float = 0.02
) -> StepKinematics:
    """:class:`StepKinematics` of ``displacement [..., T, 2]`` (m) with step durations
    ``dt [..., T]`` (s); ``min_speed`` (m/s) separates moving from standing steps."""
    speed = jnp.linalg.norm(displacement, axis=-1) / dt
    angle = jnp.arctan2(displacement[..., 1], displacement[..., 0])
    turn = jnp.mod(angle[..., 1:] - angle[..., :-1] + jnp.pi, 2 * jnp.pi) - jnp.pi
    valid = (speed[..., 1:] > min_speed) & (speed[..., :-1] > min_speed)
    turn_rate = jnp.where(valid, turn / dt[..., 1:], 0.0)
    return StepKinematics(speed, turn_rate, valid.astype(displacement.dtype))


@dataclasses.dataclass(frozen=True)
class MotionStats:
    """Summary of a stream's kinematics (host floats, JSON-ready via ``asdict``).

    Attributes:
        dt: median step duration (s).
        speed_mean, speed_std: per-step speed (m/s).
        speed_p05, speed_p50, speed_p95: speed percentiles (m/s).
        turn_mean, turn_std: turn rate over moving steps (rad/s).
        turn_median, turn_robust_std: its median and ``1.4826 MAD`` (rad/s).
        n_steps: steps measured; n_turns: turns measured.
    """

    dt: float
    speed_mean: float
    speed_std: float
    speed_p05: float
    speed_p50: float
    speed_p95: float
    turn_mean: float
    turn_std: float
    turn_median: float
    turn_robust_std: float
    n_steps: int
    n_turns: int


def motion_stats(kinematics: StepKinematics, dt) -> MotionStats:
    """:class:`MotionStats` of :func:`step_kinematics`' output (host side)."""
    speed = np.asarray(kinematics.speed, np.float64).ravel()
    valid = np.asarray(kinematics.turn_valid).ravel() > 0
    turn = np.asarray(kinematics.turn_rate, np.float64).ravel()[valid]
    require(speed.size > 0, "no steps to measure")
    require(turn.size > 1, "fewer than two moving steps: no turn rates to measure")
    p05, p50, p95 = np.percentile(speed, [5, 50, 95])
    median = float(np.median(turn))
    return MotionStats(
        dt=round(float(np.median(np.asarray(dt, np.float64))), 6),  # float32 times
        speed_mean=float(speed.mean()),
        speed_std=float(speed.std()),
        speed_p05=float(p05),
        speed_p50=float(p50),
        speed_p95=float(p95),
        turn_mean=float(turn.mean()),
        turn_std=float(turn.std()),
        turn_median=median,
        turn_robust_std=float(1.4826 * np.median(np.abs(turn - median))),
        n_steps=int(speed.size),
        n_turns=int(turn.size),
    )


def matched_trajectory_config(
    stats: MotionStats, base: TrajectoryConfig | None = None
) -> TrajectoryConfig:
    """``base`` with ``dt``, ``speed_scale``, ``turn_mean`` and ``turn_std`` set from
    ``stats`` (see the module docstring); ``base`` defaults to the paper's."""
    require(
        stats.speed_mean > 0 and stats.dt > 0,
        f"cannot match a stream that does not move (mean speed {stats.speed_mean} m/s)",
    )
    return dataclasses.replace(
        TrajectoryConfig() if base is None else base,
        dt=stats.dt,
        speed_scale=stats.speed_mean / math.sqrt(math.pi / 2),
        turn_mean=stats.turn_median,
        turn_std=stats.turn_robust_std,
    )


@partial(jax.jit, static_argnames=("cfg", "n_trajectories"))
def pretraining_kinematics(
    key: jax.Array, cfg: TrajectoryConfig, n_trajectories: int = 2000
) -> StepKinematics:
    """:func:`step_kinematics` of ``n_trajectories`` walks of the generator ``cfg``
    (the distribution a PI pretrained with ``cfg`` saw)."""
    traj = sample_trajectories(key, cfg, n_trajectories)
    dt = jnp.full(traj.velocity.shape[:-1], cfg.dt, traj.velocity.dtype)
    return step_kinematics(traj.velocity, dt)
