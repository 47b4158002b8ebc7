"""Top-down views of a scene's geoms: the walkable-region grid the planner uses and a
z-buffered map picture, both from each geom's exact footprint (the set of vertical
lines that hit it), so that they can never disagree with the MJCF. Metres.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mpjax.sim.scenes.geoms import Geom, quat_to_matrix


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
