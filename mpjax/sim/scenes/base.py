"""Shared scene machinery: primitive geoms, MJCF text, occupancy grids and top-down
maps.

A scene is a list of :class:`Geom` records (boxes, spheres, capsules, ellipsoids and
planes only: ``mjx.ray`` silently misses cylinders and height fields). From that
one list we derive, so that they can never disagree:

* the MJCF ``<worldbody>`` children (``Scene.worldbody_xml``),
* the walkable-region grid (``Scene.occupancy``) used by the planner, from each geom's
  ``role`` and its exact footprint (the set of vertical lines that hit it),
* a z-buffered top-down picture (``Scene.map_image()``).

Roles: ``floor`` (walkable surface: ground, ramps, bridge decks), ``deck`` (walkable and
it re-opens cells that ``water`` closed), ``ground`` (a surface the feet stand on that
the planner must avoid, e.g. the lawn beside a garden trail), ``water`` (not walkable
unless a deck covers it), ``obstacle`` (blocks walking: walls, trunks, rocks, poles),
``decor`` (neither: tree crowns, ceilings, rails painted on the floor).

Collisions: surfaces (``floor``/``deck``/``ground``) collide with the robot's feet, and
``solid`` obstacles (room walls) with its feet and trunk; everything else is visual (MJX
cost is dominated by contact pairs): the planner keeps robots away from it.

Rotations are written as quaternions (``w x y z``) so the MJCF does not depend on the
world's ``<compiler angle=...>`` setting. Lengths are metres, angles radians.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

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


class Occupancy(NamedTuple):
    """A walkable-region grid.

    Attributes:
        walkable: bool ``[ny, nx]``; ``walkable[iy, ix]`` covers the square with
            lower-left corner ``origin + (ix, iy) * resolution``.
        resolution: cell size, metres.
        origin: world ``(x, y)`` of the lower-left corner of cell ``(0, 0)``, metres.
    """

    walkable: np.ndarray
    resolution: float
    origin: tuple[float, float]

    @property
    def shape(self) -> tuple[int, int]:
        return self.walkable.shape

    def to_cell(self, xy) -> np.ndarray:
        """World ``[..., 2]`` (x, y) -> integer cells ``[..., 2]`` (iy, ix), clipped."""
        xy = np.asarray(xy, dtype=np.float64)
        ix = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(int)
        iy = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(int)
        ny, nx = self.walkable.shape
        return np.stack([np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)], axis=-1)

    def cell_center(self, cells) -> np.ndarray:
        """Cells ``[..., 2]`` (iy, ix) -> world centres ``[..., 2]`` (x, y), metres."""
        cells = np.asarray(cells)
        x = self.origin[0] + (cells[..., 1] + 0.5) * self.resolution
        y = self.origin[1] + (cells[..., 0] + 0.5) * self.resolution
        return np.stack([x, y], axis=-1)


def grid_centres(bounds, resolution) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates ``(X, Y)``, each ``[ny, nx]``, covering ``bounds``."""
    xmin, xmax, ymin, ymax = bounds
    nx = int(math.ceil((xmax - xmin) / resolution - 1e-9))
    ny = int(math.ceil((ymax - ymin) / resolution - 1e-9))
    xs = xmin + (np.arange(nx) + 0.5) * resolution
    ys = ymin + (np.arange(ny) + 0.5) * resolution
    return np.meshgrid(xs, ys)


