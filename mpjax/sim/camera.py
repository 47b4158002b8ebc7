"""A pure-JAX first-person pinhole camera that ray-casts the MJX scene with ``mjx.ray``.

One call renders ONE robot's view; vmap over robots (and jit) at the call site::

    render_b = jax.jit(jax.vmap(lambda d: render(mjx_model, d, cam_cfg, light)))

Shading: the base colour is the geom's ``rgba`` (or its material's), modulated by a
procedural texture chosen by the geom NAME prefix, lit by a directional sun
(Lambert) plus ambient light, optionally with a shadow ray towards the sun. Rays that
hit nothing see a sky gradient tinted by the light. Illumination is an input
(:class:`Light`, arrays), so it can change over time and be vmapped.

Procedural textures (computed from the hit point, so they need no texture assets):

===========  ==========================================================================
prefix       look
===========  ==========================================================================
``tiles_``   square floor tiles (0.5 m, world x-y) with dark grout lines
``brick_``   brick courses on the geom's local (x + y, z) surface coordinates
``bark_``    vertical bark furrows around the geom's local z axis, noisy along z
``water_``   moving ripples on world x-y (use ``data.time``), brighter crests
``grass_``   fine two-octave value noise on world x-y, +-30 % brightness
``gravel_``  coarse 3-D value noise (4 cm stones), +-35 % brightness
===========  ==========================================================================

Geom groups: the robot's own geoms (group 1) are invisible to its camera; glass
(group 3) is seen through, tinting the colour behind it by its ``rgba`` alpha, and
does not block shadow rays. Cylinders and height fields are invisible to ``mjx.ray``
(:func:`mpjax.sim.world.load_world` rejects them).

Normals are analytic for planes, spheres, capsules, ellipsoids and boxes; for meshes
they come from the depth image (screen-space).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require
from mpjax.sim import quadruped as qd
from mpjax.sim._mjx import mjx
from mpjax.sim.world import _mjx_rank_promotion

TEXTURE_PREFIXES = ("tiles_", "brick_", "bark_", "water_", "grass_", "gravel_")
_TEX_NONE = 0  # texture kind 0 = plain colour, i + 1 = TEXTURE_PREFIXES[i]
ROBOT_GROUP = qd.ROBOT_GEOM_GROUP
GLASS_GROUP = 3
NGROUP = 6

# mjtGeom
_PLANE, _HFIELD, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX, _MESH = range(8)


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Static camera settings.

    Attributes:
        width: image width (pixels).
        height: image height (pixels).
        fov_y_deg: vertical field of view (degrees), like MuJoCo's ``fovy``.
        depth: also return the depth image (else depth is an empty [0, 0] array).
        shadows: cast a shadow ray per pixel towards the sun (doubles the cost).
        max_distance: hits farther than this (m) show the sky; depth saturates here.
        textures: apply the procedural textures.
        glass: trace glass (group 3) as a tinted pass-through (one more ray per pixel;
            only when the model has glass geoms).
        uint8: return RGB as uint8 [0, 255] (else float32 in [0, 1]).
        camera: name of the MJCF camera the view is taken from.
        ray_batch: 0 traces all pixels at once (fastest); k > 0 traces them in blocks
            of k with ``lax.map``, bounding memory to ~k/(H*W) of that (large batches
            of robots on one GPU).
        sky_zenith: sky colour straight up (linear RGB, before lighting).
        sky_horizon: sky colour at the horizon.
    """

    width: int = 64
    height: int = 64
    fov_y_deg: float = 80.0
    depth: bool = True
    shadows: bool = False
    max_distance: float = 30.0
    textures: bool = True
    glass: bool = True
    uint8: bool = True
    camera: str = qd.CAMERA_NAME
    ray_batch: int = 0
    sky_zenith: tuple[float, float, float] = (0.35, 0.55, 0.90)
    sky_horizon: tuple[float, float, float] = (0.78, 0.86, 0.95)


