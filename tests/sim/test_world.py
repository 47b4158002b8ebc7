"""World assembly: robot layout at fixed indices, contact filtering, input checks, spawn
ground height (mjx.ray vs MuJoCo C). The dataset tests exercise the JAX ``init``."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.sim import quadruped as qd
from mpjax.sim import world

CFG = qd.QuadrupedConfig()
DECOR = (
    '<geom name="flag" type="box" size="0.05 0.05 0.5" pos="2 2 0.5" rgba="1 0 0 1"/>'
)
WALL = '<geom name="wall_n" class="wall" type="box" size="3 0.1 0.5" pos="0 3 0.5"/>'
CART = (
    '<body name="cart" pos="1 -2 0.2">'
    '<joint name="cart_slide" type="slide" axis="1 0 0"/>'
    '<geom name="cart_box" type="box" size="0.2 0.2 0.2" rgba="0 0 1 1"/></body>'
)


@pytest.fixture(scope="module")
def course():
    scene = "\n".join([world.ramp_course_xml(10.0), DECOR, WALL, CART])
    mjcf = world.compose_world(
        scene,
        CFG,
        spawn=(0.5, -0.3, 0.4),
        extra_actuators='<motor name="cart_motor" joint="cart_slide"/>',
        extra_sensors='<jointpos name="cart_pos" joint="cart_slide"/>',
    )
    return world.load_world(mjcf)


def test_robot_first_layout(course):
    mj_model, _ = course
    assert mj_model.nq == qd.NQ + 1 and mj_model.nv == qd.NV + 1
    assert mj_model.nu == qd.NU + 1 and mj_model.nsensordata == qd.NSENSORDATA + 1
    name = mujoco.mj_id2name
    assert name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, 0) == "robot_root"
    assert name(mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, qd.NU) == "cart_motor"
    assert name(mj_model, mujoco.mjtObj.mjOBJ_BODY, 1) == qd.TRUNK_BODY
    assert mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, qd.CAMERA_NAME) == 0
    # spawn pose written into the MJCF
    np.testing.assert_allclose(mj_model.body_pos[1][:2], [0.5, -0.3], atol=1e-6)
    np.testing.assert_allclose(
        mj_model.body_quat[1], [np.cos(0.2), 0, 0, np.sin(0.2)], atol=1e-6
    )


def test_only_feet_and_trunk_collide(course):
    mj_model, _ = course
    data = world.init_host(mj_model, (0.0, 0.0, 0.0), CFG)[1]
    colliding = {
        mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, g)
        for g in range(mj_model.ngeom)
        if mj_model.geom_contype[g]
    }
    assert colliding == {f"robot_{leg}_foot" for leg in qd.LEGS} | {"robot_trunk_wall"}
    for _ in range(100):
        mujoco.mj_step(mj_model, data)
    assert data.ncon >= 3  # standing on its feet
    for c in range(data.ncon):
        names = {
            mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, g)
            for g in (data.contact[c].geom1, data.contact[c].geom2)
        }
        assert any(n.endswith("_foot") for n in names), names
        assert not names & {"flag", "cart_box"}, names


def test_spawn_ground_height_matches_mujoco(course):
    mj_model, mjx_model = course
    data, mj_data = world.init_host(mj_model, (0.0, 0.0, 0.0), CFG)
    xs = np.array([0.3, 1.2, 1.7, 2.5, 3.9, 6.0], np.float32)
    xy = jnp.stack([jnp.asarray(xs), jnp.zeros_like(jnp.asarray(xs))], axis=-1)
    ground = jax.jit(jax.vmap(lambda p: world.ground_height(mjx_model, data, p)))(xy)
    groups = np.zeros(6, np.uint8)
    groups[world.TERRAIN_GROUP] = 1
    geom = np.zeros(1, np.int32)
    expected = [
        50.0
        - mujoco.mj_ray(
            mj_model,
            mj_data,
            np.array([x, 0.0, 50.0]),
            np.array([0, 0, -1.0]),
            groups,
            1,
            -1,
            geom,
        )
        for x in xs.astype(np.float64)
    ]
    np.testing.assert_allclose(np.asarray(ground), expected, atol=2e-4)
    assert np.asarray(ground).max() > 0.2  # the deck


def test_bad_inputs_raise_user_errors():
    with pytest.raises(UserError, match="CONTENT of <worldbody>"):
        world.compose_world("<worldbody></worldbody>")
    with pytest.raises(UserError, match="spawn"):
        world.compose_world(world.flat_floor_xml(), spawn=(0.0, 1.0))
    with pytest.raises(UserError, match="does not compile"):
        world.load_world(world.compose_world('<geom type="nonsense"/>'))
    cyl = '<geom name="pillar" type="cylinder" size="0.1 1" pos="1 1 1"/>'
    with pytest.raises(UserError, match="pillar"):
        world.load_world(world.compose_world(world.flat_floor_xml() + cyl))
