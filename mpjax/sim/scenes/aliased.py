"""The highly aliased scene: two identical rooms that partially overlap.

Layout (top view, metres; ``W = room_width``, ``D = room_depth``, ``o = overlap``)::

    y=D  +-----------------+----+-----------------+
         |                 |    :                 |
         |   room A only   B    A   room B only   |     B = room B's west wall
         |                 |door:                 |     A = room A's east wall
         |                 door |                 |     (each with one door)
    y=0  +-----------------+----+-----------------+
        x=0             W-o      W             2W-o

Room B is room A translated by ``(W - o, 0)``: same uniform walls, same floor, the same
four coloured flags at the same room-relative positions (red, green, blue, yellow; a
seeded jitter moves them identically in both rooms). The two rooms share the strip
``W - o <= x <= W``; room B's west wall (inside room A) and room A's east wall (inside
room B) bound it, each with one door, so the two doors of the overlap lead to different
rooms. Flags sit at room-relative ``x`` in ``(o, W - o)``, i.e. in each room's own part,
so a view from room A that sees only room A's part has an identical twin view in room B
(``tests/sim/test_scenes.py`` checks this once the camera exists). Keep the floor tile
period a divisor of ``W - o`` (default 5 m) for that.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mpjax.errors import require
from mpjax.sim.scenes.base import Scene, constant_light, finish
from mpjax.sim.scenes.geoms import box, capsule, plane, wall

FLAG_COLOURS = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.15, 1.0),
    "blue": (0.1, 0.25, 0.85, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
}
#: Room-relative flag positions before jitter (x, y), metres (for the default 7 x 6
#: room).
FLAG_LAYOUT = {
    "red": (2.5, 0.7),
    "green": (4.4, 2.3),
    "blue": (2.7, 4.1),
    "yellow": (4.3, 5.3),
}


@dataclasses.dataclass(frozen=True)
class AliasedParams:
    """Documented parameters of the aliased scene (metres).

    Attributes:
        room_width: x extent of each room.
        room_depth: y extent of each room.
        overlap: width of the shared strip.
        wall_height: height of the uniform walls.
        wall_thickness: thickness of the walls.
        door_width: width of each door.
        door_a_y: y of the door from the strip into room A (in room B's west wall).
        door_b_y: y of the door from the strip into room B (in room A's east wall).
        flag_jitter: max seeded displacement of the flags (same in both rooms).
        flag_height: height of the flag poles.
        solid_walls: walls collide with the robot (else only the planner avoids them).
        resolution: occupancy grid cell size.
    """

    room_width: float = 7.0
    room_depth: float = 6.0
    overlap: float = 2.0
    wall_height: float = 2.0
    wall_thickness: float = 0.15
    door_width: float = 1.2
    door_a_y: float = 1.4
    door_b_y: float = 4.6
    flag_jitter: float = 0.2
    flag_height: float = 1.3
    solid_walls: bool = False
    resolution: float = 0.1


WALL_RGBA = (0.78, 0.74, 0.66, 1.0)
FLOOR_RGBA = (0.55, 0.55, 0.58, 1.0)


def _flag(prefix, colour, x, y, height):
    rgba = FLAG_COLOURS[colour]
    pole = capsule(
        f"{prefix}_pole", (x, y, 0.0), (x, y, height), 0.03, rgba=(0.3, 0.3, 0.3, 1)
    )
    cloth = box(
        f"flag_{prefix}_cloth",
        (x + 0.22, y, height - 0.17),
        (0.2, 0.015, 0.15),
        rgba=rgba,
        role="decor",
    )
    return [pole, cloth]


def _wall_with_door(name, x, y0, y1, door_y, door_width, height, thickness, solid):
    """A wall along y at ``x`` from ``y0`` to ``y1`` with a door gap centred at
    door_y."""
    lo, hi = door_y - door_width / 2, door_y + door_width / 2
    out = []
    if lo > y0:
        out.append(
            wall(
                f"{name}_s",
                (x, y0),
                (x, lo),
                height,
                thickness,
                rgba=WALL_RGBA,
                solid=solid,
            )
        )
    if hi < y1:
        out.append(
            wall(
                f"{name}_n",
                (x, hi),
                (x, y1),
                height,
                thickness,
                rgba=WALL_RGBA,
                solid=solid,
            )
        )
    return out


def build(params: AliasedParams, seed: int = 0) -> Scene:
    """Build the aliased scene (see module docstring)."""
    W, D, o = params.room_width, params.room_depth, params.overlap
    require(0 < o < W / 2, f"aliased: overlap must be in (0, room_width/2), got {o}")
    for name in ("door_a_y", "door_b_y"):
        y = getattr(params, name)
        require(
            params.door_width / 2 < y < D - params.door_width / 2,
            f"aliased: {name}={y} puts the door outside the wall (depth {D})",
        )
    dx = W - o
    h, th = params.wall_height, params.wall_thickness
    solid = params.solid_walls
    rng = np.random.default_rng(seed)
    scale = np.array([W / 7.0, D / 6.0])
    jitter = rng.uniform(-1, 1, size=(len(FLAG_LAYOUT), 2)) * params.flag_jitter
    flags_rel = {}
    for (colour, xy), j in zip(FLAG_LAYOUT.items(), jitter, strict=True):
        x, y = np.asarray(xy) * scale + j
        x = float(np.clip(x, o + 0.3, W - o - 0.5))  # inside each room's own part
        y = float(np.clip(y, 0.4, D - 0.4))
        flags_rel[colour] = (x, y)

    geoms = [
        plane(
            "tiles_floor",
            (dx / 2 + W / 2, D / 2, 0.0),
            (W + 2, D / 2 + 2),
            rgba=FLOOR_RGBA,
        )
    ]
    # Outer walls: south and north split where the rooms meet (x = W), west of A, east
    # of B.
    for tag, y in (("south", 0.0), ("north", D)):
        geoms.append(
            wall(f"wall_A_{tag}", (0, y), (W, y), h, th, rgba=WALL_RGBA, solid=solid)
        )
        geoms.append(
            wall(
                f"wall_B_{tag}", (W, y), (dx + W, y), h, th, rgba=WALL_RGBA, solid=solid
            )
        )
    geoms.append(
        wall("wall_A_west", (0, 0), (0, D), h, th, rgba=WALL_RGBA, solid=solid)
    )
    geoms.append(
        wall(
            "wall_B_east", (dx + W, 0), (dx + W, D), h, th, rgba=WALL_RGBA, solid=solid
        )
    )
    # The overlap: room B's west wall (door into room A), room A's east wall (door into
    # B).
    geoms += _wall_with_door(
        "wall_B_west", dx, 0.0, D, params.door_a_y, params.door_width, h, th, solid
    )
    geoms += _wall_with_door(
        "wall_A_east", W, 0.0, D, params.door_b_y, params.door_width, h, th, solid
    )
    landmarks = {}
    for room, offset in (("A", 0.0), ("B", dx)):
        for colour, (x, y) in flags_rel.items():
            geoms += _flag(
                f"{room}_{colour}", colour, x + offset, y, params.flag_height
            )
            landmarks[f"{room}_{colour}_flag"] = (x + offset, y)
    landmarks["door_to_A"] = (dx, params.door_a_y)
    landmarks["door_to_B"] = (W, params.door_b_y)
    bounds = (0.0, dx + W, 0.0, D)
    return finish(
        "aliased",
        params,
        seed,
        geoms,
        bounds,
        params.resolution,
        landmarks,
        light_fn=constant_light(direction=(-0.3, -0.2, -1.0)),
    )


def corresponding_pose(params: AliasedParams, pose):
    """The pose in room B that corresponds to ``pose = (x, y, yaw)`` in room A."""
    x, y, yaw = pose
    return (x + params.room_width - params.overlap, y, yaw)
