"""Scene geometry: primitive geoms (boxes, spheres, capsules, ellipsoids, planes) with
their MJCF text and planner roles, and moving (mocap) bodies.

``mjx.ray`` silently misses cylinders and height fields, so scenes use these primitives
only. Roles: ``floor`` (walkable surface: ground, ramps, bridge decks), ``deck``
(walkable and it re-opens cells that ``water`` closed), ``ground`` (a surface the feet
stand on that the planner must avoid, e.g. the lawn beside a garden trail), ``water``
(not walkable unless a deck covers it), ``obstacle`` (blocks walking: walls, trunks,
rocks, poles), ``decor`` (neither: tree crowns, ceilings, rails painted on the floor).

Collisions: surfaces (``floor``/``deck``/``ground``) collide with the robot's feet, and
``solid`` obstacles (room walls) with its feet and trunk; everything else is visual (MJX
cost is dominated by contact pairs): the planner keeps robots away from it.

Rotations are written as quaternions (``w x y z``) so the MJCF does not depend on the
world's ``<compiler angle=...>`` setting. Lengths are metres, angles radians.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mpjax.errors import UserError

#: Geom group of transparent (glass) geoms (``mpjax.sim.world.GLASS_GROUP``).
GLASS_GROUP = 3
ROLES = ("floor", "deck", "ground", "water", "obstacle", "decor")
TYPES = ("plane", "box", "sphere", "capsule", "ellipsoid")


def quat_from_euler(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0):
    """Quaternion ``(w, x, y, z)`` of ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
    (radians)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


def quat_to_matrix(quat) -> np.ndarray:
    """Rotation matrix ``[3, 3]`` (local -> world) of a unit quaternion ``(w, x, y,
    z)``."""
    w, x, y, z = (float(q) for q in quat)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclasses.dataclass(frozen=True)
class Geom:
    """One primitive geom of a scene.

    Attributes:
        name: unique geom name; its prefix picks a procedural texture in the camera
            (``tiles_``, ``bark_``, ``water_``, ``grass_``, ``gravel_``, ...).
        type: ``plane``, ``box``, ``sphere``, ``capsule`` or ``ellipsoid``.
        size: MJCF size: plane/box half extents, sphere ``(r,)``, capsule ``(r,)``
            (with ``fromto``), ellipsoid semi-axes. Metres.
        pos: centre ``(x, y, z)`` in metres (ignored for capsules given ``fromto``).
        quat: orientation ``(w, x, y, z)``.
        fromto: capsule end points ``(x1, y1, z1, x2, y2, z2)``.
        rgba: colour and opacity in ``[0, 1]``.
        role: one of :data:`ROLES` (see module docstring).
        group: MJCF geom group (:data:`GLASS_GROUP` for glass).
        on_map: whether the top-down map shows it (ceilings do not).
        solid: an obstacle the robot physically collides with (class ``wall``); other
            obstacles are kept away by the planner only (fewer MJX contact pairs).
    """

    name: str
    type: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    fromto: tuple[float, ...] | None = None
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    role: str = "obstacle"
    group: int = 0
    on_map: bool = True
    solid: bool = False

    def __post_init__(self):
        if self.type not in TYPES:
            raise UserError(f"geom {self.name}: unsupported type {self.type!r}")
        if self.role not in ROLES:
            raise UserError(f"geom {self.name}: unknown role {self.role!r}")
        if self.type == "capsule" and self.fromto is None:
            raise UserError(f"capsule {self.name} needs fromto")

    def xml(self) -> str:
        """The ``<geom .../>`` element, using :mod:`mpjax.sim.world`'s geom classes.

        Surfaces (``floor``/``deck``/``ground``) are class ``terrain`` (feet stand on
        them; group 2, which the spawn ray looks for); glass is class ``glass``
        (group 3, colliding only if ``solid``); ``solid`` obstacles are class ``wall``
        (feet and trunk collide); everything else is visual only (no class).
        """
        attrs = [f'name="{self.name}"']
        if self.role in ("floor", "deck", "ground"):
            attrs.append('class="terrain"')
        elif self.group == GLASS_GROUP:
            attrs.append('class="glass"')
            if not self.solid:
                attrs.append('contype="0" conaffinity="0"')
        elif self.role == "obstacle" and self.solid:
            attrs.append('class="wall"')
        elif self.group != 0:
            attrs.append(f'group="{self.group}"')
        size = self.size
        if self.type == "plane" and len(size) == 2:
            size = (*size, 0.1)
        attrs += [f'type="{self.type}"', f'size="{_fmt(size)}"']
        if self.fromto is not None:
            attrs.append(f'fromto="{_fmt(self.fromto)}"')
        else:
            attrs.append(f'pos="{_fmt(self.pos)}"')
            if tuple(self.quat) != (1.0, 0.0, 0.0, 0.0):
                attrs.append(f'quat="{_fmt(self.quat)}"')
        attrs.append(f'rgba="{_fmt(self.rgba)}"')
        return "<geom " + " ".join(attrs) + "/>"


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def box(name, center, half, yaw=0.0, pitch=0.0, roll=0.0, **kw) -> Geom:
    """A box centred at ``center`` with half extents ``half``, rotated by Z-Y-X
    angles."""
    return Geom(
        name,
        "box",
        tuple(half),
        tuple(center),
        quat_from_euler(roll, pitch, yaw),
        **kw,
    )


