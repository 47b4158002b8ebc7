"""Waypoint planning on the host (NumPy/SciPy, once per scene) for the navigation
follower of :mod:`mpjax.sim.navigation`.

* :func:`inflate` shrinks the walkable grid by the robot's radius (free space),
* :func:`make_plan` samples a pool of ``n_goals`` reachable waypoints in the largest
  connected free region and computes, for each, the exact shortest-path *distance
  field* over the 8-connected grid (Dijkstra from the goal, SciPy's C implementation).
  Cells near obstacles cost more (``margin_cost``), obstacles much more
  (``obstacle_cost``), so the field is finite everywhere and a robot that ends up in
  the margin (or inside a visual-only obstacle) is led back out;
* :func:`astar` is a plain A* for single queries (tests, plots); descending a distance
  field (:func:`descend`) gives a path of the same cost.

Grid conventions follow :class:`mpjax.sim.scenes.occupancy.Occupancy`: cell
``(iy, ix)``, world ``x = origin_x + (ix + 0.5) * resolution``. Metres.
"""

from __future__ import annotations

import heapq
import math
from typing import NamedTuple

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mpjax.errors import UserError, require
from mpjax.sim.navigation import MOVES, NavConfig, NavPlan, validate

DEFAULT_NAV = NavConfig()


class HostPlan(NamedTuple):
    """What :func:`make_plan` computes besides the device plan (for sampling and plots).

    Attributes:
        free: bool ``[ny, nx]``: walkable and at least ``robot_radius`` from obstacles.
        component: bool ``[ny, nx]``: the largest 8-connected region of ``free``.
        goal_cells: int ``[K, 2]``: (iy, ix) of the goals.
        cost: float ``[ny, nx]``: per-cell cost multiplier.
    """

    free: np.ndarray
    component: np.ndarray
    goal_cells: np.ndarray
    cost: np.ndarray


