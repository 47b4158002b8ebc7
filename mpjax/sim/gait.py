"""The quadruped's trot controller: one control period maps a command and the sensors
to 12 joint targets (pure JAX, one robot; vmap at the call site).

A trot (diagonal legs in phase) whose foot trajectories are computed in the body frame
and turned into joint targets by analytic inverse kinematics
(:func:`mpjax.sim.quadruped.leg_ik`). The stance sweep of each foot is set from the
commanded forward speed and yaw rate (plus proportional feedback on the measured
velocities, and lateral-drift damping), and the foot heights are corrected from the
trunk roll and pitch so that the trunk stays level on ramps. Gains and gait timing are
fields of :class:`mpjax.sim.quadruped.QuadrupedConfig`. Metres, seconds, radians.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from mpjax.sim import quadruped as qd


class GaitState(NamedTuple):
    """Controller state of one robot.

    Attributes:
        phase: gait phase in cycles, in [0, 1), shape [].
        forward_speed: low-pass filtered measured forward speed (m/s), shape [].
        yaw_rate: low-pass filtered measured yaw rate (rad/s), shape [].
        heading_error: integral of (commanded - measured) yaw rate (rad), shape [].
        elapsed: time since the controller started (s), shape []; the stride is
            ramped in over ``startup_time``.
    """

    phase: object
    forward_speed: object
    yaw_rate: object
    heading_error: object
    elapsed: object


def controller_init(cfg: qd.QuadrupedConfig) -> GaitState:
    """Initial controller state (phase 0, at rest)."""
    del cfg
    zero = jnp.zeros((), jnp.float32)
    return GaitState(
        phase=zero, forward_speed=zero, yaw_rate=zero, heading_error=zero, elapsed=zero
    )


def quat_to_roll_pitch_yaw(quat):
    """Roll, pitch, yaw (rad) of a w-x-y-z quaternion, shape [4] -> 3 scalars."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    roll = jnp.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def clip_command(command, cfg: qd.QuadrupedConfig):
    """Clip a command [2] (forward m/s, yaw rad/s) to the robot's limits."""
    forward = jnp.clip(command[0], -0.5 * cfg.max_forward_speed, cfg.max_forward_speed)
    yaw = jnp.clip(command[1], -cfg.max_yaw_rate, cfg.max_yaw_rate)
    return jnp.stack([forward, yaw])