def validate_camera_config(cfg: CameraConfig) -> None:
    """Raise :class:`~mpjax.errors.UserError` naming the first bad field."""
    for name in ("width", "height"):
        value = getattr(cfg, name)
        require(
            isinstance(value, (int, np.integer)) and 1 <= value <= 4096,
            f"CameraConfig.{name} must be an int in [1, 4096], got {value!r}",
        )
    require(
        0.0 < cfg.fov_y_deg < 179.0,
        f"CameraConfig.fov_y_deg must be in (0, 179), got {cfg.fov_y_deg!r}",
    )
    require(
        cfg.max_distance > 0,
        f"CameraConfig.max_distance must be > 0, got {cfg.max_distance!r}",
    )


class Light(NamedTuple):
    """Sun and sky light (arrays, so they can vary over time and be vmapped).

    Attributes:
        direction: direction the sunlight travels (world frame), shape [3]; normalised
            inside. E.g. ``[0.3, 0.2, -1]`` for a high sun.
        colour: light colour, shape [3] (linear RGB, ~[0, 1]).
        intensity: sun (directional) intensity, shape [].
        ambient: ambient (sky) intensity, shape [].
    """

    direction: object
    colour: object
    intensity: object
    ambient: object


def make_light(
    direction, colour=(1.0, 1.0, 1.0), intensity=0.75, ambient=0.35
) -> Light:
    """A :class:`Light` of float32 arrays (consistent dtypes avoid re-compiles)."""
    return Light(
        direction=jnp.asarray(direction, jnp.float32),
        colour=jnp.asarray(colour, jnp.float32),
        intensity=jnp.asarray(intensity, jnp.float32),
        ambient=jnp.asarray(ambient, jnp.float32),
    )


def default_light() -> Light:
    """A high, slightly warm sun with a moderate ambient term."""
    return Light(
        direction=jnp.asarray([0.4, 0.25, -1.0], jnp.float32),
        colour=jnp.asarray([1.0, 0.97, 0.92], jnp.float32),
        intensity=jnp.asarray(0.75, jnp.float32),
        ambient=jnp.asarray(0.35, jnp.float32),
    )


# ------------------------------------------------------------------ static tables


def _geom_names(mjx_model) -> list[str]:
    names = bytes(np.asarray(mjx_model.names))
    out = []
    for adr in np.asarray(mjx_model.name_geomadr):
        end = names.find(b"\0", int(adr))
        out.append(names[int(adr) : end].decode())
    return out


def _camera_id(mjx_model, name: str) -> int:
    names = bytes(np.asarray(mjx_model.names))
    for i, adr in enumerate(np.asarray(mjx_model.name_camadr)):
        end = names.find(b"\0", int(adr))
        if names[int(adr) : end].decode() == name:
            return i
    require(False, f"camera: no camera named {name!r} in the model")
    return -1


def texture_kinds(mjx_model) -> np.ndarray:
    """Procedural texture kind of every geom from its name prefix, int [ngeom]."""
    kinds = np.zeros(len(np.asarray(mjx_model.geom_type)), np.int32)
    for g, name in enumerate(_geom_names(mjx_model)):
        for k, prefix in enumerate(TEXTURE_PREFIXES):
            if name.startswith(prefix):
                kinds[g] = k + 1
    return kinds


def _group_mask(include) -> tuple[int, ...]:
    return tuple(int(g in include) for g in range(NGROUP))


def _opaque_groups() -> tuple[int, ...]:
    return _group_mask(
        [g for g in range(NGROUP) if g not in (ROBOT_GROUP, GLASS_GROUP)]
    )


