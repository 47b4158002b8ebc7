"""World assembly (scene + quadruped -> MJCF) and the per-robot MJX ``init``/``step``.

Geom conventions for scene MJCF (``scene_xml`` is the content of ``<worldbody>``):

==============  ===========  =====  ==================================================
class           collides     group  use
==============  ===========  =====  ==================================================
(none)          nothing      0      decoration: flags, leaves, distant objects
``terrain``     feet         2      floors, ramps, bridge decks: where feet stand; the
                                    spawn ray finds the ground height on group 2
``wall``        feet, trunk  0      walls, tree trunks, rocks the robot must not cross
``glass``       feet, trunk  3      glass panes: the ray camera sees through (tinted)
==============  ===========  =====  ==================================================

Every world carries one unused material: ``mjx.ray`` (mujoco-mjx 3.17) fails to trace
a model without materials (it indexes the empty ``mat_rgba``).

Only the robot's feet (and a trunk capsule, against walls) collide, so MJX evaluates
few geom pairs. Cylinders and height fields are rejected by :func:`load_world`
because ``mjx.ray`` silently misses them (use boxes, capsules, spheres, ellipsoids or
meshes). Procedural textures are chosen by geom name prefix, see
:mod:`mpjax.sim.camera`.

The robot is always the first body, first joints, first actuators and first sensors,
so its state lives at fixed indices (see :mod:`mpjax.sim.quadruped`).

Typical use for B robots::

    mjcf = compose_world(scene_xml, robot_cfg, spawn=(0.0, 0.0, 0.0))
    mj_model, mjx_model = load_world(mjcf)
    data = jax.vmap(init, in_axes=(None, 0, 0))(mjx_model, keys, spawns)   # [B, 3]
    ctrl_state = jax.vmap(lambda _: gait.controller_init(robot_cfg))(jnp.arange(B))
    step_b = jax.jit(jax.vmap(functools.partial(step, cfg=robot_cfg),
                              in_axes=(None, 0, 0, 0)))
    data, ctrl_state = step_b(mjx_model, data, commands, ctrl_state)  # one 50 Hz tick
"""

from __future__ import annotations

import functools
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mpjax.errors import UserError, require
from mpjax.sim import gait
from mpjax.sim import quadruped as qd
from mpjax.sim._mjx import mjx

TERRAIN_GROUP = 2
DEFAULT_ROBOT = qd.QuadrupedConfig()
GLASS_GROUP = 3
# contype / conaffinity bits: 1 = terrain (feet), 2 = walls (feet + trunk capsule)
_DEFAULTS = """
    <default>
      <geom contype="0" conaffinity="0" group="0"/>
      <default class="terrain">
        <geom contype="0" conaffinity="1" group="2" friction="1.0 0.02 0.001"/>
      </default>
      <default class="wall">
        <geom contype="0" conaffinity="2" group="0"/>
      </default>
      <default class="glass">
        <geom contype="0" conaffinity="2" group="3" rgba="0.7 0.85 0.95 0.3"/>
      </default>
      {robot_default}
    </default>"""


def _mjx_rank_promotion():
    """MJX itself relies on implicit rank promotion (e.g. ``smooth.com_pos``); allow it
    while tracing MJX calls so that our callers may run with
    ``jax_numpy_rank_promotion="raise"`` (our own code stays strict)."""
    return jax.numpy_rank_promotion("allow")


def flat_floor_xml(
    half_size: float = 20.0, rgba=(0.55, 0.55, 0.5, 1.0), name="tiles_floor"
):
    """A terrain plane (for tests, benchmarks and simple scenes).

    Args:
        half_size: half extent of the plane (m); the ray camera sees it up to there.
        rgba: colour.
        name: geom name (its prefix picks a procedural texture, ``tiles_`` by default).
    """
    colour = " ".join(f"{c:.4g}" for c in rgba)
    return (
        f'<geom name="{name}" class="terrain" type="plane" '
        f'size="{half_size:.4g} {half_size:.4g} 0.1" rgba="{colour}"/>'
    )


