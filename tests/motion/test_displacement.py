"""Window displacements: the midpoint-rule ego-motion displacements in the first
frame's egocentric frame, and the true path in the same frame."""

import jax.numpy as jnp
import numpy as np

from mpjax.motion.displacement import window_displacements


def test_window_displacements_are_the_constraint_frame():
    """The PI inputs are the midpoint-rule displacements in the first frame's
    egocentric frame; for a path integrated by the same rule they sum to the target."""
    rng = np.random.default_rng(2)
    n, frames, dt = 3, 9, 0.1
    velocity = np.stack(
        [
            rng.uniform(0.3, 0.6, (n, frames)),
            rng.normal(0, 0.05, (n, frames)),
            rng.normal(0, 1.0, (n, frames)),
        ],
        -1,
    )
    time = np.tile(np.arange(frames) * dt, (n, 1))
    heading = np.zeros((n, frames))
    position = np.zeros((n, frames, 2))
    heading[:, 0] = rng.uniform(-np.pi, np.pi, n)
    position[:, 0] = rng.uniform(-3, 3, (n, 2))
    for t in range(frames - 1):
        mid = heading[:, t] + 0.5 * velocity[:, t, 2] * dt
        c, s = np.cos(mid), np.sin(mid)
        vx, vy = velocity[:, t, 0], velocity[:, t, 1]
        position[:, t + 1] = position[:, t] + dt * np.stack(
            [c * vx - s * vy, s * vx + c * vy], -1
        )
        heading[:, t + 1] = heading[:, t] + velocity[:, t, 2] * dt
    arrays = [jnp.asarray(a, jnp.float32) for a in (velocity, time, position, heading)]
    displacement, target = window_displacements(*arrays, 0.5, (0.1, -0.2))
    assert displacement.shape == target.shape == (n, frames - 1, 2)
    ego = np.asarray(displacement)
    # first step: forward is +x of the first frame
    yaw0 = 0.5 * velocity[:, 0, 2] * dt
    first = (
        0.5
        * dt
        * np.stack(
            [
                np.cos(yaw0) * velocity[:, 0, 0] - np.sin(yaw0) * velocity[:, 0, 1],
                np.sin(yaw0) * velocity[:, 0, 0] + np.cos(yaw0) * velocity[:, 0, 1],
            ],
            -1,
        )
    )
    np.testing.assert_allclose(ego[:, 0], first, atol=1e-6)
    np.testing.assert_allclose(
        np.cumsum(ego, axis=1) + np.array([0.1, -0.2]), np.asarray(target), atol=1e-5
    )
