"""Scenes: valid MJCF, walkable grids that agree with the geometry, jittable light and
mocap, and the aliased scene's two rooms looking identical at corresponding poses."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.sim import camera, planning, world
from mpjax.sim.generate import host_init
from mpjax.sim.quadruped import QuadrupedConfig
from mpjax.sim.scenes import SCENES, build_scene
from mpjax.sim.scenes import aliased as aliased_mod
from mpjax.sim.scenes.dynamic_indoor import _track_length, track_point
from mpjax.sim.scenes.geoms import box, ramp
from mpjax.sim.scenes.occupancy import footprint


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_compiles_and_is_consistent(name):
    scene = build_scene(name)
    mjcf = world.compose_world(scene.worldbody_xml, assets_xml=scene.assets_xml)
    mj_model = mujoco.MjModel.from_xml_string(mjcf)
    world.check_layout(mj_model)  # no cylinders / height fields, robot first
    assert mj_model.nmocap == len(scene.mocap_bodies)
    walk = scene.occupancy.walkable
    assert walk.dtype == bool and 0.05 < walk.mean() < 0.98
    # every landmark of a walkable kind lies inside the scene bounds
    xmin, xmax, ymin, ymax = scene.bounds
    for x, y in scene.landmarks.values():
        assert xmin - 5 <= x <= xmax + 5 and ymin - 5 <= y <= ymax + 5
    img = scene.map_image()
    assert img.dtype == np.uint8 and img.shape == (*walk.shape, 3)
    # deterministic in the seed, different layouts for different seeds (where seeded)
    again = build_scene(name, seed=0)
    assert again.worldbody_xml == scene.worldbody_xml


def test_seed_changes_layout_and_bad_params_are_user_errors():
    a = build_scene("forest_cave_river", seed=0)
    b = build_scene("forest_cave_river", seed=1)
    assert a.worldbody_xml != b.worldbody_xml
    with pytest.raises(UserError, match="nonsense"):
        build_scene("aliased", nonsense=1)
    with pytest.raises(UserError, match="unknown scene"):
        build_scene("moon")
    with pytest.raises(UserError, match="overlap"):
        build_scene("aliased", overlap=5.0)


def test_footprint_matches_geometry():
    # a yawed box: point-in-rotated-rectangle reference
    g = box("b", (1.0, 2.0, 0.5), (0.8, 0.3, 0.5), yaw=0.6)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 3, size=(4000, 2)) + np.array([0.0, 1.0])
    hit, top = footprint(g, pts[:, 0], pts[:, 1])
    c, s = np.cos(0.6), np.sin(0.6)
    rel = pts - np.array([1.0, 2.0])
    lx, ly = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
    want = (np.abs(lx) <= 0.8) & (np.abs(ly) <= 0.3)
    assert np.array_equal(hit, want)
    assert np.allclose(top[hit], 1.0)
    # a ramp's top surface rises linearly from z0 to z1
    r = ramp("r", (0.0, 0.0), (2.0, 0.0), 0.0, 0.4, 1.0, thickness=0.1)
    xs = np.linspace(0.1, 1.9, 7)
    hit, top = footprint(r, xs, np.zeros_like(xs))
    assert hit.all()
    np.testing.assert_allclose(top, 0.2 * xs, atol=1e-6)


def test_forest_bridge_is_the_only_crossing():
    scene = build_scene("forest_cave_river")
    walk = scene.occupancy.walkable
    river_row = scene.occupancy.to_cell([[0.0, scene.params.river_y]])[0, 0]
    crossing = np.nonzero(walk[river_row])[0]
    xs = scene.occupancy.cell_center(
        np.stack([np.full_like(crossing, river_row), crossing], -1)
    )[:, 0]
    assert len(xs) > 0 and np.all(np.abs(xs - scene.params.bridge_x) < 1.0)
    # the two banks are one free component (through the bridge, after inflation)
    comp = planning.largest_component(
        planning.inflate(walk, 0.35 / scene.occupancy.resolution)
    )
    south = scene.occupancy.to_cell([[5.0, 5.0]])[0]
    north = scene.occupancy.to_cell([[5.0, 25.0]])[0]
    assert comp[tuple(south)] or comp[tuple(north)]
    assert comp[:river_row].any() and comp[river_row + 1 :].any()


def test_light_and_mocap_are_jittable_and_change_with_time():
    scene = build_scene("dynamic_indoor")
    light = jax.jit(scene.light_at)
    a, b = light(jnp.float32(5.0)), light(jnp.float32(65.0))
    assert a.direction.shape == (3,) and a.colour.shape == (3,)
    assert float(jnp.abs(a.intensity - b.intensity)) > 1e-3
    pos0, quat0 = jax.jit(scene.mocap_at)(jnp.float32(0.0))
    pos1, _ = jax.jit(scene.mocap_at)(jnp.float32(2.0))
    assert pos0.shape == (1, 3) and quat0.shape == (1, 4)
    speed = float(jnp.linalg.norm(pos1 - pos0)) / 2.0
    assert 0.5 * scene.params.cart_speed < speed <= scene.params.cart_speed + 1e-4
    # the cart's track is outside the region robots navigate in (the rails fence it)
    s = np.linspace(0, _track_length(scene.params), 200)
    x, y, _ = track_point(scene.params, s)
    cells = scene.occupancy.to_cell(np.stack([x, y], -1))
    free = planning.inflate(scene.occupancy.walkable, 0.35 / scene.occupancy.resolution)
    region = planning.largest_component(free)
    assert not region[cells[:, 0], cells[:, 1]].any()


def test_aliased_rooms_give_identical_images():
    scene = build_scene("aliased")
    mjcf = world.compose_world(scene.worldbody_xml, assets_xml=scene.assets_xml)
    mj_model, mjx_model = world.load_world(mjcf)
    # views that see only room A's own part (x in (2, 5)): walls, floor tiles, flag
    # poles
    poses_a = [(3.5, 1.6, -np.pi / 2), (3.5, 3.0, np.pi / 2)]
    poses = poses_a + [aliased_mod.corresponding_pose(scene.params, p) for p in poses_a]
    data = host_init(
        mj_model,
        mjx_model,
        np.asarray(poses, np.float32),
        QuadrupedConfig(),
        seed=0,
        joint_noise=0.0,
    )
    cfg = camera.CameraConfig(width=24, height=24, fov_y_deg=50.0, depth=False)
    light = scene.light_at(0.0)
    render = jax.jit(jax.vmap(lambda d: camera.render(mjx_model, d, cfg, light)[0]))
    # camera.py broadcasts [N, 1] * [3] in its sky term: allow rank
    # promotion for this call only, until that is made explicit there
    with jax.numpy_rank_promotion("allow"):
        rgb = np.asarray(render(jax.tree.map(jnp.asarray, data)), np.float32)
    n = len(poses_a)
    for k in range(n):
        assert np.abs(rgb[k] - rgb[n + k]).max() <= 2.0 / 255.0 * (
            255 if rgb.max() > 1.5 else 1
        ), f"pose {poses_a[k]}: the two rooms look different"
    assert np.abs(rgb[0] - rgb[1]).mean() > 0.01 * (255 if rgb.max() > 1.5 else 1)


def test_scene_params_roundtrip_through_describe():
    scene = build_scene("eden", seed=3, trail_width=1.8)
    record = scene.describe()
    assert record["params"]["trail_width"] == 1.8 and record["seed"] == 3
    assert set(record["landmarks"]) >= {
        "bend",
        "bridge",
        "pond",
        "gravel",
        "vegetation",
    }
    assert dataclasses.replace(scene.params, trail_width=1.8) == scene.params
