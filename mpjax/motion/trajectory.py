"""Simulated rodent trajectories (Raudies & Hasselmo 2012; Banino et al. 2018).

A random walk in a square arena centred at the origin. Each step of ``dt`` seconds:

1. Wall rule: if the agent is within ``border`` metres of the nearest wall and its
   heading points toward that wall (|angle to the wall normal| < pi/2), the wall turn is
   ``sign(a) * (pi/2 - |a|)`` (it makes the heading parallel to the wall), and the
   speed is multiplied by ``wall_slowdown``.
2. Step: the agent moves ``speed * dt`` metres, where ``speed ~ Rayleigh(speed_scale)``
   m/s, along the turned heading (``wall_rule="turn_first"``, the default) or along the
   old one (``"step_first"``, the reference generator of Sorscher et al. 2019). The step
   length is then capped so that the new position stays at least ``margin`` metres
   inside the arena (ray-box intersection). This cap is OUR addition: the reference
   generator leaks about 0.5 % of its points outside the arena.
3. Turn: ``heading += dt * omega`` with ``omega ~ Normal(0, turn_std)`` rad/s, after the
   wall turn (``"step_first"`` adds both after the step). With ``"turn_first"`` the step
   after a wall turn runs exactly along the wall, i.e. along x or y (about 4 % of the
   steps of Sorscher et al.'s task); with ``"step_first"`` it carries the turn noise.

The velocity input is the per-step displacement (metres, world frame), so
``position[0] + cumsum(velocity) == position[1:]`` up to float rounding. Away from walls
the speed ``|velocity| / dt`` is Rayleigh(``speed_scale``) and the heading change
``(heading[t+1] - heading[t]) / dt`` is Normal(0, ``turn_std``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """Static settings of the trajectory generator (paper Supp. Table 4 defaults).

    Attributes:
        arena_size: side length of the square arena, metres (paper: 1.2).
        dt: time step, seconds (paper: 0.1).
        speed_scale: Rayleigh scale of the forward speed, m/s (paper: 0.18).
        turn_mean: mean angular velocity, rad/s (paper: 0).
        turn_std: std of the angular velocity, rad/s (paper: 2.304).
        n_steps: number of velocity steps T per trajectory (paper: 20).
        border: distance to a wall below which the wall rule acts, metres (OUR choice,
            the 0.03 of Raudies & Hasselmo / Sorscher et al.).
        wall_slowdown: speed factor near a wall (OUR choice, 0.25 as in the reference).
        margin: minimal distance kept from the walls, metres (OUR confinement
            guarantee).
        wall_rule: ``"turn_first"`` (step along the wall-turned heading) or
            ``"step_first"`` (step along the old heading, then turn: the reference
            generator's order).
        unroll: static ``lax.scan`` unroll factor (1 = rolled; ``n_steps`` = fully
            unrolled, faster on GPU).
    """

    arena_size: float = 1.2
    dt: float = 0.1
    speed_scale: float = 0.18
    turn_mean: float = 0.0
    turn_std: float = 2.304
    n_steps: int = 20
    border: float = 0.03
    wall_slowdown: float = 0.25
    margin: float = 1e-4
    wall_rule: str = "turn_first"
    unroll: int = 1


WALL_RULES = ("turn_first", "step_first")


class Trajectory(NamedTuple):
    """A batch (or one example, without the leading B) of trajectories.

    Attributes:
        velocity: ``[B, T, 2]`` per-step displacement in metres (world frame).
        position: ``[B, T+1, 2]`` positions in metres, arena centred at the origin.
        heading: ``[B, T+1]`` head direction in radians (unwrapped).
    """

    velocity: jax.Array
    position: jax.Array
    heading: jax.Array


def validate_trajectory_config(cfg: TrajectoryConfig) -> None:
    """Raise :class:`~mpjax.errors.UserError` for impossible settings (host-side)."""
    from mpjax.errors import require

    require(cfg.arena_size > 0, f"arena_size must be positive, got {cfg.arena_size}")
    require(cfg.dt > 0, f"dt must be positive, got {cfg.dt}")
    require(cfg.speed_scale > 0, f"speed_scale must be positive, got {cfg.speed_scale}")
    require(cfg.turn_std >= 0, f"turn_std must be >= 0, got {cfg.turn_std}")
    require(
        isinstance(cfg.n_steps, int) and cfg.n_steps > 0,
        f"n_steps must be a positive integer, got {cfg.n_steps}",
    )
    require(cfg.border >= 0, f"border must be >= 0, got {cfg.border}")
    require(
        0 <= cfg.margin < cfg.arena_size / 2,
        f"margin must be in [0, arena_size/2), got {cfg.margin}",
    )
    require(cfg.unroll >= 1, f"unroll must be >= 1, got {cfg.unroll}")
    require(
        cfg.wall_rule in WALL_RULES,
        f"wall_rule must be one of {WALL_RULES}, got {cfg.wall_rule!r}",
    )


def wall_turn(position: jax.Array, heading: jax.Array, cfg: TrajectoryConfig):
    """The Raudies–Hasselmo wall rule for one agent.

    Args:
        position: ``[2]`` metres.
        heading: ``[]`` radians.
        cfg: trajectory config.

    Returns:
        ``(near_wall, turn)``: a bool scalar (near a wall and heading toward it) and the
        turn angle in radians (0 where not near a wall) that makes the heading parallel
        to it.
    """
    half = cfg.arena_size / 2
    # distances to the walls at +x, +y, -x, -y; their outward normals point at 0, pi/2,
    # pi, 3pi/2
    dists = (
        half - position[0],
        half - position[1],
        half + position[0],
        half + position[1],
    )
    # argmin written elementwise (first wall wins ties, as argmin), so that the whole
    # unrolled walk fuses into few GPU kernels instead of a reduction per step
    nearest_dist, nearest = dists[0], jnp.zeros((), jnp.int32)
    for index in range(1, 4):
        closer = dists[index] < nearest_dist
        nearest_dist = jnp.where(closer, dists[index], nearest_dist)
        nearest = jnp.where(closer, index, nearest)
    normal_angle = nearest.astype(heading.dtype) * (jnp.pi / 2)
    to_wall = jnp.mod(heading - normal_angle + jnp.pi, 2 * jnp.pi) - jnp.pi
    near_wall = (nearest_dist < cfg.border) & (jnp.abs(to_wall) < jnp.pi / 2)
    side = jnp.where(to_wall >= 0, 1.0, -1.0)  # head-on (to_wall = 0) turns left
    turn = jnp.where(near_wall, side * (jnp.pi / 2 - jnp.abs(to_wall)), 0.0)
    return near_wall, turn


def max_step(
    position: jax.Array, direction: jax.Array, cfg: TrajectoryConfig
) -> jax.Array:
    """Longest step (metres) along unit ``direction`` [2] keeping ``margin`` from the
    walls."""
    bound = cfg.arena_size / 2 - cfg.margin
    # per axis: distance to the wall we move toward divided by the direction component
    room = jnp.where(direction > 0, bound - position, bound + position)
    room = jnp.maximum(room, 0.0)
    safe = jnp.abs(direction) > 1e-12
    limits = jnp.where(safe, room / jnp.where(safe, jnp.abs(direction), 1.0), jnp.inf)
    return jnp.minimum(limits[0], limits[1])


def trajectory_step(carry, noise, cfg: TrajectoryConfig):
    """One step of the walk for one agent: ``step(carry, x_t) -> (carry, y_t)``.

    Args:
        carry: ``(position [2], heading [])``.
        noise: ``(speed [], omega [])``: Rayleigh speed (m/s) and angular velocity
            (rad/s).
        cfg: trajectory config.

    Returns:
        ``((new_position, new_heading), (displacement [2], new_position,
        new_heading))``.
    """
    position, heading = carry
    speed, omega = noise
    near_wall, turn = wall_turn(position, heading, cfg)
    speed = jnp.where(near_wall, speed * cfg.wall_slowdown, speed)
    direction_angle = heading + turn if cfg.wall_rule == "turn_first" else heading
    direction = jnp.stack([jnp.cos(direction_angle), jnp.sin(direction_angle)])
    length = jnp.minimum(speed * cfg.dt, max_step(position, direction, cfg))
    displacement = length * direction
    new_position = position + displacement
    new_heading = heading + turn + cfg.dt * omega
    return (new_position, new_heading), (displacement, new_position, new_heading)


def n_uniforms(cfg: TrajectoryConfig) -> int:
    """Uniform numbers one trajectory consumes: start (2), heading (1), speeds and
    turns."""
    return 3 + 2 * cfg.n_steps


def trajectory_from_uniforms(uniforms: jax.Array, cfg: TrajectoryConfig) -> Trajectory:
    """ONE trajectory from ``uniforms [3 + 2 T]`` in (0, 1) (the generator's only
    input).

    Transforms (exact in distribution): start ``(u - 1/2) * 2 bound``, heading
    ``2 pi u``, speed ``speed_scale * sqrt(-2 ln(1 - u))`` (Rayleigh inverse CDF),
    angular velocity ``turn_mean + turn_std * ndtri(u)`` (normal inverse CDF). Drawing
    all randomness with one call keeps the compiled program small (each threefry call
    costs seconds of CPU compile) and the GPU kernel count low.
    """
    n = cfg.n_steps
    bound = cfg.arena_size / 2 - cfg.margin
    start = (uniforms[0:2] - 0.5) * (2 * bound)
    heading0 = 2 * jnp.pi * uniforms[2]
    speeds = cfg.speed_scale * jnp.sqrt(-2.0 * jnp.log1p(-uniforms[3 : 3 + n]))
    omegas = cfg.turn_mean + cfg.turn_std * jax.scipy.special.ndtri(uniforms[3 + n :])

    def step(carry, noise):
        return trajectory_step(carry, noise, cfg)

    _, (velocity, positions, headings) = jax.lax.scan(
        step, (start, heading0), (speeds, omegas), unroll=cfg.unroll
    )
    position = jnp.concatenate([start[None], positions], axis=0)
    heading = jnp.concatenate([heading0[None], headings], axis=0)
    return Trajectory(velocity=velocity, position=position, heading=heading)


def _uniforms(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    # open interval (0, 1): ndtri and log1p stay finite
    tiny = float(jnp.finfo(jnp.float32).eps) / 2
    return jax.random.uniform(key, shape, minval=tiny, maxval=1.0 - tiny)


def sample_trajectory(
    key: jax.Array, cfg: TrajectoryConfig = TrajectoryConfig()
) -> Trajectory:
    """Sample ONE trajectory (vmap it, or use :func:`sample_trajectories` for a batch).

    The start position is uniform in the arena (``margin`` from the walls), the start
    heading uniform in [0, 2 pi).

    Args:
        key: PRNG key.
        cfg: trajectory config.

    Returns:
        :class:`Trajectory`: ``velocity [T, 2]``, ``position [T+1, 2]``, ``heading
        [T+1]``.
    """
    return trajectory_from_uniforms(_uniforms(key, (n_uniforms(cfg),)), cfg)


def sample_trajectories(
    key: jax.Array, cfg: TrajectoryConfig = TrajectoryConfig(), batch_size: int = 200
) -> Trajectory:
    """Sample a batch on device (jittable; ``cfg`` and ``batch_size`` static).

    One uniform draw ``[B, 3 + 2T]`` feeds :func:`trajectory_from_uniforms` vmapped over
    the batch (a different stream than ``vmap(sample_trajectory)`` over split keys, with
    the same distribution).

    Returns:
        :class:`Trajectory` with ``velocity [B, T, 2]``, ``position [B, T+1, 2]``,
        ``heading [B, T+1]``.
    """
    uniforms = _uniforms(key, (batch_size, n_uniforms(cfg)))
    return jax.vmap(trajectory_from_uniforms, in_axes=(0, None))(uniforms, cfg)