def inflate(walkable: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells of ``walkable`` farther than ``radius_cells`` (cell units) from any
    non-walkable cell or the grid border."""
    walkable = np.asarray(walkable, bool)
    padded = np.pad(walkable, 1, constant_values=False).astype(np.uint8)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return walkable & (dist > radius_cells)


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a bool grid (all False if empty)."""
    n, labels = cv2.connectedComponents(np.asarray(mask, np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def cost_map(walkable, free, cfg: NavConfig) -> np.ndarray:
    """Per-cell cost multiplier: 1 in free space, ``margin_cost`` near obstacles,
    ``obstacle_cost`` in non-walkable cells."""
    walkable = np.asarray(walkable, bool)
    cost = np.where(free, 1.0, cfg.margin_cost)
    return np.where(walkable, cost, cfg.obstacle_cost)


def _graph(cost: np.ndarray, resolution: float):
    """Sparse directed 8-connected graph with edge cost = length * max(cell costs)."""
    ny, nx = cost.shape
    index = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, weights = [], [], []
    for dy, dx in MOVES:
        ys = slice(max(0, -dy), ny - max(0, dy))
        xs = slice(max(0, -dx), nx - max(0, dx))
        ys2 = slice(max(0, dy), ny - max(0, -dy))
        xs2 = slice(max(0, dx), nx - max(0, -dx))
        c = np.maximum(cost[ys, xs], cost[ys2, xs2])
        if dy and dx:  # diagonal: also pay the two cells it passes between
            c = np.maximum(c, np.maximum(cost[ys2, xs], cost[ys, xs2]))
        length = resolution * (math.sqrt(2.0) if dy and dx else 1.0)
        rows.append(index[ys, xs].ravel())
        cols.append(index[ys2, xs2].ravel())
        weights.append((length * c).ravel())
    return csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(ny * nx, ny * nx),
    )


def distance_fields(cost: np.ndarray, resolution: float, goal_cells) -> np.ndarray:
    """Shortest-path cost (m, cost-weighted) from every cell to each goal.

    Args:
        cost: ``[ny, nx]`` per-cell cost multipliers (>= 1).
        resolution: cell size (m).
        goal_cells: int ``[K, 2]`` (iy, ix).

    Returns:
        float32 ``[K, ny, nx]``.
    """
    ny, nx = cost.shape
    goal_cells = np.asarray(goal_cells).reshape(-1, 2)
    graph = _graph(cost, resolution)
    sources = goal_cells[:, 0] * nx + goal_cells[:, 1]
    # edges point from a cell to its neighbour; distances *to* the goal need the
    # reversed graph (edge costs are symmetric here, but keep it exact)
    dist = dijkstra(graph.T.tocsr(), directed=True, indices=sources)
    return dist.reshape(len(sources), ny, nx).astype(np.float32)


def sample_goals(
    component: np.ndarray, resolution: float, n: int, spacing: float, seed: int
) -> np.ndarray:
    """``n`` distinct cells of ``component`` at least ``spacing`` m apart where
    possible.

    Returns:
        int ``[n, 2]`` (iy, ix).
    """
    cells = np.argwhere(component)
    require(len(cells) >= n, f"navigation: only {len(cells)} free cells for {n} goals")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(cells))
    chosen: list[np.ndarray] = []
    min_cells = spacing / resolution
    for relax in (1.0, 0.5, 0.25, 0.0):
        for i in order:
            if len(chosen) == n:
                break
            c = cells[i]
            if any((c == q).all() for q in chosen):
                continue
            if chosen and min_cells * relax > 0:
                d = np.min(np.hypot(*(np.asarray(chosen) - c).T))
                if d < min_cells * relax:
                    continue
            chosen.append(c)
        if len(chosen) == n:
            break
    return np.asarray(chosen, np.int64)


def make_plan(occupancy, cfg: NavConfig = DEFAULT_NAV, seed: int = 0):
    """Goal pool and distance fields of a scene's walkable grid.

    Args:
        occupancy: :class:`mpjax.sim.scenes.occupancy.Occupancy`.
        cfg: navigation settings.
        seed: seed of the goal sampling.

    Returns:
        ``(plan, host)``: :class:`NavPlan` (NumPy arrays; ``jnp.asarray`` them or pass
        them to jit) and :class:`HostPlan`.
    """
    validate(cfg)
    res = float(occupancy.resolution)
    free = inflate(occupancy.walkable, cfg.robot_radius / res)
    component = largest_component(free)
    require(
        component.sum() >= cfg.n_goals,
        f"navigation: the free space ({int(component.sum())} cells after inflating by "
        f"robot_radius={cfg.robot_radius} m) is too small for {cfg.n_goals} goals",
    )
    goals = sample_goals(component, res, cfg.n_goals, cfg.goal_spacing, seed)
    cost = cost_map(occupancy.walkable, free, cfg)
    fields = distance_fields(cost, res, goals)
    goal_xy = occupancy.cell_center(goals).astype(np.float32)
    plan = NavPlan(
        fields=fields,
        goal_xy=goal_xy,
        origin=np.asarray(occupancy.origin, np.float32),
        resolution=np.float32(res),
    )
    return plan, HostPlan(free, component, goals, cost)


def sample_spawns(
    host: HostPlan, occupancy, n: int, seed: int, region=None
) -> np.ndarray:
    """``n`` start poses in the navigable component (optionally ``& region``).

    Returns:
        float32 ``[n, 3]``: x (m), y (m), yaw (rad).
    """
    mask = (
        host.component if region is None else host.component & np.asarray(region, bool)
    )
    cells = np.argwhere(mask)
    if len(cells) == 0:
        raise UserError("navigation: no free cell in the spawn region")
    rng = np.random.default_rng(seed)
    pick = cells[rng.integers(0, len(cells), size=n)]
    xy = occupancy.cell_center(pick)
    yaw = rng.uniform(-math.pi, math.pi, size=n)
    return np.concatenate([xy, yaw[:, None]], axis=1).astype(np.float32)


def astar(cost: np.ndarray, start, goal, resolution: float = 1.0, max_cost=None):
    """A* over the 8-connected grid with the edge costs of :func:`distance_fields`.

    Args:
        cost: ``[ny, nx]`` cost multipliers (cells with ``cost > max_cost`` are walls).
        start, goal: ``(iy, ix)``.
        resolution: cell size (m).
        max_cost: cells costlier than this are impassable (default: none are).

    Returns:
        ``(path, length)``: int ``[P, 2]`` cells from start to goal and the path cost
        (m); ``(None, inf)`` if unreachable.
    """
    cost = np.asarray(cost, np.float64)
    ny, nx = cost.shape
    start, goal = tuple(int(v) for v in start), tuple(int(v) for v in goal)
    blocked = np.zeros(cost.shape, bool) if max_cost is None else cost > max_cost
    if blocked[start] or blocked[goal]:
        return None, math.inf

    def h(c):  # octile distance: admissible since every cost multiplier is >= 1
        dy, dx = abs(c[0] - goal[0]), abs(c[1] - goal[1])
        return resolution * (max(dy, dx) + (math.sqrt(2) - 1) * min(dy, dx))

    g = {start: 0.0}
    parent = {start: None}
    heap = [(h(start), 0.0, start)]
    closed = set()
    while heap:
        _, gc, c = heapq.heappop(heap)
        if c in closed:
            continue
        if c == goal:
            path = [c]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return np.asarray(path[::-1]), gc
        closed.add(c)
        for dy, dx in MOVES:
            n = (c[0] + dy, c[1] + dx)
            if not (0 <= n[0] < ny and 0 <= n[1] < nx) or blocked[n] or n in closed:
                continue
            w = max(cost[c], cost[n])
            if dy and dx:
                if blocked[c[0] + dy, c[1]] or blocked[c[0], c[1] + dx]:
                    continue
                w = max(w, cost[c[0] + dy, c[1]], cost[c[0], c[1] + dx])
            step = resolution * (math.sqrt(2.0) if dy and dx else 1.0) * w
            if gc + step < g.get(n, math.inf):
                g[n] = gc + step
                parent[n] = c
                heapq.heappush(heap, (gc + step + h(n), gc + step, n))
    return None, math.inf


def descend(field: np.ndarray, start, max_steps: int = 100000) -> np.ndarray:
    """Follow the steepest descent of a distance field from ``start`` (host, for plots).

    Returns:
        int ``[P, 2]`` cells from ``start`` to the field's minimum.
    """
    ny, nx = field.shape
    path = [tuple(int(v) for v in start)]
    for _ in range(max_steps):
        c = path[-1]
        best, best_v = c, field[c]
        for dy, dx in MOVES:
            n = (c[0] + dy, c[1] + dx)
            if 0 <= n[0] < ny and 0 <= n[1] < nx and field[n] < best_v:
                best, best_v = n, field[n]
        if best == c:
            break
        path.append(best)
    return np.asarray(path)