def footprint(geom: Geom, X: np.ndarray, Y: np.ndarray):
    """Which vertical lines through ``(X, Y)`` hit ``geom``, and the top height there.

    Args:
        geom: the geom (world frame).
        X, Y: ``[...]`` world coordinates, metres.

    Returns:
        ``(hit, top)``: bool ``[...]`` and float ``[...]`` (z of the highest point
        of the geom on that line, metres; ``-inf`` where not hit).
    """
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if geom.type == "capsule":
        x1, y1, z1, x2, y2, z2 = geom.fromto
        r = geom.size[0]
        dx, dy = x2 - x1, y2 - y1
        seg2 = dx * dx + dy * dy
        if seg2 < 1e-12:
            s = np.zeros_like(X)
        else:
            s = np.clip(((X - x1) * dx + (Y - y1) * dy) / seg2, 0.0, 1.0)
        d2 = (X - (x1 + s * dx)) ** 2 + (Y - (y1 + s * dy)) ** 2
        hit = d2 <= r * r
        zc = z1 + s * (z2 - z1)
        top = np.where(hit, zc + np.sqrt(np.maximum(r * r - d2, 0.0)), -np.inf)
        return hit, top
    R = quat_to_matrix(geom.quat)
    rel = np.stack(
        [X - geom.pos[0], Y - geom.pos[1], -np.full_like(X, geom.pos[2])], -1
    )
    a = rel @ R  # local coordinates of the line's z=0 point: R^T rel  [..., 3]
    b = R[2, :]  # local direction of world +z  [3]
    if geom.type == "plane":
        hx, hy = geom.size[0], geom.size[1]
        if abs(b[2]) < 1e-9:
            return np.zeros(X.shape, bool), np.full(X.shape, -np.inf)
        t = -a[..., 2] / b[2]
        q = a + t[..., None] * b
        hit = (np.abs(q[..., 0]) <= hx) & (np.abs(q[..., 1]) <= hy)
        return hit, np.where(hit, t, -np.inf)
    if geom.type == "box":
        half = np.asarray(geom.size[:3], dtype=np.float64)
        lo = np.full(X.shape, -np.inf)
        hi = np.full(X.shape, np.inf)
        inside = np.ones(X.shape, bool)
        for i in range(3):
            if abs(b[i]) < 1e-9:
                inside &= np.abs(a[..., i]) <= half[i]
            else:
                t0 = (-half[i] - a[..., i]) / b[i]
                t1 = (half[i] - a[..., i]) / b[i]
                lo = np.maximum(lo, np.minimum(t0, t1))
                hi = np.minimum(hi, np.maximum(t0, t1))
        hit = inside & (lo <= hi)
        return hit, np.where(hit, hi, -np.inf)
    radii = (
        np.full(3, geom.size[0])
        if geom.type == "sphere"
        else np.asarray(geom.size[:3], dtype=np.float64)
    )
    qa = np.sum((b / radii) ** 2)
    qb = 2.0 * np.sum(a * b / radii**2, axis=-1)
    qc = np.sum((a / radii) ** 2, axis=-1) - 1.0
    disc = qb * qb - 4 * qa * qc
    hit = disc >= 0
    top = np.where(hit, (-qb + np.sqrt(np.maximum(disc, 0.0))) / (2 * qa), -np.inf)
    return hit, top


def _bbox(g: Geom):
    """A conservative world ``(xmin, xmax, ymin, ymax)`` of ``g`` (None: unbounded)."""
    if g.type == "plane":
        return None
    if g.type == "capsule":
        f, r = g.fromto, g.size[0]
        return (
            min(f[0], f[3]) - r,
            max(f[0], f[3]) + r,
            min(f[1], f[4]) - r,
            max(f[1], f[4]) + r,
        )
    reach = g.size[0] if g.type == "sphere" else float(np.linalg.norm(g.size[:3]))
    return (g.pos[0] - reach, g.pos[0] + reach, g.pos[1] - reach, g.pos[1] + reach)


def _window(g: Geom, X: np.ndarray, Y: np.ndarray, margin: float):
    """Index slices of the grid ``(X, Y)`` that can contain ``g`` (or everything)."""
    box_ = _bbox(g)
    if box_ is None:
        return slice(None), slice(None)
    xs, ys = X[0], Y[:, 0]
    ix = np.nonzero((xs >= box_[0] - margin) & (xs <= box_[1] + margin))[0]
    iy = np.nonzero((ys >= box_[2] - margin) & (ys <= box_[3] + margin))[0]
    if ix.size == 0 or iy.size == 0:
        return slice(0, 0), slice(0, 0)
    return slice(iy[0], iy[-1] + 1), slice(ix[0], ix[-1] + 1)


