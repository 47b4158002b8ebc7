"""A primitive-geom quadruped: configuration, MJCF, leg kinematics, ego-motion sensors
and ground truth (its trot controller is :mod:`mpjax.sim.gait`).

The robot is a box trunk with four legs (front-left ``FL``, front-right ``FR``,
rear-left ``RL``, rear-right ``RR``), each with three hinge joints: hip abduction
(about the body x axis), hip flexion and knee (both about the body y axis), driven by
position actuators. Only the foot spheres (and, optionally, a trunk capsule against
walls) take part in contacts, which keeps MJX fast (see :mod:`mpjax.sim.world`).

Frames and units: body frame x forward, y left, z up; metres, seconds, radians.

Layout guaranteed by :func:`mpjax.sim.world.compose_world` (the robot comes first):

* ``qpos[0:7]`` free joint (position, quaternion w-x-y-z), ``qpos[7:19]`` leg joints,
* ``qvel[0:6]`` free joint, ``qvel[6:18]`` leg joints,
* ``ctrl[0:12]`` leg joint targets, legs in order FL, FR, RL, RR and per leg
  (abduction, hip, knee),
* ``sensordata[0:3]`` velocimeter (body-frame linear velocity, m/s),
  ``[3:6]`` gyro (body-frame angular velocity, rad/s), ``[6:10]`` framequat of the
  trunk (world orientation, w-x-y-z).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require

LEGS = ("FL", "FR", "RL", "RR")
# sign of each leg's hip position along body x and y
LEG_SIGNS = ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))
# trot: diagonal pairs FL+RR and FR+RL half a cycle apart
LEG_PHASE_OFFSETS = (0.0, 0.5, 0.5, 0.0)

NQ = 19  # free joint (7) + 12 hinges
NV = 18
NU = 12
SENSOR_VELOCIMETER = slice(0, 3)
SENSOR_GYRO = slice(3, 6)
SENSOR_FRAMEQUAT = slice(6, 10)
NSENSORDATA = 10

ROBOT_GEOM_GROUP = 1  # robot geoms: not seen by its own ray camera
TRUNK_BODY = "robot"
CAMERA_NAME = "robot_head"
CAMERA_SITE = "robot_head_cam"
IMU_SITE = "robot_imu"


@dataclasses.dataclass(frozen=True)
class QuadrupedConfig:
    """Static description of the robot and its gait (sizes in m, masses in kg).

    Attributes:
        trunk_half_size: trunk box half extents (x, y, z).
        trunk_mass: trunk mass.
        hip_x: hip joint distance from the trunk centre along x.
        hip_y: hip joint distance from the trunk centre along y.
        thigh_length: hip-to-knee length.
        shank_length: knee-to-foot-centre length.
        leg_radius: capsule radius of thighs and shanks.
        foot_radius: foot sphere radius.
        hip_mass, thigh_mass, shank_mass: per-leg segment masses.
        kp: position-actuator stiffness (N m / rad).
        damping: joint damping (N m s / rad), integrated implicitly by MuJoCo.
        armature: joint armature (kg m^2).
        max_torque: actuator force limit (N m).
        friction: foot sliding friction coefficient.
        stand_height: nominal vertical hip-to-foot-centre distance.
        foot_splay: nominal outward lateral offset of the feet from the hips.
        gait_frequency: trot cycle frequency (Hz).
        duty: fraction of the cycle a foot is on the ground.
        swing_height: foot lift at mid-swing.
        max_forward_speed: command clip (m/s); negative speeds down to minus half.
        max_yaw_rate: command clip (rad/s).
        stride_scale: feed-forward factor on the stance sweep (compensates slip).
        velocity_gain: feedback gain on forward-speed error (dimensionless).
        yaw_gain: feedback gain on yaw-rate error (dimensionless).
        lateral_gain: lateral-drift damping gain (dimensionless).
        heading_gain: gain on the integrated yaw-rate error (1/s): holds the heading.
        max_heading_error: clip of that integral (rad).
        startup_time: the stride and foot lift ramp in over this time (s).
        attitude_gain: foot height correction per radian of roll/pitch (m/rad per m).
        attitude_rate_gain: the same per rad/s of roll/pitch rate (m s/rad per m).
        slope_shift: fraction of ``stand_height * tan(pitch)`` by which the feet
            shift along x to stay under the centre of mass on slopes.
        max_height_correction: clip of the attitude correction (m).
        max_stride: clip of the stance sweep length per foot (m).
        camera_pos: head camera position in the trunk frame.
        camera_pitch_deg: camera tilt below the horizon (degrees).
        camera_fovy_deg: vertical field of view written into the MJCF camera.
        timestep: physics time step (s).
        substeps: physics steps per control period.
        trunk_wall_contact: add a trunk capsule colliding with ``wall`` geoms.
        rgba_trunk, rgba_leg, rgba_foot: colours (only the GL renderer shows them).
    """

    trunk_half_size: tuple[float, float, float] = (0.22, 0.10, 0.05)
    trunk_mass: float = 5.0
    hip_x: float = 0.18
    hip_y: float = 0.10
    thigh_length: float = 0.16
    shank_length: float = 0.16
    leg_radius: float = 0.018
    foot_radius: float = 0.025
    hip_mass: float = 0.3
    thigh_mass: float = 0.4
    shank_mass: float = 0.2
    kp: float = 80.0
    damping: float = 2.0
    armature: float = 0.02
    max_torque: float = 40.0
    friction: float = 1.0
    stand_height: float = 0.18
    foot_splay: float = 0.06
    gait_frequency: float = 2.5
    duty: float = 0.6
    swing_height: float = 0.06
    max_forward_speed: float = 0.8
    max_yaw_rate: float = 1.5
    stride_scale: float = 1.15
    velocity_gain: float = 0.3
    yaw_gain: float = 0.5
    lateral_gain: float = 0.5
    heading_gain: float = 2.0
    max_heading_error: float = 0.3
    startup_time: float = 0.6
    attitude_gain: float = 0.5
    attitude_rate_gain: float = 0.0
    slope_shift: float = 0.0
    max_height_correction: float = 0.05
    max_stride: float = 0.16
    camera_pos: tuple[float, float, float] = (0.25, 0.0, 0.06)
    camera_pitch_deg: float = 10.0
    camera_fovy_deg: float = 80.0
    timestep: float = 0.005
    substeps: int = 4
    trunk_wall_contact: bool = True
    rgba_trunk: tuple[float, float, float, float] = (0.85, 0.55, 0.15, 1.0)
    rgba_leg: tuple[float, float, float, float] = (0.2, 0.2, 0.22, 1.0)
    rgba_foot: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 1.0)

    @property
    def control_dt(self) -> float:
        """Control period in seconds (``timestep * substeps``)."""
        return self.timestep * self.substeps

    @property
    def spawn_height(self) -> float:
        """Trunk-centre height above the ground at rest on flat floor (m)."""
        return self.stand_height + self.foot_radius


def validate_config(cfg: QuadrupedConfig) -> None:
    """Raise :class:`~mpjax.errors.UserError` naming the first bad field of ``cfg``."""
    positive = (
        "trunk_mass thigh_length shank_length leg_radius foot_radius hip_mass "
        "thigh_mass shank_mass kp gait_frequency timestep max_torque stand_height"
    ).split()
    for name in positive:
        value = getattr(cfg, name)
        require(value > 0, f"QuadrupedConfig.{name} must be > 0, got {value!r}")
    require(
        all(s > 0 for s in cfg.trunk_half_size),
        f"QuadrupedConfig.trunk_half_size must be positive, got {cfg.trunk_half_size}",
    )
    require(
        isinstance(cfg.substeps, int) and cfg.substeps >= 1,
        f"QuadrupedConfig.substeps must be an int >= 1, got {cfg.substeps!r}",
    )
    require(
        0.2 <= cfg.duty <= 0.8,
        f"QuadrupedConfig.duty must be in [0.2, 0.8], got {cfg.duty}",
    )
    reach = cfg.thigh_length + cfg.shank_length
    require(
        cfg.stand_height < 0.97 * reach,
        f"QuadrupedConfig.stand_height={cfg.stand_height} must be below the leg "
        f"reach {reach:.3f}",
    )


# --------------------------------------------------------------------------- MJCF


@dataclasses.dataclass(frozen=True)
class RobotMJCF:
    """MJCF fragments of the robot.

    Attributes:
        body: the ``<body>`` element (goes into ``<worldbody>``).
        actuator: the contents of ``<actuator>`` (12 position actuators).
        sensor: the contents of ``<sensor>`` (velocimeter, gyro, framequat).
        default: a ``<default class="robot">`` block (goes into ``<default>``).
    """

    body: str
    actuator: str
    sensor: str
    default: str


def _f(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(values))


def nominal_joint_angles(cfg: QuadrupedConfig) -> np.ndarray:
    """Joint angles of the nominal standing pose, shape [12] (rad), float64."""
    feet = nominal_feet_hip_frame(cfg)
    return np.asarray(_leg_ik_numpy(feet, cfg)).reshape(NU)


def nominal_feet_hip_frame(cfg: QuadrupedConfig) -> np.ndarray:
    """Nominal foot positions relative to each hip, shape [4, 3]."""
    sy = np.array([s[1] for s in LEG_SIGNS])
    return np.stack(
        [np.zeros(4), sy * cfg.foot_splay, np.full(4, -cfg.stand_height)], axis=-1
    )


def _leg_ik_numpy(feet, cfg):
    return leg_ik(np.asarray(feet, np.float64), cfg, xp=np)


def robot_mjcf(
    cfg: QuadrupedConfig, *, camera_fovy_deg: float | None = None
) -> RobotMJCF:
    """MJCF fragments for the quadruped (names all start with ``robot``).

    Args:
        cfg: robot configuration.
        camera_fovy_deg: overrides ``cfg.camera_fovy_deg`` for the MJCF head camera.

    Returns:
        :class:`RobotMJCF` with body, actuator, sensor and default fragments. The
        trunk spawns at the origin, ``spawn_height`` above ground; ``init`` in
        :mod:`mpjax.sim.world` moves it.
    """
    validate_config(cfg)
    fovy = cfg.camera_fovy_deg if camera_fovy_deg is None else camera_fovy_deg
    hx, hy, hz = cfg.trunk_half_size
    q0 = nominal_joint_angles(cfg)
    # contacts: feet touch terrain (bit 1) and walls (bit 2); the trunk capsule walls
    foot_con = 'contype="3" conaffinity="0"'
    none_con = 'contype="0" conaffinity="0"'
    g = ROBOT_GEOM_GROUP
    legs = []
    for i, (name, (sx, sy)) in enumerate(zip(LEGS, LEG_SIGNS, strict=True)):
        abduct, hip, knee = q0[3 * i : 3 * i + 3]
        legs.append(
            f"""
      <body name="robot_{name}_hip" pos="{_f((sx * cfg.hip_x, sy * cfg.hip_y, 0))}">
        <joint name="robot_{name}_abduct" axis="1 0 0" range="-0.6 0.6" ref="0"/>
        <geom name="robot_{name}_hipgeom" type="sphere"
              size="{cfg.leg_radius * 1.4:.4g}"
              mass="{cfg.hip_mass}" rgba="{_f(cfg.rgba_leg)}" group="{g}" {none_con}/>
        <body name="robot_{name}_thigh">
          <joint name="robot_{name}_hip" axis="0 1 0" range="-1.6 1.6"/>
          <geom name="robot_{name}_thighgeom" type="capsule"
                fromto="0 0 0 0 0 {-cfg.thigh_length:.4g}" size="{cfg.leg_radius:.4g}"
                mass="{cfg.thigh_mass}" rgba="{_f(cfg.rgba_leg)}" group="{g}"
                {none_con}/>
          <body name="robot_{name}_shank" pos="0 0 {-cfg.thigh_length:.4g}">
            <joint name="robot_{name}_knee" axis="0 1 0" range="-2.7 0.1"/>
            <geom name="robot_{name}_shankgeom" type="capsule"
                  fromto="0 0 0 0 0 {-cfg.shank_length:.4g}"
                  size="{cfg.leg_radius * 0.8:.4g}" mass="{cfg.shank_mass}"
                  rgba="{_f(cfg.rgba_leg)}" group="{g}" {none_con}/>
            <geom name="robot_{name}_foot" type="sphere"
                  pos="0 0 {-cfg.shank_length:.4g}" size="{cfg.foot_radius:.4g}"
                  mass="0.05" friction="{cfg.friction} 0.02 0.001" condim="3"
                  rgba="{_f(cfg.rgba_foot)}" group="{g}" {foot_con}/>
          </body>
        </body>
      </body>"""
        )
        del abduct, hip, knee
    trunk_wall = ""
    if cfg.trunk_wall_contact:
        trunk_wall = (
            f'\n      <geom name="robot_trunk_wall" type="capsule" '
            f'fromto="{-hx:.4g} 0 0 {hx:.4g} 0 0" size="{hy:.4g}" mass="0" '
            f'rgba="0 0 0 0" group="{g}" contype="2" conaffinity="0"/>'
        )
    pitch = np.deg2rad(cfg.camera_pitch_deg)
    # camera frame: x right (= -y body), y up, looks along -z. Tilt down by `pitch`.
    cam_x = (0.0, -1.0, 0.0)
    cam_y = (np.sin(pitch), 0.0, np.cos(pitch))
    body = f"""
    <body name="{TRUNK_BODY}" pos="0 0 {cfg.spawn_height:.4g}" childclass="robot">
      <freejoint name="robot_root"/>
      <geom name="robot_trunk" type="box" size="{_f(cfg.trunk_half_size)}"
            mass="{cfg.trunk_mass}" rgba="{_f(cfg.rgba_trunk)}" group="{g}" {none_con}/>
      <geom name="robot_headgeom" type="box" size="0.03 0.06 0.035"
            pos="{hx:.4g} 0 0.02" mass="0.1" rgba="{_f(cfg.rgba_leg)}" group="{g}"
            {none_con}/>{trunk_wall}
      <site name="{IMU_SITE}" pos="0 0 0" size="0.01"/>
      <site name="{CAMERA_SITE}" pos="{_f(cfg.camera_pos)}" size="0.01"
            xyaxes="{_f(cam_x)} {_f(cam_y)}"/>
      <camera name="{CAMERA_NAME}" pos="{_f(cfg.camera_pos)}"
              xyaxes="{_f(cam_x)} {_f(cam_y)}" fovy="{fovy:.6g}"/>
      {"".join(legs)}
    </body>"""
    actuator_lines = []
    for name in LEGS:
        for joint in ("abduct", "hip", "knee"):
            actuator_lines.append(
                f'    <position name="robot_{name}_{joint}_act" '
                f'joint="robot_{name}_{joint}" kp="{cfg.kp:.6g}" '
                f'forcerange="{-cfg.max_torque:.6g} {cfg.max_torque:.6g}" '
                'ctrlrange="-3 3"/>'
            )
    actuator = "\n".join(actuator_lines)
    sensor = (
        f'    <velocimeter name="robot_velocimeter" site="{IMU_SITE}"/>\n'
        f'    <gyro name="robot_gyro" site="{IMU_SITE}"/>\n'
        f'    <framequat name="robot_framequat" objtype="site" objname="{IMU_SITE}"/>'
    )
    default = f"""
    <default class="robot">
      <joint damping="{cfg.damping:.6g}" armature="{cfg.armature:.6g}" limited="true"/>
      <geom friction="{cfg.friction} 0.02 0.001"/>
      <position forcelimited="true" ctrllimited="true"/>
    </default>"""
    return RobotMJCF(body=body, actuator=actuator, sensor=sensor, default=default)


# ---------------------------------------------------------------- kinematics / IK


def leg_ik(feet, cfg: QuadrupedConfig, xp=None):
    """Analytic inverse kinematics of the four legs.

    Args:
        feet: foot-centre targets relative to each hip joint, body frame, shape [4, 3]
            (m), legs in order FL, FR, RL, RR.
        cfg: robot configuration.
        xp: array module (``jax.numpy`` by default, ``numpy`` for float64 references).

    Returns:
        Joint angles, shape [4, 3] (abduction, hip, knee) in rad. Unreachable targets
        are pulled onto the reachable shell.
    """
    xp = jnp if xp is None else xp

    l1, l2 = cfg.thigh_length, cfg.shank_length
    px, py, pz = feet[:, 0], feet[:, 1], feet[:, 2]
    # abduction about x: foot = Rx(a) (px, 0, -r)
    r_yz = xp.sqrt(py * py + pz * pz)
    abduct = xp.arctan2(py, -pz)
    dist = xp.sqrt(px * px + r_yz * r_yz)
    dist = xp.clip(dist, 0.3 * (l1 + l2), 0.995 * (l1 + l2))
    cos_knee = (dist * dist - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    knee = -xp.arccos(xp.clip(cos_knee, -1.0, 1.0))  # knee bends backwards
    # sagittal: px = -l1 sin(q1) - l2 sin(q1 + q2), pz' = -l1 cos(q1) - l2 cos(q1 + q2)
    alpha = xp.arctan2(-px, r_yz)
    hip = alpha - xp.arctan2(l2 * xp.sin(knee), l1 + l2 * xp.cos(knee))
    return xp.stack([abduct, hip, knee], axis=-1)


# ------------------------------------------------------------ ego-motion, truth


class EgoNoise(NamedTuple):
    """Sensor-noise hyper-parameters (arrays, so they can be swept).

    Attributes:
        std: Gaussian noise standard deviation, shape [3] (m/s, m/s, rad/s).
        bias: constant additive bias, shape [3] (same units).
    """

    std: object
    bias: object


def ego_motion(data, cfg: QuadrupedConfig, key=None, noise: EgoNoise | None = None):
    """The robot's own ego-motion estimate from its velocimeter and gyro.

    The velocimeter is mounted at the trunk centre, so its x and y components are the
    body-frame forward and lateral velocities; the gyro's z component is the body yaw
    rate (on level ground equal to the world heading rate).

    Args:
        data: ``mjx.Data`` of one robot.
        cfg: robot configuration (unused, kept for a uniform signature).
        key: PRNG key, required when ``noise`` is given.
        noise: optional :class:`EgoNoise`; ``velocity + bias + std * N(0, 1)``.

    Returns:
        velocity, shape [3]: forward (m/s), lateral (m/s), yaw rate (rad/s).
    """
    del cfg
    sensors = data.sensordata
    velocity = jnp.stack(
        [
            sensors[SENSOR_VELOCIMETER][0],
            sensors[SENSOR_VELOCIMETER][1],
            sensors[SENSOR_GYRO][2],
        ]
    )
    if noise is None:
        return velocity
    if key is None:
        raise ValueError("ego_motion: a key is required when noise is given")
    gauss = jax.random.normal(key, (3,), velocity.dtype)
    return velocity + jnp.asarray(noise.bias) + jnp.asarray(noise.std) * gauss


def planar_pose(data):
    """Ground-truth planar pose of the trunk.

    Args:
        data: ``mjx.Data`` of one robot (robot first in the model).

    Returns:
        ``(position [2] (m, world x-y), heading [] (rad, yaw of the body x axis))``.
    """
    quat = data.qpos[3:7]
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    heading = jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return data.qpos[0:2], heading


def upright(data):
    """Cosine between the trunk z axis and world up (1 = upright), shape []."""
    quat = data.qpos[3:7]
    x, y = quat[1], quat[2]
    return 1.0 - 2.0 * (x * x + y * y)
