"""EDEN: a curved garden trail with five landmark regions (the paper's robot garden).

A gravel trail (width ``trail_width``) follows a smooth curve through a lawn; only the
trail is walkable (the lawn is ``ground``: feet stand on it, the planner avoids it).
Along it, in order from the start, lie five landmark regions:

1. ``bend``: a sharp bend marked by a boulder and a sign post,
2. ``bridge``: a wooden bridge (ramp up, deck, ramp down, railings) over a stream,
3. ``pond``: a pond beside the trail with reeds,
4. ``gravel``: gravel piles beside the trail,
5. ``vegetation``: dense bushes and trees lining the trail.

``landmarks`` maps each name to the trail point at the region (x, y), the place a robot
stands when it "is at" the landmark (the landmark-identification task).

The trail centre line is ``trail_point(params, u)`` for ``u`` in [0, 1]: an arc of
radius ``radius`` sweeping ``sweep`` radians with a sinusoidal wobble and a tightened
bend around ``bend_at``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mpjax.sim.scenes.base import Scene, constant_light, finish
from mpjax.sim.scenes.geoms import box, capsule, ellipsoid, plane, ramp


@dataclasses.dataclass(frozen=True)
class EdenParams:
    """Documented parameters of EDEN (metres, radians).

    Attributes:
        radius: mean radius of the trail's arc. sweep: angle the trail sweeps.
        wobble: amplitude of the radius wobble. trail_width: gravel trail width.
        n_segments: boxes approximating the trail.
        bend_at, bridge_at, pond_at, gravel_at, vegetation_at: trail parameter u in
            [0, 1] of each landmark region.
        bridge_height: bridge deck height. stream_width: width of the stream.
        resolution: occupancy grid cell size.
    """

    radius: float = 8.0
    sweep: float = 4.0
    wobble: float = 1.2
    trail_width: float = 1.6
    n_segments: int = 36
    bend_at: float = 0.12
    bridge_at: float = 0.33
    pond_at: float = 0.52
    gravel_at: float = 0.7
    vegetation_at: float = 0.88
    bridge_height: float = 0.2
    stream_width: float = 1.4
    resolution: float = 0.1


def trail_point(params: EdenParams, u):
    """Trail centre ``(x, y)`` at parameters ``u`` (array in [0, 1]), metres, ``[...,
    2]``."""
    u = np.asarray(u, np.float64)
    angle = -0.5 * params.sweep + params.sweep * u
    # a tighter bend: the radius dips around bend_at
    dip = 0.25 * params.radius * np.exp(-(((u - params.bend_at) / 0.06) ** 2))
    r = params.radius + params.wobble * np.sin(3 * math.pi * u) - dip
    return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=-1)


def _normal(params, u, du=1e-3):
    a = trail_point(params, max(u - du, 0.0))
    b = trail_point(params, min(u + du, 1.0))
    t = (b - a) / np.linalg.norm(b - a)
    return t, np.array([-t[1], t[0]])


def build(params: EdenParams, seed: int = 0) -> Scene:
    """Build EDEN (see module docstring)."""
    rng = np.random.default_rng(seed)
    w = params.trail_width
    us = np.linspace(0.0, 1.0, params.n_segments + 1)
    pts = trail_point(params, us)
    geoms = []
    gravel = (0.62, 0.58, 0.5, 1.0)
    bridge_span = (params.stream_width / 2 + 0.3) / (params.radius * params.sweep)
    ramp_span = 1.2 / (params.radius * params.sweep)
    # the bridge (ramps + deck) replaces whole trail segments
    b_lo = us[us <= params.bridge_at - bridge_span - ramp_span].max(initial=0.0)
    b_hi = us[us >= params.bridge_at + bridge_span + ramp_span].min(initial=1.0)
    for k in range(params.n_segments):
        u0, u1 = us[k], us[k + 1]
        if u1 > b_lo + 1e-9 and u0 < b_hi - 1e-9:
            continue  # the bridge replaces the trail there
        (x0, y0), (x1, y1) = pts[k], pts[k + 1]
        length = math.hypot(x1 - x0, y1 - y0)
        geoms.append(
            box(
                f"gravel_trail_{k}",
                ((x0 + x1) / 2, (y0 + y1) / 2, 0.005),
                (length / 2 + 0.25, w / 2, 0.005),
                yaw=math.atan2(y1 - y0, x1 - x0),
                rgba=gravel,
                role="floor",
            )
        )
    # Lawn below everything (walkable for the feet, not for the planner).
    lo = pts.min(axis=0) - 4.0
    hi = pts.max(axis=0) + 4.0
    centre = (lo + hi) / 2
    geoms.insert(
        0,
        plane(
            "grass_lawn",
            (centre[0], centre[1], 0.0),
            tuple((hi - lo) / 2 + 4.0),
            rgba=(0.3, 0.55, 0.22, 1),
            role="ground",
        ),
    )
    # Bridge over a stream: the trail parameter range [b_lo, b_hi].
    ub = params.bridge_at
    pb = trail_point(params, ub)
    tangent, normal = _normal(params, ub)
    heading = math.atan2(tangent[1], tangent[0])
    deck_half = params.stream_width / 2 + 0.3
    h = params.bridge_height
    s_end = pb - tangent * deck_half
    n_end = pb + tangent * deck_half
    start = trail_point(params, b_lo)
    stop = trail_point(params, b_hi)
    wood = (0.5, 0.35, 0.2, 1.0)
    geoms += [
        box(
            "water_stream",
            (pb[0], pb[1], 0.01),
            (params.stream_width / 2, 6.0, 0.01),
            yaw=heading,
            rgba=(0.15, 0.35, 0.55, 1),
            role="water",
        ),
        ramp(
            "wood_bridge_ramp_in",
            tuple(start),
            tuple(s_end),
            0.0,
            h,
            w + 0.2,
            rgba=wood,
        ),
        box(
            "wood_bridge_deck",
            (pb[0], pb[1], h - 0.05),
            (deck_half, w / 2 + 0.1, 0.05),
            yaw=heading,
            rgba=wood,
            role="deck",
        ),
        ramp(
            "wood_bridge_ramp_out",
            tuple(n_end),
            tuple(stop),
            h,
            0.0,
            w + 0.2,
            rgba=wood,
        ),
    ]
    for side in (-1, 1):
        c = pb + normal * side * (w / 2 + 0.1)
        geoms.append(
            box(
                f"wood_bridge_rail_{'lr'[side > 0]}",
                (c[0], c[1], h + 0.4),
                (deck_half, 0.04, 0.4),
                yaw=heading,
                rgba=(0.4, 0.28, 0.15, 1),
            )
        )
    # Bend: boulder and sign post on the outside of the bend.
    ubend = params.bend_at
    p = trail_point(params, ubend)
    _, n = _normal(params, ubend)
    outside = p + n * (w / 2 + 1.0) * -1
    geoms.append(
        ellipsoid(
            "rock_bend_boulder",
            (outside[0], outside[1], 0.45),
            (0.7, 0.55, 0.55),
            rgba=(0.5, 0.48, 0.45, 1),
        )
    )
    post = p + n * (w / 2 + 0.5)
    geoms += [
        capsule(
            "wood_sign_post",
            (post[0], post[1], 0),
            (post[0], post[1], 1.2),
            0.05,
            rgba=(0.45, 0.3, 0.2, 1),
        ),
        box(
            "sign_board",
            (post[0], post[1], 1.1),
            (0.3, 0.03, 0.2),
            yaw=math.atan2(n[1], n[0]) + math.pi / 2,
            rgba=(0.9, 0.85, 0.3, 1),
            role="decor",
        ),
    ]
    # Pond: a flat water ellipsoid beside the trail, reeds around it.
    up = params.pond_at
    p = trail_point(params, up)
    _, n = _normal(params, up)
    pc = p + n * (w / 2 + 2.2)
    pond_heading = math.atan2(n[1], n[0])
    geoms.append(
        ellipsoid(
            "water_pond",
            (pc[0], pc[1], 0.0),
            (1.6, 2.4, 0.03),
            yaw=pond_heading,
            rgba=(0.12, 0.3, 0.5, 1),
            role="water",
        )
    )
    for k in range(6):
        a = 2 * math.pi * k / 6 + rng.uniform(-0.3, 0.3)
        rx = pc + np.array([math.cos(a), math.sin(a)]) * np.array([1.9, 1.9])
        if np.linalg.norm(rx - p) < w / 2 + 0.5:
            continue
        geoms.append(
            capsule(
                f"reed_{k}",
                (rx[0], rx[1], 0),
                (rx[0], rx[1], 0.9),
                0.04,
                rgba=(0.4, 0.5, 0.2, 1),
            )
        )
    # Gravel piles on both sides.
    ug = params.gravel_at
    for k, (du, side) in enumerate(((-0.02, 1), (0.0, -1), (0.02, 1), (0.035, -1))):
        p = trail_point(params, ug + du)
        _, n = _normal(params, ug + du)
        c = p + n * side * (w / 2 + 0.9 + rng.uniform(0, 0.3))
        r = rng.uniform(0.5, 0.8)
        geoms.append(
            ellipsoid(
                f"gravel_pile_{k}",
                (c[0], c[1], 0.0),
                (r, r * 0.9, 0.5 * r),
                yaw=float(rng.uniform(0, math.pi)),
                rgba=(0.6, 0.56, 0.5, 1),
            )
        )
    # Vegetation: bushes and trees lining the trail.
    uv = params.vegetation_at
    for k in range(10):
        du = (k - 4.5) * 0.012
        side = 1 if k % 2 else -1
        p = trail_point(params, uv + du)
        _, n = _normal(params, uv + du)
        c = p + n * side * (w / 2 + 0.8 + rng.uniform(0, 0.6))
        if k % 3 == 0:
            height = rng.uniform(2.0, 3.0)
            geoms += [
                capsule(
                    f"bark_tree_{k}",
                    (c[0], c[1], 0),
                    (c[0], c[1], height),
                    0.12,
                    rgba=(0.4, 0.28, 0.18, 1),
                ),
                ellipsoid(
                    f"leaves_tree_{k}",
                    (c[0], c[1], height + 0.5),
                    (1.0, 1.0, 1.2),
                    rgba=(0.12, 0.42, 0.12, 1),
                    role="decor",
                ),
            ]
        else:
            r = rng.uniform(0.5, 0.8)
            geoms.append(
                ellipsoid(
                    f"leaves_bush_{k}",
                    (c[0], c[1], 0.5 * r),
                    (r, r, 0.8 * r),
                    rgba=(0.15, rng.uniform(0.35, 0.55), 0.12, 1),
                )
            )
    landmarks = {
        name: tuple(
            float(v) for v in trail_point(params, getattr(params, f"{name}_at"))
        )
        for name in ("bend", "bridge", "pond", "gravel", "vegetation")
    }
    landmarks["start"] = tuple(float(v) for v in pts[0])
    landmarks["end"] = tuple(float(v) for v in pts[-1])
    bounds = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
    return finish(
        "eden",
        params,
        seed,
        geoms,
        bounds,
        params.resolution,
        landmarks,
        light_fn=constant_light(direction=(-0.3, 0.4, -0.85), ambient=0.4),
    )
