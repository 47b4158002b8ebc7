"""Synthetic robot trajectories and frames for the PC tests (see conftest.py).

A robot drives smooth random curves (forward 0.3 m/s, smooth yaw rate) in a 1 m box;
its 16 x 16 frame is a panorama of coloured stripes seen at its heading, brightened by
its x position and tinted by its y position, so both the next frame and the position are
predictable from the past. Positions integrate the velocities with the same midpoint
rule as ``mpjax.pc.constraint.ego_displacements``.
"""

import numpy as np


def synthetic_trajectories(robots: int, steps: int, seed: int = 0, dt: float = 0.1):
    rng = np.random.default_rng(seed)
    velocity = np.zeros((robots, steps, 3), np.float32)
    position = np.zeros((robots, steps, 2), np.float64)
    heading = np.zeros((robots, steps), np.float64)
    time = np.tile(np.arange(steps) * dt, (robots, 1))
    position[:, 0] = rng.uniform(-0.3, 0.3, (robots, 2))
    heading[:, 0] = rng.uniform(-np.pi, np.pi, robots)
    yaw = np.zeros(robots)
    for t in range(steps):
        yaw = 0.9 * yaw + rng.normal(0.0, 0.6, robots)
        # steer back towards the centre when far out
        to_centre = np.arctan2(-position[:, t, 1], -position[:, t, 0]) - heading[:, t]
        to_centre = (to_centre + np.pi) % (2 * np.pi) - np.pi
        far = np.linalg.norm(position[:, t], axis=-1) > 0.4
        yaw_t = np.where(far, 2.0 * to_centre, yaw)
        velocity[:, t] = np.stack([np.full(robots, 0.3), np.zeros(robots), yaw_t], -1)
        if t + 1 < steps:
            mid = heading[:, t] + 0.5 * yaw_t * dt
            step = 0.3 * dt * np.stack([np.cos(mid), np.sin(mid)], -1)
            position[:, t + 1] = position[:, t] + step
            heading[:, t + 1] = heading[:, t] + yaw_t * dt
    return (
        velocity,
        position.astype(np.float32),
        heading.astype(np.float32),
        time.astype(np.float32),
    )


def render(position, heading, size: int = 16):
    cols = np.arange(size) / size * (np.pi / 2) - np.pi / 4  # 90 deg field of view
    angle = heading[..., None] + cols  # [..., W]
    base = np.stack(
        [
            0.5 + 0.5 * np.sin(3 * angle),
            0.5 + 0.5 * np.sin(2 * angle + 1),
            0.5 + 0.5 * np.cos(angle),
        ],
        -1,
    )  # [..., W, 3]
    rows = np.linspace(0.6, 1.0, size)[:, None, None]
    bright = (0.6 + 0.4 * np.clip(position[..., 0] + 0.5, 0, 1))[..., None, None, None]
    tint = np.clip(position[..., 1] + 0.5, 0, 1)[..., None, None, None]
    img = base[..., None, :, :] * rows * bright
    img = img * np.array([1.0, 1.0, 0.5]) + np.array([0.0, 0.0, 0.5]) * tint
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def tiny_train_config(**changes):
    """The tests' tiny PC training config (16 px, 64 cells, windows of 5 frames, the
    smoke optimizer: SGD 0.1 diverges on so small a model in standardised pixels); all
    PC tests share this architecture so the jitted init compiles once."""
    import dataclasses

    from mpjax.pc import config, model, train

    cfg = train.TrainConfig(
        model=dataclasses.replace(
            model.smoke_config(image_size=16, n_place=64, pos_hidden=32), seq_len=5
        ),
        epochs=6,
        batch_size=4,
        checkpoint_every=7,
        log_every=5,
        prefetch=2,
        **config.SMOKE_OPTIMIZER,
    )
    return dataclasses.replace(cfg, **changes)