def ray_directions(cfg: CameraConfig) -> np.ndarray:
    """Unit ray directions in the camera frame (x right, y up, looking along -z).

    Returns:
        float32 [H, W, 3]; row 0 is the top of the image (like MuJoCo's renderer).
    """
    tan_half = np.tan(np.deg2rad(cfg.fov_y_deg) / 2.0)
    aspect = cfg.width / cfg.height
    u = ((np.arange(cfg.width) + 0.5) / cfg.width * 2.0 - 1.0) * tan_half * aspect
    v = (1.0 - (np.arange(cfg.height) + 0.5) / cfg.height * 2.0) * tan_half
    uu, vv = np.meshgrid(u, v)  # [H, W]
    dirs = np.stack([uu, vv, -np.ones_like(uu)], axis=-1)
    return (dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)).astype(np.float32)


# ------------------------------------------------------------------- ray casting


def _map_rays(fn, xs, ray_batch: int):
    """vmap ``fn`` over rays or ``lax.map`` in blocks of ``ray_batch`` (less memory)."""
    if ray_batch and ray_batch < xs.shape[0]:
        return jax.lax.map(fn, xs, batch_size=ray_batch)
    return jax.vmap(fn)(xs)


def _cast(mjx_model, data, origin, dirs, groups, ray_batch: int = 0):
    """mjx.ray for each direction [N, 3] -> (dist [N] (inf = miss), geom [N])."""

    def one(vec):
        with _mjx_rank_promotion():
            return mjx.ray(mjx_model, data, origin, vec, geomgroup=groups)

    dist, geom = _map_rays(one, dirs, ray_batch)
    hit = geom >= 0
    return jnp.where(hit, dist, jnp.inf), geom


def camera_pose(mjx_model, data, cfg: CameraConfig):
    """World position [3] and rotation [3, 3] (columns = camera axes) of the camera."""
    cam = _camera_id(mjx_model, cfg.camera)
    return data.cam_xpos[cam], data.cam_xmat[cam]


def segmentation(mjx_model, data, cfg: CameraConfig | None = None):
    """Id of the geom seen at each pixel (-1 = sky), int32 [H, W]; glass is skipped."""
    cfg = CameraConfig() if cfg is None else cfg
    validate_camera_config(cfg)
    origin, rot = camera_pose(mjx_model, data, cfg)
    dirs_cam = jnp.asarray(ray_directions(cfg)).reshape(-1, 3)
    dirs = dirs_cam @ rot.T  # [N, 3]
    dist, geom = _cast(mjx_model, data, origin, dirs, _opaque_groups(), cfg.ray_batch)
    geom = jnp.where(dist <= cfg.max_distance, geom, -1)
    return geom.reshape(cfg.height, cfg.width).astype(jnp.int32)


def _local_normals(types, size, local):
    """Analytic outward normals in the geom frame. types [N] int, size/local [N, 3]."""
    eps = 1e-9
    plane = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], local.dtype), local.shape)
    sphere = local
    ellipsoid = local / jnp.square(jnp.maximum(size, 1e-6))
    axis_z = jnp.clip(local[:, 2], -size[:, 1], size[:, 1])
    capsule = local - jnp.stack(
        [jnp.zeros_like(axis_z), jnp.zeros_like(axis_z), axis_z], -1
    )
    ratio = jnp.abs(local) / jnp.maximum(size, 1e-6)
    face = jnp.argmax(ratio, axis=-1)
    box = jnp.sign(local) * (jnp.arange(3)[None, :] == face[:, None])
    t = types[:, None]
    normal = jnp.where(t == _PLANE, plane, local)
    normal = jnp.where(t == _SPHERE, sphere, normal)
    normal = jnp.where(t == _ELLIPSOID, ellipsoid, normal)
    normal = jnp.where(t == _CAPSULE, capsule, normal)
    normal = jnp.where(t == _BOX, box, normal)
    return normal / jnp.sqrt(jnp.sum(normal * normal, axis=-1, keepdims=True) + eps)