def controller_step(ctrl_state: GaitState, command, data, cfg: qd.QuadrupedConfig):
    """One control period of the trot controller for ONE robot.

    Args:
        ctrl_state: :class:`GaitState`.
        command: shape [2]: forward speed (m/s, body frame) and yaw rate (rad/s).
        data: ``mjx.Data`` (or anything with ``sensordata``) after the last physics
            step.
        cfg: robot configuration.

    Returns:
        ``(ctrl_state, ctrl)`` with ``ctrl`` the 12 joint targets (rad), shape [12].
    """
    dt = cfg.control_dt
    command = clip_command(jnp.asarray(command, jnp.float32), cfg)
    sensors = data.sensordata
    velocity = sensors[qd.SENSOR_VELOCIMETER]
    gyro = sensors[qd.SENSOR_GYRO]
    roll, pitch, _ = quat_to_roll_pitch_yaw(sensors[qd.SENSOR_FRAMEQUAT])

    # low-pass filtered measurements (time constant ~ one gait cycle)
    smooth = jnp.clip(dt * cfg.gait_frequency * 2.0, 0.0, 1.0)
    forward_speed = ctrl_state.forward_speed + smooth * (
        velocity[0] - ctrl_state.forward_speed
    )
    yaw_rate = ctrl_state.yaw_rate + smooth * (gyro[2] - ctrl_state.yaw_rate)

    stance_time = cfg.duty / cfg.gait_frequency
    forward = cfg.stride_scale * command[0] + cfg.velocity_gain * (
        command[0] - forward_speed
    )
    heading_error = jnp.clip(
        ctrl_state.heading_error + dt * (command[1] - gyro[2]),
        -cfg.max_heading_error,
        cfg.max_heading_error,
    )
    turn = (
        command[1]
        + cfg.yaw_gain * (command[1] - yaw_rate)
        + cfg.heading_gain * heading_error
    )
    lateral = -cfg.lateral_gain * velocity[1]

    signs = jnp.asarray(qd.LEG_SIGNS, jnp.float32)  # [4, 2]
    hips = signs * jnp.asarray([[cfg.hip_x, cfg.hip_y]], jnp.float32)  # [4, 2]
    nominal = jnp.asarray(qd.nominal_feet_hip_frame(cfg), jnp.float32)  # [4, 3]
    feet_xy = hips + nominal[:, :2]  # [4, 2] relative to trunk centre
    # stance sweep per foot: body displacement over one stance phase
    sweep_x = (forward - turn * feet_xy[:, 1]) * stance_time  # [4]
    sweep_y = (lateral + turn * feet_xy[:, 0]) * stance_time  # [4]
    sweep = jnp.stack([sweep_x, sweep_y], axis=-1)  # [4, 2]
    sweep_len = jnp.sqrt(jnp.sum(sweep * sweep, axis=-1, keepdims=True) + 1e-12)
    elapsed = ctrl_state.elapsed + dt
    ramp = jnp.clip(elapsed / cfg.startup_time, 0.0, 1.0)
    sweep = sweep * (ramp * jnp.minimum(1.0, cfg.max_stride / sweep_len))

    phase = jnp.mod(ctrl_state.phase + dt * cfg.gait_frequency, 1.0)
    leg_phase = jnp.mod(
        phase + jnp.asarray(qd.LEG_PHASE_OFFSETS, jnp.float32), 1.0
    )  # [4]
    in_stance = leg_phase < cfg.duty
    stance_u = leg_phase / cfg.duty
    swing_u = jnp.clip((leg_phase - cfg.duty) / (1.0 - cfg.duty), 0.0, 1.0)
    # stance: foot moves from +sweep/2 to -sweep/2; swing: back, smoothly, lifted
    along = jnp.where(
        in_stance, 0.5 - stance_u, -0.5 + 0.5 * (1.0 - jnp.cos(jnp.pi * swing_u))
    )
    lift = jnp.where(
        in_stance, 0.0, ramp * cfg.swing_height * jnp.sin(jnp.pi * swing_u)
    )

    # level the trunk: shorten the legs on the high side
    # (P on roll/pitch, D on the gyro's roll/pitch rates)
    tilt = signs[:, 1] * cfg.hip_y * roll - signs[:, 0] * cfg.hip_x * pitch
    tilt_rate = signs[:, 1] * cfg.hip_y * gyro[0] - signs[:, 0] * cfg.hip_x * gyro[1]
    height = jnp.clip(
        cfg.attitude_gain * tilt + cfg.attitude_rate_gain * tilt_rate,
        -cfg.max_height_correction,
        cfg.max_height_correction,
    )
    # keep the support centred under the centre of mass on slopes
    shift_x = cfg.stand_height * jnp.tan(jnp.clip(pitch, -0.5, 0.5)) * cfg.slope_shift
    offset = jnp.stack(
        [along * sweep[:, 0] + shift_x, along * sweep[:, 1], lift + height], axis=-1
    )
    feet = nominal + offset  # [4, 3]
    ctrl = qd.leg_ik(feet, cfg).reshape(qd.NU)
    new_state = GaitState(
        phase=phase.astype(jnp.float32),
        forward_speed=forward_speed.astype(jnp.float32),
        yaw_rate=yaw_rate.astype(jnp.float32),
        heading_error=heading_error.astype(jnp.float32),
        elapsed=jnp.minimum(elapsed, 1e6).astype(jnp.float32),
    )
    return new_state, ctrl.astype(jnp.float32)
