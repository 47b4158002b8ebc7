"""The quadruped walks in MJX, turns on command, stays upright, and its sensors
integrate to the ground-truth path; the same controller climbs a 10 degree ramp and
bridge (MuJoCo C
physics, which MJX mirrors); inverse kinematics matches a float64 forward model.

One MJX compile (a vmapped 5 s rollout of three robots) is shared by the MJX tests.
"""

import dataclasses
import functools
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.sim import gait, world
from mpjax.sim import quadruped as qd

CFG = qd.QuadrupedConfig()
SECONDS = 5.0
# robot 0: 0.5 m/s straight; robot 1: turn on the spot at 1 rad/s; robot 2: an arc
COMMANDS = np.array([[0.5, 0.0], [0.0, 1.0], [0.3, 0.6]], np.float32)
SPAWNS = [(0.0, 0.0, 0.0), (0.0, 4.0, 0.5), (-4.0, -4.0, -1.0)]


@pytest.fixture(scope="module")
def walked():
    mj_model, mjx_model = world.load_world(
        world.compose_world(world.flat_floor_xml(), CFG)
    )
    rng = np.random.default_rng(0)
    data = world.stack_data([world.init_host(mj_model, s, CFG, rng)[0] for s in SPAWNS])
    states = world.stack_data([gait.controller_init(CFG) for _ in SPAWNS])
    steps = int(round(SECONDS / CFG.control_dt))
    commands = jnp.broadcast_to(jnp.asarray(COMMANDS)[:, None], (len(SPAWNS), steps, 2))
    # CPU compile time dominates this module; XLA's cheapest backend optimisation level
    # compiles ~30 % faster and runs fast enough for 3 robots x 5 s.
    run = jax.jit(
        jax.vmap(functools.partial(world.rollout, cfg=CFG), in_axes=(None, 0, 0, 0)),
        compiler_options={"xla_backend_optimization_level": 0},
    )
    (final, _), trace = run(mjx_model, data, states, commands)
    first = SimpleNamespace(sensordata=final.sensordata[0], qpos=final.qpos[0])
    return SimpleNamespace(trace=jax.tree.map(np.asarray, trace), first=first)


def _unwrap(heading):
    return np.unwrap(np.concatenate([[0.0], heading]))


def test_walks_forward_and_stays_upright(walked):
    tr = walked.trace
    start = np.array(SPAWNS[0][:2])
    displacement = tr.position[0, -1] - start
    # heading 0: forward = +x. Commanded 0.5 m/s for 5 s = 2.5 m; the stride ramps in
    # over 0.6 s, so we require 80 % of it and at most 130 %.
    assert 0.8 * 2.5 <= displacement[0] <= 1.3 * 2.5, displacement
    assert abs(displacement[1]) < 0.4, displacement
    assert np.all(tr.upright > 0.95), tr.upright.min(axis=1)
    # the trunk keeps its standing height (never falls or drags)
    assert np.all(tr.height > 0.6 * CFG.spawn_height), tr.height.min(axis=1)
    assert np.all(np.isfinite(tr.position))


def test_yaw_command_turns_on_the_spot(walked):
    tr = walked.trace
    turned = _unwrap(tr.heading[1] - SPAWNS[1][2])[-1]
    # 1 rad/s for 5 s, with the 0.6 s ramp-in: expect ~4.7-5 rad
    assert 0.75 * 5.0 <= turned <= 1.25 * 5.0, turned
    drift = np.linalg.norm(tr.position[1, -1] - np.array(SPAWNS[1][:2]))
    assert drift < 0.4, drift
    # the arc robot turns the commanded way too
    arc_turn = _unwrap(tr.heading[2] - SPAWNS[2][2])[-1]
    assert 0.75 * 3.0 <= arc_turn <= 1.25 * 3.0, arc_turn


def test_ego_motion_integrates_to_ground_truth(walked):
    tr, dt = walked.trace, CFG.control_dt
    for robot in (0, 2):
        velocity = tr.velocity[robot].astype(np.float64)  # [T, 3]
        heading = SPAWNS[robot][2] + np.concatenate(
            [[0.0], np.cumsum(velocity[:-1, 2] * dt)]
        )
        world_v = np.stack(
            [
                np.cos(heading) * velocity[:, 0] - np.sin(heading) * velocity[:, 1],
                np.sin(heading) * velocity[:, 0] + np.cos(heading) * velocity[:, 1],
            ],
            axis=-1,
        )
        path = np.array(SPAWNS[robot][:2]) + np.cumsum(world_v * dt, axis=0)
        truth = tr.position[robot]
        length = np.sum(np.linalg.norm(np.diff(truth, axis=0), axis=-1))
        error = np.linalg.norm(path[-1] - truth[-1])
        assert length > 1.0
        assert error < 0.1 * length, (robot, error, length)
        heading_error = np.angle(np.exp(1j * (heading[-1] - tr.heading[robot, -1])))
        assert abs(heading_error) < 0.15, heading_error