def _screen_normals(points):
    """Normals from neighbouring hit points, points [H, W, 3] -> [H, W, 3]."""
    du = jnp.concatenate(
        [points[:, 1:] - points[:, :-1], points[:, -1:] - points[:, -2:-1]], 1
    )
    dv = jnp.concatenate([points[1:] - points[:-1], points[-1:] - points[-2:-1]], 0)
    normal = jnp.cross(du, dv)
    return normal / jnp.sqrt(jnp.sum(normal * normal, axis=-1, keepdims=True) + 1e-12)


# ----------------------------------------------------------------------- textures


def _hash(cell):
    """Deterministic pseudo-random value in [0, 1) per integer cell [..., D]."""
    weights = jnp.asarray([12.9898, 78.233, 37.719][: cell.shape[-1]], cell.dtype)
    weights = weights.reshape((1,) * (cell.ndim - 1) + (-1,))
    s = jnp.sin(jnp.sum(jnp.mod(cell, 1024.0) * weights, axis=-1)) * 43758.5453
    return s - jnp.floor(s)


def _value_noise_2d(p):
    """Smooth value noise in [0, 1] of 2-D points [..., 2]."""
    cell = jnp.floor(p)
    f = p - cell
    f = f * f * (3.0 - 2.0 * f)
    corners = [jnp.asarray([c], p.dtype) for c in ((0, 0), (1, 0), (0, 1), (1, 1))]
    h00, h10, h01, h11 = (_hash(cell + c) for c in corners)
    bottom = h00 + (h10 - h00) * f[..., 0]
    top = h01 + (h11 - h01) * f[..., 0]
    return bottom + (top - bottom) * f[..., 1]


def _value_noise_3d(p):
    """Smooth value noise in [0, 1] of 3-D points [..., 3]."""
    cell = jnp.floor(p)
    f = p - cell
    f = f * f * (3.0 - 2.0 * f)
    out = jnp.zeros(p.shape[:-1], p.dtype)
    for cz in (0, 1):
        for cy in (0, 1):
            for cx in (0, 1):
                corner = jnp.asarray([(cx, cy, cz)], p.dtype)
                w = (
                    (f[..., 0] if cx else 1.0 - f[..., 0])
                    * (f[..., 1] if cy else 1.0 - f[..., 1])
                    * (f[..., 2] if cz else 1.0 - f[..., 2])
                )
                out = out + w * _hash(cell + corner)
    return out


def _texture(kind, world, local, time, present):
    """Brightness factor [N] and colour shift [N, 3] for texture kinds [N]."""
    n = world.shape[0]
    factor = jnp.ones((n,), world.dtype)
    shift = jnp.zeros((n, 3), world.dtype)
    if 1 in present:  # tiles_
        tile = world[:, :2] / 0.5
        frac = tile - jnp.floor(tile)
        grout = jnp.any((frac < 0.04) | (frac > 0.96), axis=-1)
        checker = jnp.mod(jnp.sum(jnp.floor(tile), axis=-1), 2.0)
        tiles = jnp.where(grout, 0.45, 0.9 + 0.2 * checker)
        factor = jnp.where(kind == 1, tiles, factor)
    if 2 in present:  # brick_
        u = (local[:, 0] + local[:, 1]) / 0.25
        v = local[:, 2] / 0.1
        row = jnp.floor(v)
        u = u + 0.5 * jnp.mod(row, 2.0)
        fu, fv = u - jnp.floor(u), v - row
        mortar = (fu < 0.06) | (fv < 0.1)
        brick_id = jnp.stack([jnp.floor(u), row], -1)
        bricks = jnp.where(mortar, 1.35, 0.8 + 0.35 * _hash(brick_id))
        factor = jnp.where(kind == 2, bricks, factor)
    if 3 in present:  # bark_
        angle = jnp.arctan2(local[:, 1], local[:, 0])
        noise = _value_noise_2d(jnp.stack([angle * 4.0, local[:, 2] * 6.0], -1))
        furrow = 0.5 + 0.5 * jnp.sin(angle * 14.0 + 3.0 * noise)
        bark = 0.55 + 0.6 * furrow * (0.6 + 0.4 * noise)
        factor = jnp.where(kind == 3, bark, factor)
    if 4 in present:  # water_
        x, y = world[:, 0], world[:, 1]
        wave = (
            jnp.sin(3.1 * x + 1.7 * y + 2.0 * time)
            + jnp.sin(-2.3 * x + 2.9 * y + 1.3 * time)
            + 0.5 * jnp.sin(7.0 * x - 5.0 * y + 3.1 * time)
        ) / 2.5
        crest = jnp.clip(wave, 0.0, 1.0) ** 3
        factor = jnp.where(kind == 4, 0.85 + 0.2 * wave, factor)
        shift = jnp.where((kind == 4)[:, None], 0.25 * crest[:, None], shift)
    if 5 in present:  # grass_
        p = world[:, :2]
        noise = 0.65 * _value_noise_2d(p * 25.0) + 0.35 * _value_noise_2d(p * 6.0)
        factor = jnp.where(kind == 5, 0.7 + 0.6 * noise, factor)
    if 6 in present:  # gravel_
        noise = _value_noise_3d(world * 25.0)
        factor = jnp.where(kind == 6, 0.65 + 0.7 * noise, factor)
    return factor, shift


