"""The forest-cave-river scene (after Gornet & Thomson's Minecraft benchmark).

A square meadow (``size`` x ``size`` m) split by a river running along x at
``river_y``. North of the river: a dense forest (seeded Poisson-disc trees, each a
capsule trunk and an ellipsoid crown). South-east: a large cave, a rock enclosure with
an opening and a roof, under a tall rock mound that is visible from the whole map (the
global landmark). The river can only be crossed on a bridge at ``bridge_x``: a ramp up,
a deck and a ramp down, between parapets, so robots walking between the halves must
climb it (and can leave it only at the ramp ends). South-west: open meadow with a few
rocks.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mpjax.sim.scenes.base import Scene, constant_light, finish
from mpjax.sim.scenes.geoms import box, capsule, ellipsoid, plane, ramp


@dataclasses.dataclass(frozen=True)
class ForestCaveRiverParams:
    """Documented parameters of the forest-cave-river scene (metres).

    Attributes:
        size: side of the square map.
        river_y: y of the river centre line. river_width: its width.
        bridge_x: x of the bridge centre. bridge_width: deck width (railing to railing).
        bridge_height: deck height above the ground. ramp_length: horizontal ramp
        length.
        n_trees: forest trees. tree_spacing: minimum trunk distance.
        cave_center: (x, y) of the cave's interior centre. cave_size: interior (x, y)
            half extents. cave_height: interior height. mound_height: height of the
            rock mound's top.
        n_rocks: seeded meadow rocks.
        resolution: occupancy grid cell size.
    """

    size: float = 30.0
    river_y: float = 15.0
    river_width: float = 2.4
    bridge_x: float = 12.0
    bridge_width: float = 2.0
    bridge_height: float = 0.25
    ramp_length: float = 1.4
    n_trees: int = 48
    tree_spacing: float = 2.0
    cave_center: tuple[float, float] = (23.0, 6.0)
    cave_size: tuple[float, float] = (2.6, 2.0)
    cave_height: float = 2.4
    mound_height: float = 9.0
    n_rocks: int = 5
    resolution: float = 0.15


ROCK_RGBA = (0.42, 0.4, 0.38, 1.0)
WATER_RGBA = (0.15, 0.35, 0.6, 1.0)
WOOD_RGBA = (0.5, 0.35, 0.2, 1.0)


def build(params: ForestCaveRiverParams, seed: int = 0) -> Scene:
    """Build the forest-cave-river scene (see module docstring)."""
    S = params.size
    rng = np.random.default_rng(seed)
    ry, rw = params.river_y, params.river_width
    bx, bw, bh = params.bridge_x, params.bridge_width, params.bridge_height
    geoms = [
        plane(
            "grass_ground",
            (S / 2, S / 2, 0.0),
            (S / 2 + 5, S / 2 + 5),
            rgba=(0.35, 0.55, 0.25, 1),
        )
    ]
    # River: a water slab just above the ground, banks of gravel.
    geoms.append(
        box(
            "water_river",
            (S / 2, ry, 0.01),
            (S / 2 + 5, rw / 2, 0.01),
            rgba=WATER_RGBA,
            role="water",
        )
    )
    for side in (-1, 1):
        geoms.append(
            box(
                f"gravel_bank_{'sn'[side > 0]}",
                (S / 2, ry + side * (rw / 2 + 0.15), 0.005),
                (S / 2 + 5, 0.15, 0.005),
                rgba=(0.55, 0.5, 0.42, 1),
                role="decor",
            )
        )
    # Bridge along y: ramp up (south), deck over the water, ramp down (north).
    deck_half = rw / 2 + 0.3
    y_s, y_n = ry - deck_half, ry + deck_half
    geoms.append(
        ramp(
            "wood_ramp_s",
            (bx, y_s - params.ramp_length),
            (bx, y_s),
            0.0,
            bh,
            bw,
            rgba=WOOD_RGBA,
        )
    )
    geoms.append(
        box(
            "wood_deck",
            (bx, ry, bh - 0.05),
            (bw / 2, deck_half, 0.05),
            rgba=WOOD_RGBA,
            role="deck",
        )
    )
    geoms.append(
        ramp(
            "wood_ramp_n",
            (bx, y_n),
            (bx, y_n + params.ramp_length),
            bh,
            0.0,
            bw,
            rgba=WOOD_RGBA,
        )
    )
    # Parapets along the deck AND the ramps (from the ground up), so that robots can
    # only get on and off at the ramp ends, never step off a raised side.
    half_length = deck_half + params.ramp_length
    height = bh + 0.6
    for side in (-1, 1):
        x = bx + side * (bw / 2 - 0.04)
        geoms.append(
            box(
                f"wood_parapet_{'we'[side > 0]}",
                (x, ry, height / 2),
                (0.04, half_length, height / 2),
                rgba=(0.4, 0.28, 0.15, 1),
            )
        )
    # Cave: rock enclosure (back, sides, front piers) with a roof; opening faces north.
    cx, cy = params.cave_center
    hx, hy = params.cave_size
    H = params.cave_height
    t = 0.5
    rock = dict(rgba=ROCK_RGBA)
    geoms += [
        box(
            "rock_cave_back",
            (cx, cy - hy - t / 2, H / 2),
            (hx + t, t / 2, H / 2),
            **rock,
        ),
        box("rock_cave_w", (cx - hx - t / 2, cy, H / 2), (t / 2, hy, H / 2), **rock),
        box("rock_cave_e", (cx + hx + t / 2, cy, H / 2), (t / 2, hy, H / 2), **rock),
        box(
            "rock_cave_pier_w",
            (cx - hx + 0.6, cy + hy + t / 2, H / 2),
            (0.6 + t / 2, t / 2, H / 2),
            **rock,
        ),
        box(
            "rock_cave_pier_e",
            (cx + hx - 0.6, cy + hy + t / 2, H / 2),
            (0.6 + t / 2, t / 2, H / 2),
            **rock,
        ),
        box(
            "rock_cave_roof",
            (cx, cy, H + 0.25),
            (hx + t, hy + t, 0.25),
            role="decor",
            **rock,
        ),
        box(
            "gravel_cave_floor",
            (cx, cy, 0.005),
            (hx, hy, 0.005),
            rgba=(0.3, 0.28, 0.26, 1),
            role="decor",
        ),
    ]
    mound_rz = (params.mound_height - H - 0.2) / 2  # bottom inside the roof slab
    geoms.append(
        ellipsoid(
            "rock_mound",
            (cx, cy - 0.5, H + 0.2 + mound_rz),
            (hx + 2.0, hy + 1.5, mound_rz),
            role="decor",
            **rock,
        )
    )
    for k, (ox, oy, r) in enumerate(
        ((-hx - 2.0, -0.5, 1.6), (hx + 2.0, -0.8, 1.8), (0.0, -hy - 2.0, 2.0))
    ):
        geoms.append(
            ellipsoid(
                f"rock_cave_side_{k}",
                (cx + ox, cy + oy, 0.6 * r),
                (r, r, 1.1 * r),
                **rock,
            )
        )
    # Forest north of the river: Poisson-disc trunks, away from the bridge exit.
    trees = []
    tries = 0
    while len(trees) < params.n_trees and tries < 20000:
        tries += 1
        x, y = rng.uniform(1.0, S - 1.0), rng.uniform(ry + rw / 2 + 1.2, S - 1.0)
        if abs(x - bx) < bw / 2 + 1.0 and y < y_n + params.ramp_length + 1.5:
            continue
        if any(math.hypot(x - px, y - py) < params.tree_spacing for px, py in trees):
            continue
        trees.append((x, y))
    for k, (x, y) in enumerate(trees):
        height = float(rng.uniform(2.0, 3.5))
        radius = float(rng.uniform(0.12, 0.22))
        crown = rng.uniform(0.8, 1.3, size=3) * np.array([1.0, 1.0, 1.3])
        geoms.append(
            capsule(
                f"bark_trunk_{k}",
                (x, y, 0.0),
                (x, y, height),
                radius,
                rgba=(0.4, 0.28, 0.18, 1),
            )
        )
        green = rng.uniform(0.25, 0.5)
        geoms.append(
            ellipsoid(
                f"leaves_crown_{k}",
                (x, y, height + 0.6 * crown[2]),
                tuple(crown),
                yaw=float(rng.uniform(0, math.pi)),
                rgba=(0.12, green, 0.1, 1),
                role="decor",
            )
        )
    # Meadow rocks south-west.
    rocks = []
    while len(rocks) < params.n_rocks:
        x, y = rng.uniform(2.0, 14.0), rng.uniform(2.0, ry - rw / 2 - 2.0)
        if abs(x - bx) < 2.5 and y > ry - rw / 2 - params.ramp_length - 2.5:
            continue
        if any(math.hypot(x - px, y - py) < 3.0 for px, py in rocks):
            continue
        rocks.append((x, y))
    for k, (x, y) in enumerate(rocks):
        r = rng.uniform(0.3, 0.7, size=3)
        geoms.append(
            ellipsoid(
                f"rock_{k}",
                (x, y, 0.5 * r[2]),
                tuple(r),
                yaw=float(rng.uniform(0, math.pi)),
                **rock,
            )
        )
    landmarks = {
        "cave": (cx, cy),
        "cave_entrance": (cx, cy + hy + 0.6),
        "bridge": (bx, ry),
        "forest": (
            float(np.mean([p[0] for p in trees])),
            float(np.mean([p[1] for p in trees])),
        ),
    }
    bounds = (0.0, S, 0.0, S)
    return finish(
        "forest_cave_river",
        params,
        seed,
        geoms,
        bounds,
        params.resolution,
        landmarks,
        light_fn=constant_light(direction=(-0.5, -0.3, -0.8), ambient=0.4),
    )
