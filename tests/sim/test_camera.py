"""Ray-cast camera: float64 NumPy reference parity (which geom, how far), determinism,
response to pose and light, compile-once, textures, and agreement with MuJoCo's OpenGL
renderer on which geom covers each pixel.

Camera data come from MuJoCo C (``init_host``), so only the camera itself is compiled.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.sim import camera, render_gl, world
from mpjax.sim import quadruped as qd

CAM = camera.CameraConfig(width=48, height=40, fov_y_deg=70.0)
SCENE = "\n".join(
    [
        world.flat_floor_xml(half_size=8.0),
        '<geom name="brick_wall" class="wall" type="box" size="0.1 1.5 0.5" '
        'pos="3 0.2 0.5" rgba="0.7 0.3 0.2 1"/>',
        '<geom name="red_ball" type="sphere" size="0.3" pos="1.8 0.7 0.3" '
        'rgba="0.9 0.1 0.1 1"/>',
        '<geom name="bark_tree" class="wall" type="capsule" size="0.15 0.8" '
        'pos="2.2 -0.8 0.8" rgba="0.45 0.3 0.15 1"/>',
        '<geom name="gravel_pile" type="ellipsoid" size="0.4 0.3 0.15" '
        'pos="1.4 -0.2 0" rgba="0.6 0.6 0.55 1"/>',
        '<geom name="blue_box" type="box" size="0.2 0.2 0.2" pos="2.5 -0.1 1.2" '
        'rgba="0.1 0.2 0.9 1"/>',
        '<geom name="pane" class="glass" type="box" size="0.01 0.4 0.3" '
        'pos="1.0 0.6 0.35"/>',
    ]
)


@pytest.fixture(scope="module")
def setup():
    cfg = qd.QuadrupedConfig()
    mj_model, mjx_model = world.load_world(world.compose_world(SCENE, cfg))
    data, mj_data = world.init_host(mj_model, (0.0, 0.0, 0.0), cfg)
    turned, mj_turned = world.init_host(mj_model, (0.2, 0.1, 0.6), cfg)
    render = jax.jit(lambda d, light: camera.render(mjx_model, d, CAM, light))
    segment = jax.jit(lambda d: camera.segmentation(mjx_model, d, CAM))
    return dict(
        mj_model=mj_model,
        mjx_model=mjx_model,
        data=data,
        mj_data=mj_data,
        turned=turned,
        render=render,
        segment=segment,
    )


# ---------------------------------------------------------- float64 reference


def _quad(a, b, c):
    det = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(np.where(det >= 0, det, np.nan))
        ts = np.stack([(-b - root) / a, (-b + root) / a])
    ts = np.where(np.isnan(ts) | (ts < 0), np.inf, ts)
    return ts.min(axis=0)


def _reference_hits(mj_model, mj_data, origin, dirs):
    """Closest visible geom and distance for rays [N, 3]; float64, from scratch."""
    best = np.full(len(dirs), np.inf)
    ids = np.full(len(dirs), -1)
    for g in range(mj_model.ngeom):
        group = mj_model.geom_group[g]
        if (
            group in (qd.ROBOT_GEOM_GROUP, camera.GLASS_GROUP)
            or mj_model.geom_rgba[g, 3] == 0
        ):
            continue
        rot = mj_data.geom_xmat[g].reshape(3, 3)
        p = (origin - mj_data.geom_xpos[g]) @ rot  # local origin [3]
        v = dirs @ rot  # local directions [N, 3]
        size = mj_model.geom_size[g]
        kind = mj_model.geom_type[g]
        with np.errstate(divide="ignore", invalid="ignore"):
            if kind == mujoco.mjtGeom.mjGEOM_PLANE:
                t = -p[2] / v[:, 2]
                hit = p[None, :2] + t[:, None] * v[:, :2]
                ok = (v[:, 2] < 0) & (t >= 0) & np.all(np.abs(hit) <= size[:2], axis=-1)
                t = np.where(ok, t, np.inf)
            elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                t = _quad(np.sum(v * v, -1), v @ p, p @ p - size[0] ** 2)
            elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
                ps, vs = p / size, v / size
                t = _quad(np.sum(vs * vs, -1), vs @ ps, ps @ ps - 1.0)
            elif kind == mujoco.mjtGeom.mjGEOM_BOX:
                t1 = (-size - p) / v
                t2 = (size - p) / v
                near = np.max(np.minimum(t1, t2), axis=-1)
                far = np.min(np.maximum(t1, t2), axis=-1)
                t = np.where(
                    (far >= near) & (far >= 0), np.where(near >= 0, near, far), np.inf
                )
            elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                r, half = size[0], size[1]
                t_side = _quad(
                    np.sum(v[:, :2] ** 2, -1), v[:, :2] @ p[:2], p[:2] @ p[:2] - r * r
                )
                z = p[2] + t_side * v[:, 2]
                t = np.where(np.abs(z) <= half, t_side, np.inf)
                for cap in (half, -half):
                    q = p - np.array([0.0, 0.0, cap])
                    t = np.minimum(t, _quad(np.sum(v * v, -1), v @ q, q @ q - r * r))
            else:
                raise AssertionError(f"reference lacks geom type {kind}")
        closer = t < best
        best = np.where(closer, t, best)
        ids = np.where(closer, g, ids)
    return best, ids


def test_matches_float64_reference(setup):
    mj_model, mj_data = setup["mj_model"], setup["mj_data"]
    cam_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, CAM.camera)
    origin = mj_data.cam_xpos[cam_id].astype(np.float64)
    rot = mj_data.cam_xmat[cam_id].reshape(3, 3).astype(np.float64)
    dirs_cam = camera.ray_directions(CAM).reshape(-1, 3).astype(np.float64)
    dist, ids = _reference_hits(mj_model, mj_data, origin, dirs_cam @ rot.T)
    ids = np.where(dist <= CAM.max_distance, ids, -1)
    seg = np.asarray(setup["segment"](setup["data"])).reshape(-1)
    agree = np.mean(seg == ids)
    assert agree > 0.99, agree
    assert len(set(ids.tolist()) - {-1}) >= 5  # the view really shows several geoms
    _, depth = setup["render"](setup["data"], camera.default_light())
    depth = np.asarray(depth).reshape(-1)
    same = (seg == ids) & (ids >= 0)
    expected = dist * -dirs_cam[:, 2]
    np.testing.assert_allclose(depth[same], expected[same], rtol=2e-3, atol=2e-3)
    assert np.all(depth[ids < 0] == CAM.max_distance)


def test_ray_blocks_give_the_same_image(setup):
    blocked = dataclasses.replace(CAM, ray_batch=480)  # 1920 rays in 4 blocks
    seg = jax.jit(lambda d: camera.segmentation(setup["mjx_model"], d, blocked))(
        setup["data"]
    )
    np.testing.assert_array_equal(
        np.asarray(seg), np.asarray(setup["segment"](setup["data"]))
    )


def test_shadow_rays_darken_only_shadowed_pixels(setup):
    light = camera.make_light((0.5, -0.3, -1.0), (1.0, 1.0, 1.0), 0.8, 0.2)
    shadowed = jax.jit(
        lambda d: camera.render(
            setup["mjx_model"], d, dataclasses.replace(CAM, shadows=True), light
        )[0]
    )(setup["data"])
    plain = np.asarray(setup["render"](setup["data"], light)[0]).astype(int)
    shadowed = np.asarray(shadowed).astype(int)
    assert np.all(shadowed <= plain + 1)  # a shadow never brightens
    darker = np.mean(shadowed.sum(-1) < plain.sum(-1) - 30)
    assert darker > 0.01, darker  # the objects cast visible shadows on the floor


def test_deterministic_and_compiles_once(setup):
    light = camera.default_light()
    rgb, depth = setup["render"](setup["data"], light)
    rgb2, depth2 = setup["render"](setup["data"], light)
    assert rgb.shape == (CAM.height, CAM.width, 3) and rgb.dtype == jnp.uint8
    assert depth.shape == (CAM.height, CAM.width) and depth.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(rgb), np.asarray(rgb2))
    np.testing.assert_array_equal(np.asarray(depth), np.asarray(depth2))
    dim = camera.make_light(light.direction, light.colour, 0.2, 0.1)
    setup["render"](setup["turned"], dim)
    assert (
        setup["render"]._cache_size() == 1
    )  # pose and light are inputs, not constants


def test_changes_with_pose_and_light(setup):
    render, data = setup["render"], setup["data"]
    light = camera.default_light()
    base = np.asarray(render(data, light)[0]).astype(np.float64)
    moved = np.asarray(render(setup["turned"], light)[0]).astype(np.float64)
    assert np.mean(np.abs(base - moved)) > 5.0
    dim = camera.make_light(light.direction, light.colour, 0.2, 0.1)
    darker = np.asarray(render(data, dim)[0]).astype(np.float64)
    assert darker.mean() < 0.6 * base.mean()
    red = camera.make_light(light.direction, (1.0, 0.3, 0.3))
    reddish = np.asarray(render(data, red)[0]).astype(np.float64)
    assert reddish[..., 0].mean() > 1.5 * reddish[..., 2].mean()
    low_sun = camera.make_light((-1.0, 0.0, -0.2), light.colour)
    assert np.mean(np.abs(np.asarray(render(data, low_sun)[0]) - base)) > 2.0


def test_textures_vary_by_prefix():
    rng = np.random.default_rng(0)
    n_kinds = len(camera.TEXTURE_PREFIXES) + 1  # 0 = plain
    points = jnp.asarray(rng.uniform(-2, 2, (n_kinds * 256, 3)), jnp.float32)
    kinds = jnp.repeat(jnp.arange(n_kinds), 256)
    texture = jax.jit(camera._texture, static_argnums=4)
    factor, shift = texture(
        kinds, points, points, jnp.asarray(0.0), frozenset(range(1, n_kinds))
    )
    factor = np.asarray(factor).reshape(n_kinds, 256)
    shift = np.asarray(shift).reshape(n_kinds, 256, 3)
    np.testing.assert_array_equal(factor[0], 1.0)  # plain geoms keep their colour
    np.testing.assert_array_equal(shift[0], 0.0)
    for kind in range(1, n_kinds):
        assert factor[kind].std() > 0.05, camera.TEXTURE_PREFIXES[kind - 1]
        assert np.all(np.isfinite(factor[kind])) and np.all(factor[kind] > 0)
    kinds = camera.texture_kinds(world.load_world(world.compose_world(SCENE))[1])
    assert kinds.max() >= 3  # tiles_, brick_, bark_ and gravel_ geoms recognised


def test_bad_camera_config_names_the_field(setup):
    with pytest.raises(UserError, match="width"):
        camera.render(
            setup["mjx_model"], setup["data"], dataclasses.replace(CAM, width=0)
        )
    with pytest.raises(UserError, match="fov_y_deg"):
        camera.segmentation(
            setup["mjx_model"], setup["data"], dataclasses.replace(CAM, fov_y_deg=200.0)
        )
    with pytest.raises(UserError, match="no camera"):
        camera.segmentation(
            setup["mjx_model"], setup["data"], dataclasses.replace(CAM, camera="nope")
        )


def test_gl_and_ray_cameras_agree_on_geoms(setup):
    reason = render_gl.gl_unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    with render_gl.GLCamera(setup["mj_model"], CAM.width, CAM.height) as gl:
        gl_seg = gl.first_person(setup["mj_data"], CAM, segmentation=True)
        gl_rgb = gl.first_person(setup["mj_data"], CAM)
    ray_seg = np.asarray(setup["segment"](setup["data"]))
    assert gl_rgb.shape == (CAM.height, CAM.width, 3)
    mismatch = np.mean(gl_seg != ray_seg)
    # pixels on silhouettes may differ (GL rasterises tessellated spheres/capsules)
    assert mismatch < 0.03, mismatch
    assert len(set(np.unique(gl_seg).tolist()) - {-1}) >= 5