def test_ego_motion_noise_and_truth_pose(walked):
    one = walked.first
    clean = qd.ego_motion(one, CFG)
    noise = qd.EgoNoise(std=jnp.zeros(3), bias=jnp.asarray([0.1, -0.2, 0.05]))
    biased = qd.ego_motion(one, CFG, jax.random.key(0), noise)
    np.testing.assert_allclose(np.asarray(biased - clean), [0.1, -0.2, 0.05], atol=1e-6)
    noisy = qd.EgoNoise(std=jnp.ones(3), bias=jnp.zeros(3))
    a = qd.ego_motion(one, CFG, jax.random.key(1), noisy)
    b = qd.ego_motion(one, CFG, jax.random.key(2), noisy)
    assert not np.allclose(np.asarray(a), np.asarray(b))
    position, heading = qd.planar_pose(one)
    np.testing.assert_allclose(
        np.asarray(position), walked.trace.position[0, -1], atol=1e-6
    )
    assert heading.shape == ()


def test_controller_climbs_ramp_and_crosses_bridge():
    """10 degree ramp up, 1.5 m deck, ramp down (scene bridges are <= 10.1 deg)."""
    mj_model, _ = world.load_world(
        world.compose_world(world.ramp_course_xml(10.0), CFG)
    )
    _, data = world.init_host(mj_model, (0.0, 0.0, 0.0), CFG, np.random.default_rng(1))
    control = jax.jit(
        lambda s, sd: gait.controller_step(
            s, jnp.asarray([0.5, 0.0]), SimpleNamespace(sensordata=sd), CFG
        )
    )
    state = gait.controller_init(CFG)
    heights, ups = [], []
    for _ in range(int(12.0 / CFG.control_dt)):
        state, ctrl = control(state, jnp.asarray(data.sensordata, jnp.float32))
        data.ctrl[: qd.NU] = np.asarray(ctrl)
        for _ in range(CFG.substeps):
            mujoco.mj_step(mj_model, data)
        heights.append(data.qpos[2])
        ups.append(1 - 2 * (data.qpos[4] ** 2 + data.qpos[5] ** 2))
    assert min(ups) > 0.9
    assert max(heights) > 0.19 + CFG.spawn_height  # was on the 0.21 m high deck
    assert data.qpos[0] > 4.8  # past the down-ramp's foot (x = 4.66 m)


def test_leg_ik_matches_float64_forward_kinematics():
    rng = np.random.default_rng(0)
    feet = np.stack(
        [
            rng.uniform(-0.1, 0.1, 8),
            rng.uniform(-0.06, 0.06, 8),
            rng.uniform(-0.26, -0.12, 8),
        ],
        axis=-1,
    ).reshape(2, 4, 3)
    for target in feet:
        angles = np.asarray(qd.leg_ik(jnp.asarray(target, jnp.float32), CFG))
        # float64 reference forward kinematics written out independently
        a, h, k = angles[:, 0].astype(np.float64), angles[:, 1], angles[:, 2]
        l1, l2 = CFG.thigh_length, CFG.shank_length
        x = -l1 * np.sin(h) - l2 * np.sin(h + k)
        z = -l1 * np.cos(h) - l2 * np.cos(h + k)
        reached = np.stack([x, -z * np.sin(a), z * np.cos(a)], axis=-1)
        np.testing.assert_allclose(reached, target, atol=2e-5)
        assert np.all(angles[:, 2] < 0)  # knees bend backwards
    # nominal pose: the MJCF model's foot sites land where the IK says
    mj_model, _ = world.load_world(world.compose_world(world.flat_floor_xml(), CFG))
    data = mujoco.MjData(mj_model)
    data.qpos[2] = 1.0
    data.qpos[3] = 1.0
    data.qpos[7:19] = qd.nominal_joint_angles(CFG)
    mujoco.mj_kinematics(mj_model, data)
    for leg, (sx, sy) in zip(qd.LEGS, qd.LEG_SIGNS, strict=True):
        gid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, f"robot_{leg}_foot")
        expected = [
            sx * CFG.hip_x,
            sy * (CFG.hip_y + CFG.foot_splay),
            1.0 - CFG.stand_height,
        ]
        np.testing.assert_allclose(data.geom_xpos[gid], expected, atol=1e-6)


def test_config_validation_names_the_bad_field():
    with pytest.raises(UserError, match="stand_height"):
        qd.robot_mjcf(dataclasses.replace(CFG, stand_height=0.5))
    with pytest.raises(UserError, match="substeps"):
        qd.robot_mjcf(dataclasses.replace(CFG, substeps=0))
    with pytest.raises(UserError, match="duty"):
        qd.robot_mjcf(dataclasses.replace(CFG, duty=0.95))
