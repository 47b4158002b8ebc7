"""Per-step displacements of a robot's ego-motion stream and its true path, in the
egocentric frame of a window's first frame.

Velocities from the robot: ``velocity[t] = [v_fwd, v_lat, yaw_rate]`` (body frame,
m/s and rad/s) sampled at frame ``t`` drives the interval ``t -> t+1`` of length
``dt_t = time[t+1] - time[t]``. The heading is integrated from 0 at the window start,
``psi_{t+1} = psi_t + yaw_rate_t dt_t``, and the displacement of the interval is
``R(psi_t + yaw_rate_t dt_t / 2) [v_fwd_t, v_lat_t] dt_t`` (midpoint rule), in the
egocentric frame of the window's first frame (x = forward at frame 1). It is multiplied
by ``scale`` (dimensionless) to convert robot metres into a PI's arena units
(``scale = 1`` keeps metres). The true path uses the same frame and scale:
``scale * R(-heading_1) (position_t - position_1)``.

Written for one window (``[T, ...]``); :func:`window_displacements` vmaps both over a
batch of windows.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def rotation(angle: jax.Array) -> jax.Array:
    """``[2, 2]`` rotation matrix by ``angle`` (rad), counter-clockwise."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


def ego_displacements(
    velocity: jax.Array, time: jax.Array, scale: float | jax.Array = 1.0
) -> jax.Array:
    """Per-step displacements of one window in the first frame's egocentric frame.

    Args:
        velocity: ``[T, 3]`` body frame ``[v_fwd, v_lat, yaw_rate]`` (m/s, m/s, rad/s).
        time: ``[T]`` frame times (s).
        scale: robot metres -> PI arena units.

    Returns:
        ``[T-1, 2]`` displacement of each interval ``t -> t+1`` (PI units), see the
        module docstring for the integration rule.
    """
    dt = time[1:] - time[:-1]  # [T-1]
    yaw = velocity[:-1, 2] * dt  # [T-1] heading change of each interval
    heading = jnp.concatenate([jnp.zeros((1,), yaw.dtype), jnp.cumsum(yaw)[:-1]])
    mid = heading + 0.5 * yaw  # [T-1]
    body = velocity[:-1, :2] * dt[:, None]  # [T-1, 2]
    cos, sin = jnp.cos(mid), jnp.sin(mid)
    world = jnp.stack(
        [cos * body[:, 0] - sin * body[:, 1], sin * body[:, 0] + cos * body[:, 1]],
        axis=-1,
    )
    return world * scale


def true_displacements(
    position: jax.Array, heading: jax.Array, scale: float | jax.Array = 1.0
) -> jax.Array:
    """True positions of frames ``2..T`` relative to frame 1, in its egocentric frame.

    Args:
        position: ``[T, 2]`` world positions (m).
        heading: ``[T]`` world headings (rad).
        scale: robot metres -> PI arena units.

    Returns:
        ``[T-1, 2]`` ``scale * R(-heading_1) (position_t - position_1)``.
    """
    rel = position[1:] - position[:1]  # [T-1, 2]
    rot = rotation(-heading[0])  # [2, 2]
    return jnp.einsum("ij,tj->ti", rot, rel) * scale


@partial(jax.jit, static_argnames=("scale", "origin"))
def window_displacements(
    velocity: jax.Array,
    time: jax.Array,
    position: jax.Array,
    heading: jax.Array,
    scale: float,
    origin: tuple[float, float],
) -> tuple[jax.Array, jax.Array]:
    """PI inputs and targets of windows ``[N, L+1, ...]`` (jitted).

    Args:
        velocity: ``[N, L+1, 3]`` body-frame velocities.
        time: ``[N, L+1]`` frame times (s).
        position: ``[N, L+1, 2]`` world positions (m).
        heading: ``[N, L+1]`` world headings (rad).
        scale: robot metres -> PI arena units.
        origin: the start ``pos_1`` in PI arena coordinates.

    Returns:
        ``(displacement [N, L, 2], target [N, L, 2])`` in PI units, ``target`` the
        true position after each step (``origin`` + true displacement).
    """
    start = jnp.asarray(origin, jnp.float32)
    displacement = jax.vmap(ego_displacements, in_axes=(0, 0, None))(
        velocity, time, scale
    )
    target = jax.vmap(true_displacements, in_axes=(0, 0, None))(
        position, heading, scale
    )
    return displacement, target + start[None, None, :]