def ramp_course_xml(slope_deg: float = 10.0, length: float = 1.2, height=None) -> str:
    """A test course along +x: floor, an up-ramp, a flat bridge deck and a down-ramp.

    The up-ramp starts at x = 0.8 m. Returns ``<worldbody>`` content.
    """
    slope = np.deg2rad(slope_deg)
    rise = length * np.sin(slope) if height is None else height
    run = length * np.cos(slope)
    thick = 0.1
    deck_len = 1.5
    x0 = 0.8
    # up-ramp: box tilted about y, top surface from (x0, 0) to (x0 + run, rise)
    up_cx = x0 + 0.5 * run + 0.5 * thick * np.sin(slope)
    up_cz = 0.5 * rise - 0.5 * thick * np.cos(slope)
    deck_cx = x0 + run + 0.5 * deck_len
    down_cx = x0 + run + deck_len + 0.5 * run - 0.5 * thick * np.sin(slope)
    return "\n".join(
        [
            flat_floor_xml(),
            f'<geom name="ramp_up" class="terrain" type="box" '
            f'size="{0.5 * length:.4g} 0.6 {0.5 * thick:.4g}" '
            f'pos="{up_cx:.4g} 0 {up_cz:.4g}" euler="0 {-slope:.6g} 0" '
            'rgba="0.5 0.4 0.3 1"/>',
            f'<geom name="bridge_deck" class="terrain" type="box" '
            f'size="{0.5 * deck_len:.4g} '
            f'0.5 {0.5 * thick:.4g}" pos="{deck_cx:.4g} 0 {rise - 0.5 * thick:.4g}" '
            'rgba="0.45 0.3 0.2 1"/>',
            f'<geom name="ramp_down" class="terrain" type="box" '
            f'size="{0.5 * length:.4g} 0.6 {0.5 * thick:.4g}" '
            f'pos="{down_cx:.4g} 0 {up_cz:.4g}" euler="0 {slope:.6g} 0" '
            'rgba="0.5 0.4 0.3 1"/>',
        ]
    )


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def compose_world(
    scene_xml: str,
    robot_cfg: qd.QuadrupedConfig = DEFAULT_ROBOT,
    *,
    assets_xml: str = "",
    spawn=(0.0, 0.0, 0.0),
    model_name: str = "mpjax_world",
    solver_iterations: int = 4,
    line_search_iterations: int = 8,
    max_geom_pairs: int | None = None,
    camera_fovy_deg: float | None = None,
    extra_actuators: str = "",
    extra_sensors: str = "",
    offscreen_size: tuple[int, int] = (640, 480),
    headlight: bool = True,
) -> str:
    """Full MJCF of one world: scene geoms plus the quadruped.

    Args:
        scene_xml: content of ``<worldbody>`` (geoms, bodies, lights); see the module
            docstring for the ``terrain``/``wall``/``glass`` classes.
        robot_cfg: robot configuration (its ``timestep`` goes into ``<option>``).
        assets_xml: content of ``<asset>`` (meshes, materials).
        spawn: ``(x, y, yaw)`` written into the MJCF (m, m, rad); :func:`init` takes
            its own spawn too.
        model_name: MJCF model name.
        solver_iterations: constraint-solver iterations (small keeps MJX fast).
        line_search_iterations: solver line-search iterations.
        max_geom_pairs: if set, MJX keeps only the nearest that many geom pairs per
            collision-function group (useful for scenes with many terrain boxes).
        camera_fovy_deg: overrides the head camera's vertical field of view.
        extra_actuators: actuators of scene bodies (placed after the robot's).
        extra_sensors: sensors of scene bodies (placed after the robot's).
        offscreen_size: (width, height) of the OpenGL offscreen buffer.
        headlight: keep MuJoCo's headlight on for GL renders.

    Returns:
        The MJCF string.
    """
    qd.validate_config(robot_cfg)
    require(isinstance(scene_xml, str), "compose_world: scene_xml must be a string")
    require(
        re.search(r"<\s*worldbody", scene_xml) is None,
        "compose_world: scene_xml is the CONTENT of <worldbody>, not a full model",
    )
    spawn = tuple(float(s) for s in spawn)
    require(len(spawn) == 3, f"compose_world: spawn must be (x, y, yaw), got {spawn}")
    require(
        solver_iterations >= 1 and line_search_iterations >= 1,
        f"compose_world: solver iterations must be >= 1, got {solver_iterations}, "
        f"{line_search_iterations}",
    )
    robot = qd.robot_mjcf(robot_cfg, camera_fovy_deg=camera_fovy_deg)
    x, y, yaw = spawn
    quat = " ".join(f"{q:.6g}" for q in _yaw_quat(yaw))
    body = robot.body.replace(
        f'pos="0 0 {robot_cfg.spawn_height:.4g}" childclass="robot"',
        f'pos="{x:.6g} {y:.6g} {robot_cfg.spawn_height:.4g}" quat="{quat}" '
        'childclass="robot"',
        1,
    )
    custom = ""
    if max_geom_pairs is not None:
        require(
            max_geom_pairs >= 1,
            f"compose_world: max_geom_pairs must be >= 1, got {max_geom_pairs}",
        )
        custom = (
            '<custom><numeric name="max_geom_pairs" '
            f'data="{int(max_geom_pairs)}"/></custom>'
        )
    head = "on" if headlight else "off"
    headlight_xml = (
        '<headlight ambient="0.3 0.3 0.3" diffuse="0.6 0.6 0.6" specular="0 0 0"/>'
        if headlight
        else '<headlight ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>'
    )
    del head
    return f"""<mujoco model="{model_name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{robot_cfg.timestep:.6g}" iterations="{solver_iterations}"
          ls_iterations="{line_search_iterations}" integrator="Euler" cone="pyramidal"/>
  <visual>
    <global offwidth="{offscreen_size[0]}" offheight="{offscreen_size[1]}"/>
    {headlight_xml}
    <quality shadowsize="0"/>
  </visual>
  {custom}
  {_DEFAULTS.format(robot_default=robot.default)}
  <asset>
    <material name="mpjax_unused"/>
    {assets_xml}
  </asset>
  <worldbody>
    {body}
    {scene_xml}
  </worldbody>
  <actuator>
{robot.actuator}
    {extra_actuators}
  </actuator>
  <sensor>
{robot.sensor}
    {extra_sensors}
  </sensor>
</mujoco>
"""