def wall(name, start, end, height, thickness=0.15, z0=0.0, **kw) -> Geom:
    """A vertical wall slab from ``start (x, y)`` to ``end (x, y)``, ``height`` tall."""
    (x0, y0), (x1, y1) = start, end
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)
    center = ((x0 + x1) / 2, (y0 + y1) / 2, z0 + height / 2)
    return box(name, center, (length / 2, thickness / 2, height / 2), yaw=yaw, **kw)


def ramp(name, start, end, z0, z1, width, thickness=0.1, **kw) -> Geom:
    """A straight ramp whose top surface rises from ``(start, z0)`` to ``(end, z1)``.

    Args:
        start, end: ``(x, y)`` of the two ends of the top surface's centre line, metres.
        z0, z1: heights of the top surface at the two ends, metres.
        width: across the ramp, metres. thickness: of the slab, metres.
    """
    (x0, y0), (x1, y1) = start, end
    horizontal = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)
    pitch = -math.atan2(z1 - z0, horizontal)
    length = math.hypot(horizontal, z1 - z0)
    quat = quat_from_euler(0.0, pitch, yaw)
    normal = quat_to_matrix(quat)[:, 2]
    top = np.array([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2])
    center = top - 0.5 * thickness * normal
    kw.setdefault("role", "floor")
    half = (length / 2, width / 2, thickness / 2)
    return Geom(name, "box", half, tuple(float(c) for c in center), quat, **kw)


def capsule(name, p1, p2, radius, **kw) -> Geom:
    """A capsule of ``radius`` between points ``p1`` and ``p2`` (x, y, z)."""
    return Geom(name, "capsule", (radius,), fromto=(*p1, *p2), **kw)


def ellipsoid(name, center, radii, yaw=0.0, **kw) -> Geom:
    """An ellipsoid with semi-axes ``radii`` (x, y, z) rotated by ``yaw`` about z."""
    return Geom(
        name, "ellipsoid", tuple(radii), tuple(center), quat_from_euler(0, 0, yaw), **kw
    )


def sphere(name, center, radius, **kw) -> Geom:
    """A sphere."""
    return Geom(name, "sphere", (radius,), tuple(center), **kw)


def plane(name, center, half, yaw=0.0, **kw) -> Geom:
    """A finite plane (half extents ``(hx, hy)``) facing +z."""
    kw.setdefault("role", "floor")
    return Geom(
        name, "plane", tuple(half), tuple(center), quat_from_euler(0, 0, yaw), **kw
    )


@dataclasses.dataclass(frozen=True)
class MocapBody:
    """A kinematically driven body (``mocap="true"``), e.g. the cart on its track.

    Attributes:
        name: body name.
        geoms: geoms in the body's frame (their ``pos``/``fromto`` are body-relative).
        pos: initial position (x, y, z), metres.
    """

    name: str
    geoms: tuple[Geom, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def xml(self) -> str:
        inner = "\n    ".join(g.xml() for g in self.geoms)
        return (
            f'<body name="{self.name}" mocap="true" pos="{_fmt(self.pos)}">\n'
            f"    {inner}\n</body>"
        )


def shifted(g: Geom, offset) -> Geom:
    """``g`` moved by ``offset`` ``(dx, dy, dz)`` metres."""
    if g.fromto is not None:
        f = g.fromto
        o = offset
        return dataclasses.replace(
            g,
            fromto=(
                f[0] + o[0],
                f[1] + o[1],
                f[2] + o[2],
                f[3] + o[0],
                f[4] + o[1],
                f[5] + o[2],
            ),
        )
    return dataclasses.replace(
        g, pos=tuple(p + o for p, o in zip(g.pos, offset, strict=True))
    )
