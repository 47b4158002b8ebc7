"""Robot bodies for closed-loop trials: how ONE robot moves and what it sees.

A :class:`Body` is a record of static functions (vmapped by the caller over robots):
:func:`quadruped_body` is the dataset's robot (MJX quadruped, gait controller, ray-cast
camera, the same ego-motion sensors and noise); :func:`unicycle_body` is a kinematic
stand-in that executes its command exactly (fast tests, planner checks). Metres,
seconds, radians.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.sim import camera, gait, world
from mpjax.sim import generate as gen
from mpjax.sim import quadruped as qd


class Body(NamedTuple):
    """How ONE robot moves and sees (static functions; vmapped by the trial chunk).

    Attributes:
        init: host ``(spawns [N, 3] (x, y, yaw), seed) -> state`` with leading axis N.
        pose: ``state -> (position [2] (m), heading [] (rad))``.
        control: ``(key, state, command [2], time []) -> (state, velocity [3])``: one
            control period of ``control_dt`` s from ``time`` (s) under ``command``
            (forward m/s, yaw rate rad/s); ``velocity`` is the ego-motion estimate
            (forward m/s, lateral m/s, yaw rate rad/s) at its end.
        observe: ``(state, time) -> frame uint8 [H, W, 3]``.
        control_dt: seconds per control period.
        controls_per_frame: control periods per recorded frame (``1 / (fps dt)``).
    """

    init: Callable
    pose: Callable
    control: Callable
    observe: Callable
    control_dt: float
    controls_per_frame: int


def quadruped_body(gen_cfg: gen.GenerateConfig, parts) -> Body:
    """The dataset's robot: MJX quadruped, gait controller, ray-cast camera.

    Args:
        gen_cfg: the dataset's :class:`~mpjax.sim.generate.GenerateConfig` (fps,
            ego-motion noise).
        parts: :func:`mpjax.sim.generate.build_world` of that config.
    """
    scene, robot_cfg, cam_cfg = parts["scene"], parts["robot_cfg"], parts["cam_cfg"]
    mj_model, mjx_model = parts["mj_model"], parts["mjx_model"]
    control_dt = float(robot_cfg.timestep * robot_cfg.substeps)
    noise = qd.EgoNoise(
        std=np.asarray(gen_cfg.noise_std, np.float32),
        bias=np.asarray(gen_cfg.noise_bias, np.float32),
    )

    def init(spawns, seed):
        data = gen.host_init(mj_model, mjx_model, spawns, robot_cfg, seed)
        data = jax.tree.map(jnp.asarray, data)
        n = len(spawns)
        ctrl = jax.tree.map(
            lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))),
            gait.controller_init(robot_cfg),
        )
        return data, ctrl

    def pose(state):
        return qd.planar_pose(state[0])

    def control(key, state, command, time):
        data, ctrl = state
        # moving bodies at the end of the period, as the dataset
        data = gen.set_mocap(data, scene, time + control_dt)
        # the gait controller broadcasts implicitly ([4, 2] * [2]), as in generation
        with jax.numpy_rank_promotion("allow"):
            data, ctrl = world.step(mjx_model, data, command, ctrl, cfg=robot_cfg)
        velocity = qd.ego_motion(data, robot_cfg, key, noise)
        return (data, ctrl), velocity

    def observe(state, time):
        with jax.numpy_rank_promotion("allow"):  # the camera broadcasts [N, 1] * [3]
            rgb, _ = camera.render(mjx_model, state[0], cam_cfg, scene.light_at(time))
        return camera.to_uint8(rgb)

    return Body(
        init, pose, control, observe, control_dt, gen.frame_every(gen_cfg, robot_cfg)
    )


def unicycle_body(
    resolution: int = 8, control_dt: float = 0.1, controls_per_frame: int = 1
) -> Body:
    """A kinematic unicycle that executes its command exactly (tests, planner checks).

    Its velocity reading is the command (forward, 0, yaw rate); its frames are black.
    """

    def init(spawns, seed):
        del seed
        spawns = jnp.asarray(spawns, jnp.float32)
        return {"position": spawns[:, :2], "heading": spawns[:, 2]}

    def pose(state):
        return state["position"], state["heading"]

    def control(key, state, command, time):
        del key, time
        heading = state["heading"]
        direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        state = {
            "position": state["position"] + control_dt * command[0] * direction,
            "heading": heading + control_dt * command[1],
        }
        zero = jnp.zeros((), command.dtype)
        return state, jnp.stack([command[0], zero, command[1]])

    def observe(state, time):
        del state, time
        return jnp.zeros((resolution, resolution, 3), jnp.uint8)

    return Body(init, pose, control, observe, float(control_dt), controls_per_frame)
