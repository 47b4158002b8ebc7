"""The dynamic indoor scene: a glass-roofed hall, a day/weather light cycle, a cart.

A rectangular hall (``length`` x ``width``) whose walls have glass windows between a
sill and a lintel, and a glass ceiling carried by beams. A central planter island is
ringed by a looped track (a rounded rectangle) on which a cart (a mocap body) runs at
constant speed, turning with the track. Seeded crates and pillars stand in the hall.

Illumination (:func:`light_cycle`) follows a time-of-day cycle (period
``day_period`` seconds: the sun rises, crosses and sets, warm near the horizon, dim
blue at night) and a seeded weather signal (clouds dim and desaturate the sun and
raise the diffuse ambient term). Both are smooth jittable functions of time, so the
camera sees continuously changing light during an episode.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from mpjax.sim.scenes.base import Scene, finish, make_light
from mpjax.sim.scenes.geoms import (
    GLASS_GROUP,
    MocapBody,
    box,
    ellipsoid,
    plane,
    sphere,
    wall,
)


@dataclasses.dataclass(frozen=True)
class DynamicIndoorParams:
    """Documented parameters of the dynamic indoor scene (metres, seconds).

    Attributes:
        length: hall x extent. width: hall y extent. height: wall height (glass above).
        window_sill, window_top: window opening heights. n_windows: windows per long
        wall.
        island: half extents (x, y) of the central planter island.
        track_margin: distance from the island edge to the track centre line.
        track_corner: corner radius of the track loop.
        cart_speed: cart speed along the track, m/s.
        n_crates: seeded crates/pillars in the hall.
        day_period: seconds per simulated day. cloud_period: typical weather time scale.
        cloudiness: 0..1 mean cloud cover.
        solid_walls: wall piers and sills collide with the robot.
        resolution: occupancy grid cell size.
    """

    length: float = 14.0
    width: float = 10.0
    height: float = 3.0
    window_sill: float = 0.8
    window_top: float = 2.4
    n_windows: int = 3
    island: tuple[float, float] = (2.0, 1.2)
    track_margin: float = 0.8
    track_corner: float = 0.8
    cart_speed: float = 0.8
    n_crates: int = 6
    day_period: float = 240.0
    cloud_period: float = 40.0
    cloudiness: float = 0.4
    solid_walls: bool = False
    resolution: float = 0.1


WALL_RGBA = (0.72, 0.7, 0.68, 1.0)
GLASS_RGBA = (0.75, 0.88, 0.95, 0.25)
RAIL_RGBA = (0.25, 0.22, 0.2, 1.0)


def _track_geometry(params: DynamicIndoorParams):
    """Centre, straight half lengths (a, b) and corner radius of the track loop."""
    cx, cy = params.length / 2, params.width / 2
    ix, iy = params.island
    r = params.track_corner
    a = ix + params.track_margin - r  # half length of the straight along x
    b = iy + params.track_margin - r
    return (cx, cy), (max(a, 0.0), max(b, 0.0)), r


def track_point(params: DynamicIndoorParams, s):
    """Point and tangent heading on the track at arc length ``s`` (any real, wraps).

    Args:
        s: arc length along the loop, metres (counter-clockwise from the east straight's
            midpoint). NumPy or JAX scalar/array.

    Returns:
        ``(x, y, heading)`` with the same shape as ``s`` (metres, radians).
    """
    # host-side geometry in plain NumPy, traced times in jax.numpy
    xp = np if isinstance(s, (int, float, np.ndarray, np.generic)) else jnp

    (cx, cy), (a, b), r = _track_geometry(params)
    arc = 0.5 * math.pi * r
    # segments (counter-clockwise): east straight (upper half), NE arc, north straight,
    # NW arc, west straight, SW arc, south straight, SE arc, east straight (lower half)
    lengths = [b, arc, 2 * a, arc, 2 * b, arc, 2 * a, arc, b]
    total = sum(lengths)
    s = xp.mod(xp.asarray(s, xp.float32), xp.float32(total))
    x = xp.zeros_like(s)
    y = xp.zeros_like(s)
    heading = xp.zeros_like(s)
    start = 0.0
    R = a + r, b + r  # offsets of the straights from the centre
    for k, seg in enumerate(lengths):
        u = s - start
        inside = (s >= start) & (s < start + seg) if k < 8 else s >= start
        if k in (0, 8):  # east straight going north
            y0 = 0.0 if k == 0 else -b
            px, py, ph = R[0] + 0 * u, y0 + u, xp.full_like(u, 0.5 * math.pi)
        elif k == 2:  # north straight going west
            px, py, ph = a - u, R[1] + 0 * u, xp.full_like(u, math.pi)
        elif k == 4:  # west straight going south
            px, py, ph = -R[0] + 0 * u, b - u, xp.full_like(u, -0.5 * math.pi)
        elif k == 6:  # south straight going east
            px, py, ph = -a + u, -R[1] + 0 * u, xp.zeros_like(u)
        else:  # arcs: centres at (+-a, +-b), angle increasing counter-clockwise
            centre = {
                1: (a, b, 0.0),
                3: (-a, b, 0.5),
                5: (-a, -b, 1.0),
                7: (a, -b, 1.5),
            }
            ax, ay, q = centre[k]
            ang = q * math.pi + u / r
            px, py = ax + r * xp.cos(ang), ay + r * xp.sin(ang)
            ph = ang + 0.5 * math.pi
        x = xp.where(inside, px, x)
        y = xp.where(inside, py, y)
        heading = xp.where(inside, ph, heading)
        start += seg
    return cx + x, cy + y, heading


def light_cycle(params: DynamicIndoorParams, seed: int):
    """``light_at(t)``: the time-of-day and weather light of the hall (jittable in
    t)."""
    rng = np.random.default_rng(seed + 7919)
    phase = float(rng.uniform(0.3, 0.4))  # start in the morning (sunrise: 0.25)
    periods = params.cloud_period * rng.uniform(0.5, 1.8, size=3)
    offsets = rng.uniform(0, 2 * math.pi, size=3)
    azimuth0 = float(rng.uniform(0, 2 * math.pi))

    def light_at(t):
        t = jnp.asarray(t, jnp.float32)
        theta = 2 * math.pi * (t / params.day_period + phase)  # 0: midnight
        # elevation (rad): noon ~ +80 deg; the sun is up about two thirds of the day
        elevation = jnp.sin(theta - 0.5 * math.pi) * 1.0 + 0.4
        azimuth = azimuth0 + theta
        sun_up = jnp.clip(jnp.sin(elevation), 0.0, 1.0)
        waves = (
            sum(
                jnp.sin(2 * math.pi * t / p + o)
                for p, o in zip(periods, offsets, strict=True)
            )
            / 3.0
        )
        cloud = jnp.clip(params.cloudiness + 0.5 * waves, 0.0, 1.0)
        warm = jnp.array([1.0, 0.55, 0.3], jnp.float32)
        white = jnp.array([1.0, 0.97, 0.9], jnp.float32)
        grey = jnp.array([0.85, 0.87, 0.9], jnp.float32)
        mix = jnp.clip(sun_up / 0.5, 0.0, 1.0)
        colour = warm + (white - warm) * mix
        colour = colour + (grey - colour) * cloud
        night = jnp.array([0.45, 0.55, 0.9], jnp.float32)
        is_day = jnp.clip(sun_up * 8.0, 0.0, 1.0)
        colour = night + (colour - night) * is_day
        intensity = (0.08 + 1.0 * sun_up) * (1.0 - 0.65 * cloud)
        ambient = 0.2 + 0.25 * sun_up * (0.5 + cloud)
        el = jnp.maximum(elevation, 0.15)  # light from above even at night (moon)
        to_sun = jnp.stack(
            [
                jnp.cos(el) * jnp.cos(azimuth),
                jnp.cos(el) * jnp.sin(azimuth),
                jnp.sin(el),
            ]
        )
        return make_light(-to_sun, colour, intensity, ambient)

    return light_at


def build(params: DynamicIndoorParams, seed: int = 0) -> Scene:
    """Build the dynamic indoor scene (see module docstring)."""
    L, Wd, H = params.length, params.width, params.height
    rng = np.random.default_rng(seed)
    geoms = [plane("tiles_floor", (L / 2, Wd / 2, 0.0), (L / 2 + 1, Wd / 2 + 1))]
    th = 0.2
    solid = params.solid_walls
    # Walls with windows: solid piers between window openings, sill and lintel slabs,
    # glass panes in the openings.
    for side, y in {"south": 0.0, "north": Wd}.items():
        n = params.n_windows
        pitch = L / n
        for k in range(n):
            x0, x1 = k * pitch, (k + 1) * pitch
            wx0, wx1 = x0 + 0.3 * pitch, x1 - 0.3 * pitch
            tag = f"{side}{k}"
            geoms.append(
                wall(
                    f"brick_wall_{tag}_a",
                    (x0, y),
                    (wx0, y),
                    H,
                    th,
                    rgba=WALL_RGBA,
                    solid=solid,
                )
            )
            geoms.append(
                wall(
                    f"brick_wall_{tag}_b",
                    (wx1, y),
                    (x1, y),
                    H,
                    th,
                    rgba=WALL_RGBA,
                    solid=solid,
                )
            )
            geoms.append(
                wall(
                    f"brick_wall_{tag}_sill",
                    (wx0, y),
                    (wx1, y),
                    params.window_sill,
                    th,
                    rgba=WALL_RGBA,
                    solid=solid,
                )
            )
            geoms.append(
                wall(
                    f"brick_wall_{tag}_lintel",
                    (wx0, y),
                    (wx1, y),
                    H - params.window_top,
                    th,
                    z0=params.window_top,
                    rgba=WALL_RGBA,
                )
            )
            geoms.append(
                wall(
                    f"glass_{tag}",
                    (wx0, y),
                    (wx1, y),
                    params.window_top - params.window_sill,
                    0.03,
                    z0=params.window_sill,
                    rgba=GLASS_RGBA,
                    group=GLASS_GROUP,
                )
            )
    for side, x in (("west", 0.0), ("east", L)):
        geoms.append(
            wall(
                f"brick_wall_{side}_a",
                (x, 0),
                (x, 0.35 * Wd),
                H,
                th,
                rgba=WALL_RGBA,
                solid=solid,
            )
        )
        geoms.append(
            wall(
                f"brick_wall_{side}_b",
                (x, 0.65 * Wd),
                (x, Wd),
                H,
                th,
                rgba=WALL_RGBA,
                solid=solid,
            )
        )
        geoms.append(
            wall(
                f"brick_wall_{side}_sill",
                (x, 0.35 * Wd),
                (x, 0.65 * Wd),
                params.window_sill,
                th,
                rgba=WALL_RGBA,
                solid=solid,
            )
        )
        geoms.append(
            wall(
                f"brick_wall_{side}_lintel",
                (x, 0.35 * Wd),
                (x, 0.65 * Wd),
                H - params.window_top,
                th,
                z0=params.window_top,
                rgba=WALL_RGBA,
            )
        )
        geoms.append(
            wall(
                f"glass_{side}",
                (x, 0.35 * Wd),
                (x, 0.65 * Wd),
                params.window_top - params.window_sill,
                0.03,
                z0=params.window_sill,
                rgba=GLASS_RGBA,
                group=GLASS_GROUP,
            )
        )
    # Glass ceiling on beams.
    geoms.append(
        box(
            "glass_ceiling",
            (L / 2, Wd / 2, H + 0.02),
            (L / 2, Wd / 2, 0.02),
            rgba=GLASS_RGBA,
            group=GLASS_GROUP,
            role="decor",
            on_map=False,
        )
    )
    for k in range(1, 4):
        geoms.append(
            box(
                f"beam_{k}",
                (k * L / 4, Wd / 2, H - 0.1),
                (0.08, Wd / 2, 0.1),
                rgba=(0.35, 0.33, 0.32, 1),
                role="decor",
                on_map=False,
            )
        )
    # Central island (planter + shrubs) ringed by the track.
    (cx, cy), (a, b), r = _track_geometry(params)
    ix, iy = params.island
    geoms.append(box("planter", (cx, cy, 0.3), (ix, iy, 0.3), rgba=(0.45, 0.3, 0.2, 1)))
    for k in range(3):
        geoms.append(
            ellipsoid(
                f"shrub_{k}",
                (cx + (k - 1) * ix * 0.6, cy, 0.8),
                (0.5, 0.45, 0.5),
                rgba=(0.2, 0.5, 0.2, 1),
                role="decor",
            )
        )
    # Track: two rails per straight/arc as low obstacles (the robot never crosses them).
    gauge = 0.3
    total = _track_length(params)
    _, (ha, hb), _ = _track_geometry(params)
    arc = 0.5 * math.pi * r
    # (start arc length, length) of the four straights, then three chords per arc
    pieces = [
        (total - hb, 2 * hb),
        (hb + arc, 2 * ha),
        (hb + 2 * arc + 2 * ha, 2 * hb),
        (3 * hb + 3 * arc + 2 * ha, 2 * ha),
    ]
    arc_starts = (
        hb,
        hb + arc + 2 * ha,
        3 * hb + 2 * arc + 2 * ha,
        3 * hb + 3 * arc + 4 * ha,
    )
    for arc_start in arc_starts:
        pieces += [(arc_start + j * arc / 3, arc / 3) for j in range(3)]
    for k, (s0, length) in enumerate(pieces):
        x0_, y0_, _ = (float(np.asarray(v)) for v in track_point(params, s0))
        x1_, y1_, _ = (float(np.asarray(v)) for v in track_point(params, s0 + length))
        hd = math.atan2(y1_ - y0_, x1_ - x0_)
        chord = math.hypot(x1_ - x0_, y1_ - y0_)
        for side in (-1, 1):
            ox, oy = -math.sin(hd) * gauge * side, math.cos(hd) * gauge * side
            geoms.append(
                box(
                    f"rail_{k}_{'lr'[side > 0]}",
                    ((x0_ + x1_) / 2 + ox, (y0_ + y1_) / 2 + oy, 0.02),
                    (chord / 2 + 0.03, 0.03, 0.02),
                    yaw=hd,
                    rgba=RAIL_RGBA,
                )
            )
    # Seeded crates and pillars, away from the track and the walls.
    landmarks = {"island": (cx, cy)}
    placed = 0
    tries = 0
    while placed < params.n_crates and tries < 500:
        tries += 1
        x, y = rng.uniform(1.2, L - 1.2), rng.uniform(1.2, Wd - 1.2)
        if abs(x - cx) < a + r + 1.4 and abs(y - cy) < b + r + 1.4:
            continue
        if any(np.hypot(x - px, y - py) < 2.2 for px, py in landmarks.values()):
            continue
        kind = "pillar" if placed % 2 else "crate"
        if kind == "crate":
            half = rng.uniform(0.25, 0.45, size=3)
            geoms.append(
                box(
                    f"crate_{placed}",
                    (x, y, half[2]),
                    tuple(half),
                    yaw=float(rng.uniform(0, math.pi)),
                    rgba=(*rng.uniform(0.3, 0.9, size=3), 1.0),
                )
            )
        else:
            geoms.append(
                box(
                    f"pillar_{placed}",
                    (x, y, H / 2),
                    (0.2, 0.2, H / 2),
                    rgba=(0.6, 0.6, 0.62, 1),
                )
            )
        landmarks[f"{kind}_{placed}"] = (float(x), float(y))
        placed += 1
    # The cart: a mocap body driven along the track.
    x0, y0, h0 = (float(np.asarray(v)) for v in track_point(params, 0.0))
    cart = MocapBody(
        "cart",
        (
            box(
                "cart_body",
                (0, 0, 0.3),
                (0.4, 0.28, 0.15),
                rgba=(0.7, 0.15, 0.1, 1),
                role="decor",
            ),
            box(
                "cart_load",
                (0, 0, 0.5),
                (0.3, 0.2, 0.08),
                rgba=(0.3, 0.3, 0.35, 1),
                role="decor",
            ),
            *(
                sphere(
                    f"cart_wheel_{i}{j}",
                    (0.28 * i, 0.22 * j, 0.1),
                    0.1,
                    rgba=(0.1, 0.1, 0.1, 1),
                    role="decor",
                )
                for i in (-1, 1)
                for j in (-1, 1)
            ),
        ),
        pos=(x0, y0, 0.0),
    )

    def mocap_at(t):
        s = params.cart_speed * jnp.asarray(t, jnp.float32)
        x, y, hd = track_point(params, s)
        pos = jnp.stack([x, y, jnp.zeros_like(x)])[None, :]
        quat = jnp.stack(
            [jnp.cos(hd / 2), jnp.zeros_like(hd), jnp.zeros_like(hd), jnp.sin(hd / 2)]
        )[None, :]
        return pos, quat

    del h0
    landmarks["track_start"] = (x0, y0)
    bounds = (0.0, L, 0.0, Wd)
    return finish(
        "dynamic_indoor",
        params,
        seed,
        geoms,
        bounds,
        params.resolution,
        landmarks,
        mocap_bodies=(cart,),
        light_fn=light_cycle(params, seed),
        mocap_fn=mocap_at,
    )


def _track_length(params: DynamicIndoorParams) -> float:
    _, (a, b), r = _track_geometry(params)
    return 4 * a + 4 * b + 2 * math.pi * r
