"""Shared checks of the simulator's recorded streams (imported by the sim tests)."""

import numpy as np


def integrated_steps(velocity, heading, fps: float) -> np.ndarray:
    """World-frame displacement per frame ``[..., T-1, 2]`` from body-frame velocity
    ``[..., T, 2]`` (m/s, forward/left) and heading ``[..., T]`` (rad): the recorded
    ego-motion must integrate to ``diff(position)``."""
    c, s = np.cos(heading[..., :-1]), np.sin(heading[..., :-1])
    forward, left = velocity[..., :-1, 0], velocity[..., :-1, 1]
    return np.stack([c * forward - s * left, s * forward + c * left], -1) / fps