def rasterize_walkable(geoms, bounds, resolution) -> Occupancy:
    """The walkable grid of ``geoms`` inside ``bounds`` (see module docstring for
    roles)."""
    X, Y = grid_centres(bounds, resolution)
    floor = np.zeros(X.shape, bool)
    water = np.zeros(X.shape, bool)
    deck = np.zeros(X.shape, bool)
    blocked = np.zeros(X.shape, bool)
    # Obstacles are rasterized conservatively: a cell is blocked if any of 4 x 4 sample
    # points inside it hits (thin rails and poles are not lost between cell centres).
    offsets = (np.arange(4) + 0.5) / 4 - 0.5
    for g in geoms:
        if g.role in ("decor", "ground"):
            continue
        rows, cols = _window(g, X, Y, resolution)
        Xw, Yw = X[rows, cols], Y[rows, cols]
        if g.role == "obstacle":
            hit = np.zeros(Xw.shape, bool)
            for ox in offsets:
                for oy in offsets:
                    hit |= footprint(g, Xw + ox * resolution, Yw + oy * resolution)[0]
        else:
            hit, _ = footprint(g, Xw, Yw)
        target = {"floor": floor, "water": water, "deck": deck, "obstacle": blocked}
        target[g.role][rows, cols] |= hit
    walkable = ((floor & ~water) | deck) & ~blocked
    return Occupancy(walkable, float(resolution), (float(bounds[0]), float(bounds[2])))


def render_map(geoms, bounds, resolution, background=(0.2, 0.2, 0.2)) -> np.ndarray:
    """Top-down orthographic picture of ``geoms``: uint8 RGB ``[ny, nx, 3]``.

    Row 0 is the *lowest* y (show with ``imshow(img, origin="lower", extent=...)``).
    Each pixel shows the highest map-visible geom over it, shaded by height so that
    raised things read as raised; translucent geoms are alpha-blended over it.
    """
    X, Y = grid_centres(bounds, resolution)
    depth = np.full(X.shape, -np.inf)
    colour = np.broadcast_to(np.asarray(background, float), (*X.shape, 3)).copy()
    translucent = []
    for g in geoms:
        if not g.on_map:
            continue
        hit, top = np.zeros(X.shape, bool), np.full(X.shape, -np.inf)
        rows, cols = _window(g, X, Y, resolution)
        hit[rows, cols], top[rows, cols] = footprint(g, X[rows, cols], Y[rows, cols])
        if g.rgba[3] < 0.99:
            translucent.append((g, hit, top))
            continue
        nearer = hit & (top > depth)
        depth = np.where(nearer, top, depth)
        shade = np.clip(0.8 + 0.1 * top, 0.6, 1.15)[..., None]
        colour = np.where(nearer[..., None], np.asarray(g.rgba[:3]) * shade, colour)
    for g, hit, top in translucent:
        over = (hit & (top > depth))[..., None]
        alpha = max(g.rgba[3], 0.25)
        blended = (1 - alpha) * colour + alpha * np.asarray(g.rgba[:3])
        colour = np.where(over, blended, colour)
    return np.clip(colour * 255.0, 0, 255).astype(np.uint8)


class LightSpec(NamedTuple):
    """Stand-in for ``mpjax.sim.camera.Light`` while the camera module is absent."""

    direction: Any
    colour: Any
    intensity: Any
    ambient: Any


def make_light(direction, colour, intensity, ambient):
    """A ``camera.Light`` (or :class:`LightSpec` if the camera module is not there)."""
    try:
        from mpjax.sim.camera import Light
    except ImportError:
        Light = LightSpec
    return Light(direction, colour, intensity, ambient)


def constant_light(
    direction=(-0.4, -0.3, -1.0), colour=(1.0, 1.0, 1.0), intensity=1.0, ambient=0.35
) -> Callable:
    """A time-independent light: ``light_at(t)`` returns the same light for any
    ``t``."""
    import jax.numpy as jnp

    d = np.asarray(direction, np.float32)
    d = d / np.linalg.norm(d)

    def light_at(t):
        del t
        return make_light(
            jnp.asarray(d),
            jnp.asarray(colour, jnp.float32),
            jnp.asarray(intensity, jnp.float32),
            jnp.asarray(ambient, jnp.float32),
        )

    return light_at


