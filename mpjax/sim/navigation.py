"""Random-waypoint navigation on the device: settings, plan arrays and the follower.

The plan (a pool of ``K`` reachable waypoints and, for each, the exact shortest-path
distance field over the scene's grid) is computed once per scene on the host by
:func:`mpjax.sim.planning.make_plan`. On the device (pure JAX, one robot; vmap at the
call site) :func:`nav_step` reads the field of the robot's current goal only at the
cells it needs (no per-robot copies), follows its steepest descent ``lookahead`` metres
ahead (the "carrot") and steers to it: yaw rate proportional to the heading error,
forward speed reduced while turning. A goal is *reached* within ``goal_tolerance``; a
robot whose distance-to-goal has not improved by ``progress_eps`` for ``stuck_time``
seconds is *stuck*. Either way it draws a new random goal from the pool and, since
every field is a plan from anywhere, its new plan starts where it stands: robots are
re-planned, never teleported.

Grid conventions follow :class:`mpjax.sim.scenes.occupancy.Occupancy`: cell
``(iy, ix)``, world ``x = origin_x + (ix + 0.5) * resolution``. Metres, seconds,
radians.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mpjax.errors import require

# 8-connected moves (dy, dx), straight ones first
MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


@dataclasses.dataclass(frozen=True)
class NavConfig:
    """Static navigation settings.

    Attributes:
        robot_radius: free space keeps this distance from non-walkable cells (m).
        n_goals: size of the waypoint pool.
        goal_spacing: minimum distance between pool waypoints (m), relaxed if needed.
        lookahead: distance along the plan of the steering target (m).
        max_forward: forward speed command on straight paths (m/s).
        max_yaw_rate: yaw-rate command limit (rad/s).
        yaw_gain: yaw-rate command per radian of heading error (1/s).
        turn_in_place: heading error (rad) at and above which the forward command is 0.
        goal_tolerance: a goal counts as reached within this distance (m).
        stuck_time: no progress for this long means stuck (s).
        progress_eps: distance-to-goal decrease that counts as progress (m).
        margin_cost: cost multiplier of walkable cells closer than ``robot_radius``
            to an obstacle.
        obstacle_cost: cost multiplier of non-walkable cells.
        min_resolution: finest grid the follower supports (m); it walks at most
            ``lookahead / min_resolution`` cells ahead (a static loop length).
    """

    robot_radius: float = 0.35
    n_goals: int = 64
    goal_spacing: float = 1.0
    lookahead: float = 0.8
    max_forward: float = 0.5
    max_yaw_rate: float = 1.2
    yaw_gain: float = 2.0
    turn_in_place: float = 1.2
    goal_tolerance: float = 0.4
    stuck_time: float = 6.0
    progress_eps: float = 0.15
    margin_cost: float = 20.0
    obstacle_cost: float = 1000.0
    min_resolution: float = 0.05


def validate(cfg: NavConfig) -> None:
    """Raise :class:`UserError` naming the first bad field of ``cfg``."""
    for name in (
        "robot_radius",
        "lookahead",
        "min_resolution",
        "max_forward",
        "max_yaw_rate",
        "yaw_gain",
        "turn_in_place",
        "goal_tolerance",
        "stuck_time",
        "progress_eps",
    ):
        value = getattr(cfg, name)
        require(
            value > 0 and math.isfinite(value), f"nav.{name} must be > 0, got {value}"
        )
    require(cfg.n_goals >= 2, f"nav.n_goals must be >= 2, got {cfg.n_goals}")
    require(
        cfg.goal_spacing >= 0, f"nav.goal_spacing must be >= 0, got {cfg.goal_spacing}"
    )
    require(
        1.0 <= cfg.margin_cost <= cfg.obstacle_cost,
        f"nav: need 1 <= margin_cost <= obstacle_cost, got {cfg.margin_cost}, "
        f"{cfg.obstacle_cost}",
    )


class NavPlan(NamedTuple):
    """Device-side plan of a scene (arrays only, so it passes through jit).

    Attributes:
        fields: float32 ``[K, ny, nx]``: cost-weighted distance (m) to each goal.
        goal_xy: float32 ``[K, 2]``: the goals' world positions (m).
        origin: float32 ``[2]``: world (x, y) of the grid's lower-left corner (m).
        resolution: float32 ``[]``: cell size (m).
    """

    fields: object
    goal_xy: object
    origin: object
    resolution: object


class NavState(NamedTuple):
    """Navigation state of one robot (all scalars).

    Attributes:
        goal: int32: index of the current goal in the pool.
        best: float32: smallest distance-to-goal seen since the goal was set (m).
        since_progress: float32: time since ``best`` last improved (s).
        reached: int32: goals reached so far.
        replans: int32: times the robot was stuck and re-planned.
    """

    goal: object
    best: object
    since_progress: object
    reached: object
    replans: object


def nav_init(key, plan: NavPlan) -> NavState:
    """Initial state of one robot: a random first goal."""
    n_goals = plan.goal_xy.shape[0]
    return NavState(
        goal=jax.random.randint(key, (), 0, n_goals, dtype=jnp.int32),
        best=jnp.asarray(jnp.inf, jnp.float32),
        since_progress=jnp.zeros((), jnp.float32),
        reached=jnp.zeros((), jnp.int32),
        replans=jnp.zeros((), jnp.int32),
    )


def _cell(plan: NavPlan, position):
    _, ny, nx = plan.fields.shape
    ij = jnp.floor((position - plan.origin) / plan.resolution).astype(jnp.int32)
    return jnp.clip(ij[1], 0, ny - 1), jnp.clip(ij[0], 0, nx - 1)


def _field_at(plan: NavPlan, goal, iy, ix):
    _, ny, nx = plan.fields.shape
    iy = jnp.clip(iy, 0, ny - 1)
    ix = jnp.clip(ix, 0, nx - 1)
    return plan.fields.reshape(-1)[(goal * ny + iy) * nx + ix]


def carrot(plan: NavPlan, goal, position, lookahead: float, max_hops: int = 16):
    """Steering target: the cell ``lookahead`` m down the steepest descent of the field.

    Args:
        plan: the shared plan. goal: int32 goal index. position: ``[2]`` (m).
        lookahead: distance ahead (m); at most ``max_hops`` cells are walked.

    Returns:
        ``(target [2] (m), distance_to_goal [] (m, field value at position))``.
    """
    iy, ix = _cell(plan, position)
    here = _field_at(plan, goal, iy, ix)
    moves = jnp.asarray(MOVES, jnp.int32)  # [8, 2]
    n_hops = jnp.ceil(lookahead / plan.resolution)

    def hop(k, carry):
        iy, ix, value = carry
        ny_ = iy + moves[:, 0]
        nx_ = ix + moves[:, 1]
        vals = _field_at(plan, goal, ny_, nx_)  # [8] (clipped at the border)
        best = jnp.argmin(vals)
        better = (vals[best] < value) & (k < n_hops)
        return (
            jnp.where(better, ny_[best], iy),
            jnp.where(better, nx_[best], ix),
            jnp.where(better, vals[best], value),
        )

    iy, ix, _ = jax.lax.fori_loop(0, max_hops, hop, (iy, ix, here))
    _, ny, nx = plan.fields.shape
    iy, ix = jnp.clip(iy, 0, ny - 1), jnp.clip(ix, 0, nx - 1)
    cell = jnp.stack([ix, iy]).astype(jnp.float32)
    target = plan.origin + (cell + 0.5) * plan.resolution
    goal_xy = plan.goal_xy[goal]
    # close to the goal, aim at the goal itself
    near = jnp.sum((goal_xy - position) ** 2) < lookahead**2
    return jnp.where(near, goal_xy, target), here


def steer(position, heading, target, cfg: NavConfig):
    """Command ``[2]`` (forward m/s, yaw rate rad/s) turning towards ``target``."""
    delta = target - position
    bearing = jnp.arctan2(delta[1], delta[0])
    error = jnp.mod(bearing - heading + jnp.pi, 2 * jnp.pi) - jnp.pi
    yaw = jnp.clip(cfg.yaw_gain * error, -cfg.max_yaw_rate, cfg.max_yaw_rate)
    forward = cfg.max_forward * jnp.clip(
        1.0 - jnp.abs(error) / cfg.turn_in_place, 0.0, 1.0
    )
    return jnp.stack([forward, yaw]).astype(jnp.float32)


def nav_step(
    key, state: NavState, position, heading, plan: NavPlan, cfg: NavConfig, dt: float
):
    """One navigation decision for ONE robot (vmap at the call site).

    Args:
        key: PRNG key (used when a new goal is drawn).
        state: :class:`NavState`.
        position: ``[2]`` world position (m). heading: ``[]`` yaw (rad).
        plan: :class:`NavPlan` (shared by all robots).
        cfg: static settings.
        dt: time since the last call (s).

    Returns:
        ``(state, command)``: the new state and ``[2]`` (forward m/s, yaw rate rad/s).
    """
    n_goals = plan.goal_xy.shape[0]
    max_hops = int(math.ceil(cfg.lookahead / cfg.min_resolution))
    target, here = carrot(plan, state.goal, position, cfg.lookahead, max_hops)
    improved = (here < state.best - cfg.progress_eps) | ~jnp.isfinite(state.best)
    best = jnp.where(improved, here, state.best)
    since = jnp.where(improved, 0.0, state.since_progress + dt)
    reached = (
        jnp.sum((plan.goal_xy[state.goal] - position) ** 2) < cfg.goal_tolerance**2
    )
    stuck = (since > cfg.stuck_time) & ~reached
    change = reached | stuck
    draw = jax.random.randint(key, (), 0, n_goals - 1, dtype=jnp.int32)
    new_goal = draw + (draw >= state.goal).astype(jnp.int32)  # any goal but this one
    goal = jnp.where(change, new_goal, state.goal)
    command = steer(position, heading, target, cfg)
    new_state = NavState(
        goal=goal.astype(jnp.int32),
        best=jnp.where(change, jnp.inf, best).astype(jnp.float32),
        since_progress=jnp.where(change, 0.0, since).astype(jnp.float32),
        reached=state.reached + reached.astype(jnp.int32),
        replans=state.replans + stuck.astype(jnp.int32),
    )
    return new_state, command