# ------------------------------------------------------------------------- render


def to_uint8(rgb):
    """``[..., 3]`` colours in ``[0, 1]`` as 0-255 ``uint8`` (rounded; already
    ``uint8`` input is returned as it is)."""
    if rgb.dtype == jnp.uint8:
        return rgb
    return jnp.clip(jnp.round(rgb * 255.0), 0, 255).astype(jnp.uint8)


def render(
    mjx_model, data, cfg: CameraConfig | None = None, light: Light | None = None
):
    """First-person RGB (and depth) image of ONE robot.

    Args:
        mjx_model: MJX model (static geometry tables are read on the host).
        data: ``mjx.Data`` of one robot after a forward pass or step.
        cfg: camera settings (static); ``CameraConfig()`` if None.
        light: :class:`Light`; :func:`default_light` if None.

    Returns:
        ``(rgb, depth)``: rgb [H, W, 3] (uint8 or float32 in [0, 1]); depth [H, W]
        float32 (m, along the optical axis, ``max_distance`` where nothing is hit;
        [0, 0] if ``cfg.depth`` is False).
    """
    cfg = CameraConfig() if cfg is None else cfg
    validate_camera_config(cfg)
    if light is None:
        light = default_light()
    types_np = np.asarray(mjx_model.geom_type)
    groups_np = np.asarray(mjx_model.geom_group)
    kinds_np = (
        texture_kinds(mjx_model) if cfg.textures else np.zeros(len(types_np), np.int32)
    )
    present = set(np.unique(kinds_np).tolist()) - {_TEX_NONE}
    has_glass = cfg.glass and bool(np.any(groups_np == GLASS_GROUP))
    has_mesh = bool(np.any(types_np == _MESH))

    height, width = cfg.height, cfg.width
    origin, rot = camera_pose(mjx_model, data, cfg)
    dirs_cam = jnp.asarray(ray_directions(cfg)).reshape(-1, 3)  # [N, 3]
    dirs = dirs_cam @ rot.T  # world frame [N, 3]
    dist, geom = _cast(mjx_model, data, origin, dirs, _opaque_groups(), cfg.ray_batch)
    hit = dist <= cfg.max_distance
    safe_dist = jnp.where(hit, dist, 0.0)
    geom_safe = jnp.maximum(geom, 0)
    points = origin[None, :] + safe_dist[:, None] * dirs  # [N, 3]

    # normals
    xmat = data.geom_xmat[geom_safe]  # [N, 3, 3]
    local = jnp.einsum("nji,nj->ni", xmat, points - data.geom_xpos[geom_safe])
    types = jnp.asarray(types_np)[geom_safe]
    size = mjx_model.geom_size[geom_safe]
    normal = jnp.einsum("nij,nj->ni", xmat, _local_normals(types, size, local))
    if has_mesh:
        screen = _screen_normals(points.reshape(height, width, 3)).reshape(-1, 3)
        normal = jnp.where((types == _MESH)[:, None], screen, normal)
    facing = jnp.sum(normal * dirs, axis=-1, keepdims=True)
    normal = jnp.where(facing > 0, -normal, normal)

    # base colour (material colour where a material is set)
    matid = jnp.asarray(np.asarray(mjx_model.geom_matid))[geom_safe]
    colour = mjx_model.geom_rgba[geom_safe, :3]
    if np.asarray(mjx_model.geom_matid).max(initial=-1) >= 0:
        mat_colour = mjx_model.mat_rgba[jnp.maximum(matid, 0), :3]
        colour = jnp.where((matid >= 0)[:, None], mat_colour, colour)
    if present:
        kind = jnp.asarray(kinds_np)[geom_safe]
        factor, shift = _texture(kind, points, local, data.time, present)
        colour = jnp.clip(colour * factor[:, None] + shift, 0.0, 1.0)

    # lighting
    sun = jnp.asarray(light.direction, jnp.float32)
    sun = sun / jnp.sqrt(jnp.sum(sun * sun) + 1e-12)
    to_sun = -sun
    lambert = jnp.maximum(jnp.sum(normal * to_sun[None, :], axis=-1), 0.0)  # [N]
    if cfg.shadows:
        start = points + 2e-3 * normal

        def shadow_one(p):
            with _mjx_rank_promotion():
                return mjx.ray(mjx_model, data, p, to_sun, geomgroup=_opaque_groups())

        _, blocker = _map_rays(shadow_one, start, cfg.ray_batch)
        lambert = jnp.where(blocker >= 0, 0.0, lambert)
    light_colour = jnp.asarray(light.colour, jnp.float32)
    shade = light.ambient + light.intensity * lambert  # [N]
    rgb = colour * shade[:, None] * light_colour[None, :]

    # sky
    up = jnp.clip(dirs[:, 2], 0.0, 1.0)[:, None]
    sky = (1.0 - up) * jnp.asarray([cfg.sky_horizon]) + up * jnp.asarray(
        [cfg.sky_zenith]
    )
    sky = (
        sky
        * light_colour[None, :]
        * jnp.clip(light.ambient + 0.6 * light.intensity, 0.0, 1.5)
    )
    rgb = jnp.where(hit[:, None], rgb, sky)

    if has_glass:
        groups = _group_mask([GLASS_GROUP])
        glass_dist, glass_geom = _cast(
            mjx_model, data, origin, dirs, groups, cfg.ray_batch
        )
        in_front = (glass_dist < jnp.where(hit, dist, jnp.inf)) & (
            glass_dist <= cfg.max_distance
        )
        tint = mjx_model.geom_rgba[jnp.maximum(glass_geom, 0)]  # [N, 4]
        alpha = tint[:, 3:4]
        glass_rgb = (
            tint[:, :3] * (light.ambient + light.intensity) * light_colour[None, :]
        )
        rgb = jnp.where(in_front[:, None], (1.0 - alpha) * rgb + alpha * glass_rgb, rgb)

    rgb = jnp.clip(rgb, 0.0, 1.0).reshape(height, width, 3)
    if cfg.uint8:
        rgb = to_uint8(rgb)
    if cfg.depth:
        axial = -dirs_cam[:, 2]  # cos of the angle to the optical axis
        depth = jnp.where(hit, dist * axial, cfg.max_distance).reshape(height, width)
        depth = jnp.minimum(depth, cfg.max_distance).astype(jnp.float32)
    else:
        depth = jnp.zeros((0, 0), jnp.float32)
    return rgb, depth