def no_mocap(t):
    """``mocap_at`` of a scene without moving bodies: empty ``[0, 3]`` and ``[0,
    4]``."""
    import jax.numpy as jnp

    del t
    return jnp.zeros((0, 3), jnp.float32), jnp.zeros((0, 4), jnp.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A generated scene.

    Attributes:
        name: scene name (``aliased``, ``dynamic_indoor``, ``forest_cave_river``,
        ``eden``).
        params: the documented parameters it was generated from (a frozen dataclass).
        seed: the seed of its random layout.
        geoms: the static geoms (world frame).
        mocap_bodies: moving bodies (driven by :meth:`mocap_at`).
        bounds: ``(xmin, xmax, ymin, ymax)`` of the scene, metres.
        occupancy: the walkable region (before inflating by the robot's radius).
        landmarks: name -> ``(x, y)`` world position, metres.
        spawn_region: bool grid like ``occupancy.walkable`` where robots may start.
        light_fn: ``t [s] -> Light`` (jittable).
        mocap_fn: ``t [s] -> (pos [M, 3], quat [M, 4])`` (jittable).
        assets_xml: MJCF ``<asset>`` children (may be empty).
    """

    name: str
    params: Any
    seed: int
    geoms: tuple[Geom, ...]
    mocap_bodies: tuple[MocapBody, ...]
    bounds: tuple[float, float, float, float]
    occupancy: Occupancy
    landmarks: dict[str, tuple[float, float]]
    spawn_region: np.ndarray
    light_fn: Callable = dataclasses.field(default=None, repr=False)
    mocap_fn: Callable = dataclasses.field(default=no_mocap, repr=False)
    assets_xml: str = ""

    @property
    def worldbody_xml(self) -> str:
        """The ``<worldbody>`` children: static geoms then mocap bodies."""
        lines = [g.xml() for g in self.geoms] + [b.xml() for b in self.mocap_bodies]
        return "\n".join(lines)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` for ``imshow(..., extent=scene.extent)``."""
        return self.bounds

    def light_at(self, t):
        """Light at time ``t`` (seconds, scalar; jittable)."""
        return self.light_fn(t)

    def mocap_at(self, t):
        """Mocap poses at ``t`` seconds: ``(pos [M, 3] m, quat [M, 4])`` (jittable)."""
        return self.mocap_fn(t)

    def map_image(self, resolution: float | None = None) -> np.ndarray:
        """Top-down RGB picture (uint8 ``[ny, nx, 3]``, row 0 at ``bounds`` ymin).

        Args:
            resolution: metres per pixel (default: the occupancy resolution).
        """
        res = self.occupancy.resolution if resolution is None else float(resolution)
        geoms = list(self.geoms)
        for body in self.mocap_bodies:  # drawn at their initial pose
            geoms += [_shift(g, body.pos) for g in body.geoms]
        return render_map(geoms, self.bounds, res)

    def describe(self) -> dict:
        """JSON-ready record of the scene (name, seed, parameters, landmarks, sizes)."""
        from mpjax.config import to_dict

        return {
            "name": self.name,
            "seed": self.seed,
            "params": to_dict(self.params),
            "bounds": list(self.bounds),
            "landmarks": {k: list(v) for k, v in self.landmarks.items()},
            "n_geoms": len(self.geoms),
            "n_mocap": len(self.mocap_bodies),
            "occupancy_resolution": self.occupancy.resolution,
        }


def _shift(g: Geom, offset) -> Geom:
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


def finish(
    name,
    params,
    seed,
    geoms,
    bounds,
    resolution,
    landmarks,
    *,
    spawn=None,
    mocap_bodies=(),
    light_fn=None,
    mocap_fn=no_mocap,
    assets_xml="",
) -> Scene:
    """Assemble a :class:`Scene`: check names, rasterize the walkable region.

    Args:
        spawn: optional bool grid (same shape as the occupancy) or a function
            ``(X, Y) -> bool`` of cell centres restricting where robots start.
    """
    names = [g.name for g in geoms] + [g.name for b in mocap_bodies for g in b.geoms]
    dupes = {n for n in names if names.count(n) > 1}
    if dupes:
        raise UserError(f"scene {name}: duplicate geom names {sorted(dupes)}")
    occupancy = rasterize_walkable(geoms, bounds, resolution)
    if spawn is None:
        spawn_region = occupancy.walkable.copy()
    elif callable(spawn):
        X, Y = grid_centres(bounds, resolution)
        spawn_region = np.asarray(spawn(X, Y), bool) & occupancy.walkable
    else:
        spawn_region = np.asarray(spawn, bool) & occupancy.walkable
    return Scene(
        name=name,
        params=params,
        seed=int(seed),
        geoms=tuple(geoms),
        mocap_bodies=tuple(mocap_bodies),
        bounds=tuple(float(b) for b in bounds),
        occupancy=occupancy,
        landmarks={k: (float(v[0]), float(v[1])) for k, v in landmarks.items()},
        spawn_region=spawn_region,
        light_fn=light_fn if light_fn is not None else constant_light(),
        mocap_fn=mocap_fn,
        assets_xml=assets_xml,
    )