def check_layout(mj_model) -> None:
    """Raise :class:`UserError` unless the robot sits at the fixed indices.

    Also rejects cylinder and height-field geoms, which the ray camera cannot see.
    """

    def name(obj, i):
        return mujoco.mj_id2name(mj_model, obj, i) or ""

    require(
        mj_model.njnt >= 13 and name(mujoco.mjtObj.mjOBJ_JOINT, 0) == "robot_root",
        "world: the robot's free joint must be the first joint "
        "(put scene bodies after it)",
    )
    require(
        mj_model.nu >= qd.NU, f"world: expected >= {qd.NU} actuators, got {mj_model.nu}"
    )
    for i in range(qd.NU):
        require(
            name(mujoco.mjtObj.mjOBJ_ACTUATOR, i).startswith("robot_"),
            "world: the robot's actuators must come first",
        )
    expected = ["robot_velocimeter", "robot_gyro", "robot_framequat"]
    got = [name(mujoco.mjtObj.mjOBJ_SENSOR, i) for i in range(min(3, mj_model.nsensor))]
    require(got == expected, f"world: the robot's sensors must come first, got {got}")
    bad = []
    for g in range(mj_model.ngeom):
        if int(mj_model.geom_type[g]) in (
            int(mujoco.mjtGeom.mjGEOM_CYLINDER),
            int(mujoco.mjtGeom.mjGEOM_HFIELD),
        ):
            bad.append(name(mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}")
    require(
        not bad,
        "world: cylinder/height-field geoms are invisible to mjx.ray: "
        f"{', '.join(bad)} "
        "(use capsules, boxes, ellipsoids or meshes)",
    )


def load_world(mjcf: str, *, impl: str = "jax"):
    """Compile an MJCF string into a MuJoCo model and its MJX copy.

    Args:
        mjcf: from :func:`compose_world`.
        impl: MJX implementation (``"jax"``; the ray camera needs it).

    Returns:
        ``(mj_model, mjx_model)``.

    Raises:
        UserError: the MJCF does not compile or breaks the robot layout.
    """
    try:
        mj_model = mujoco.MjModel.from_xml_string(mjcf)
    except ValueError as err:
        raise UserError(f"world: MJCF does not compile: {err}") from None
    check_layout(mj_model)
    return mj_model, mjx.put_model(mj_model, impl=impl)


def ground_height(mjx_model, data, xy, start_height: float = 50.0):
    """Height (m) of the highest ``terrain`` (group 2) surface below ``xy`` [2].

    Returns 0 where no terrain lies below. ``data`` must have geom poses (after
    kinematics).
    """
    groups = [0] * 6
    groups[TERRAIN_GROUP] = 1
    origin = jnp.stack([xy[0], xy[1], jnp.asarray(start_height, xy.dtype)])
    with _mjx_rank_promotion():
        dist, geom = mjx.ray(
            mjx_model,
            data,
            origin,
            jnp.asarray([0.0, 0.0, -1.0], xy.dtype),
            geomgroup=tuple(groups),
        )
    return jnp.where(geom >= 0, start_height - dist, 0.0)


def init(
    mjx_model, key, spawn, cfg: qd.QuadrupedConfig = DEFAULT_ROBOT, joint_noise=0.02
):
    """Data of one robot standing at ``spawn``.

    The trunk is placed ``cfg.spawn_height`` (+1 cm) above the terrain found by a
    downward ray, in the nominal standing pose with small random joint offsets.

    Args:
        mjx_model: from :func:`load_world`.
        key: PRNG key (joint-angle jitter).
        spawn: shape [3]: x (m), y (m), yaw (rad).
        cfg: robot configuration the world was composed with.
        joint_noise: std of the joint-angle jitter (rad).

    Returns:
        ``mjx.Data`` after a forward pass (sensors and geom poses valid).
    """
    spawn = jnp.asarray(spawn, jnp.float32)
    with _mjx_rank_promotion():
        data = mjx.make_data(mjx_model)
        data = mjx.kinematics(mjx_model, data)
    ground = ground_height(mjx_model, data, spawn[:2])
    nominal = jnp.asarray(qd.nominal_joint_angles(cfg), jnp.float32)
    joints = nominal + joint_noise * jax.random.normal(key, (qd.NU,), jnp.float32)
    half_yaw = 0.5 * spawn[2]
    root = jnp.stack(
        [
            spawn[0],
            spawn[1],
            ground + cfg.spawn_height + 0.01,
            jnp.cos(half_yaw),
            jnp.zeros_like(half_yaw),
            jnp.zeros_like(half_yaw),
            jnp.sin(half_yaw),
        ]
    )
    qpos = data.qpos.at[0:7].set(root).at[7 : 7 + qd.NU].set(joints)
    ctrl = data.ctrl.at[0 : qd.NU].set(nominal)
    data = data.replace(qpos=qpos, ctrl=ctrl)
    with _mjx_rank_promotion():
        return mjx.forward(mjx_model, data)


def _physics_substep(mjx_model, data, _):
    with _mjx_rank_promotion():
        return mjx.step(mjx_model, data), None


def step(mjx_model, data, command, ctrl_state, cfg: qd.QuadrupedConfig = DEFAULT_ROBOT):
    """One control period of one robot: controller, then ``cfg.substeps`` physics steps.

    Args:
        mjx_model: from :func:`load_world` (shared by all robots).
        data: ``mjx.Data`` of one robot.
        command: shape [2]: forward speed (m/s), yaw rate (rad/s).
        ctrl_state: :class:`~mpjax.sim.gait.GaitState`.
        cfg: robot configuration (static; bind it with ``functools.partial``).

    Returns:
        ``(data, ctrl_state)`` one control period (``cfg.control_dt`` s) later.
    """
    ctrl_state, ctrl = gait.controller_step(ctrl_state, command, data, cfg)
    data = data.replace(ctrl=data.ctrl.at[0 : qd.NU].set(ctrl))
    data, _ = jax.lax.scan(
        functools.partial(_physics_substep, mjx_model), data, None, length=cfg.substeps
    )
    return data, ctrl_state


class Trace(NamedTuple):
    """Per-step record of one robot (arrays gain a leading time axis under scan).

    Attributes:
        position: ground-truth trunk position (world x, y), shape [2] (m).
        heading: ground-truth yaw, shape [] (rad).
        height: trunk-centre height, shape [] (m).
        upright: cosine between trunk z and world up, shape [].
        velocity: noise-free ego-motion (forward, lateral m/s, yaw rate rad/s), [3].
    """

    position: object
    heading: object
    height: object
    upright: object
    velocity: object


def rollout_step(carry, command, mjx_model, cfg: qd.QuadrupedConfig):
    """``lax.scan`` body: ``((data, ctrl_state), command [2]) -> (carry, Trace)``."""
    data, ctrl_state = carry
    data, ctrl_state = step(mjx_model, data, command, ctrl_state, cfg)
    position, heading = qd.planar_pose(data)
    trace = Trace(
        position=position,
        heading=heading,
        height=data.qpos[2],
        upright=qd.upright(data),
        velocity=qd.ego_motion(data, cfg),
    )
    return (data, ctrl_state), trace


def rollout(
    mjx_model, data, ctrl_state, commands, cfg: qd.QuadrupedConfig = DEFAULT_ROBOT
):
    """Run one robot for ``T`` control periods.

    Args:
        mjx_model: shared model.
        data: initial ``mjx.Data``.
        ctrl_state: initial controller state.
        commands: shape [T, 2].
        cfg: robot configuration (static).

    Returns:
        ``((data, ctrl_state), trace)`` with ``trace`` a :class:`Trace` of [T, ...].
    """
    body = functools.partial(rollout_step, mjx_model=mjx_model, cfg=cfg)
    return jax.lax.scan(body, (data, ctrl_state), commands)


def init_host(
    mj_model,
    spawn,
    cfg: qd.QuadrupedConfig = DEFAULT_ROBOT,
    rng: np.random.Generator | None = None,
    joint_noise: float = 0.02,
):
    """Host-side twin of :func:`init` (MuJoCo C, no MJX compile): one robot's data.

    Args:
        mj_model: from :func:`load_world`.
        spawn: (x, y, yaw) in m, m, rad.
        cfg: robot configuration the world was composed with.
        rng: NumPy generator for the joint jitter (no jitter if None).
        joint_noise: jitter std (rad).

    Returns:
        ``(mjx_data, mj_data)``: the MJX copy and the MuJoCo data it came from.
    """
    x, y, yaw = (float(v) for v in spawn)
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    groups = np.zeros(6, np.uint8)
    groups[TERRAIN_GROUP] = 1
    geom = np.zeros(1, np.int32)
    top = 50.0
    dist = mujoco.mj_ray(
        mj_model,
        data,
        np.array([x, y, top]),
        np.array([0.0, 0.0, -1.0]),
        groups,
        1,
        -1,
        geom,
    )
    ground = top - dist if geom[0] >= 0 else 0.0
    joints = qd.nominal_joint_angles(cfg)
    if rng is not None:
        joints = joints + joint_noise * rng.standard_normal(qd.NU)
    data.qpos[0:7] = [x, y, ground + cfg.spawn_height + 0.01, *_yaw_quat(yaw)]
    data.qpos[7 : 7 + qd.NU] = joints
    data.ctrl[0 : qd.NU] = qd.nominal_joint_angles(cfg)
    mujoco.mj_forward(mj_model, data)
    return mjx.put_data(mj_model, data), data


def stack_data(datas):
    """Stack per-robot pytrees (``mjx.Data``, controller states) along a new axis 0."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *datas)
