"""Random-waypoint navigation: reachable goals, optimal grid paths, a pure-JAX follower.

Host side (NumPy/SciPy, once per scene):

* :func:`inflate` shrinks the walkable grid by the robot's radius (free space),
* :func:`make_plan` samples a pool of ``n_goals`` reachable waypoints in the largest
  connected free region and computes, for each, the exact shortest-path *distance
  field* over the 8-connected grid (Dijkstra from the goal, SciPy's C implementation).
  Cells near obstacles cost more (``margin_cost``), obstacles much more
  (``obstacle_cost``), so the field is finite everywhere and a robot that ends up in
  the margin (or inside a visual-only obstacle) is led back out;
* :func:`astar` is a plain A* for single queries (tests, plots); descending a distance
  field gives a path of the same cost.

Device side (pure JAX, one robot; vmap at the call site): :func:`nav_step` reads
the field of the robot's current goal only at the cells it needs (no per-robot
copies), follows its steepest descent ``lookahead`` metres ahead (the "carrot") and
steers to it: yaw rate proportional to the heading error, forward speed reduced while
turning. A goal is *reached* within ``goal_tolerance``; a robot whose distance-to-goal
has not improved by ``progress_eps`` for ``stuck_time`` seconds is *stuck*. Either way
it draws a new random goal from the pool and, since every field is a plan from
anywhere, its new plan starts where it stands: robots are re-planned, never
teleported.

Grid conventions follow :class:`mpjax.sim.scenes.base.Occupancy`: cell ``(iy, ix)``,
world ``x = origin_x + (ix + 0.5) * resolution``. Metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from typing import NamedTuple

import numpy as np

from mpjax.errors import UserError, require

# 8-connected moves (dy, dx), straight ones first
MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


@dataclasses.dataclass(frozen=True)
class NavConfig:
    """Static navigation settings.

    Attributes:
        robot_radius: free space keeps this distance from non-walkable cells (m).
        n_goals: size of the waypoint pool.
        goal_spacing: minimum distance between pool waypoints (m), relaxed if needed.
        lookahead: distance along the plan of the steering target (m).
        max_forward: forward speed command on straight paths (m/s).
        max_yaw_rate: yaw-rate command limit (rad/s).
        yaw_gain: yaw-rate command per radian of heading error (1/s).
        turn_in_place: heading error (rad) at and above which the forward command is 0.
        goal_tolerance: a goal counts as reached within this distance (m).
        stuck_time: no progress for this long means stuck (s).
        progress_eps: distance-to-goal decrease that counts as progress (m).
        margin_cost: cost multiplier of walkable cells closer than ``robot_radius``
            to an obstacle.
        obstacle_cost: cost multiplier of non-walkable cells.
        min_resolution: finest grid the follower supports (m); it walks at most
            ``lookahead / min_resolution`` cells ahead (a static loop length).
    """

    robot_radius: float = 0.35
    n_goals: int = 64
    goal_spacing: float = 1.0
    lookahead: float = 0.8
    max_forward: float = 0.5
    max_yaw_rate: float = 1.2
    yaw_gain: float = 2.0
    turn_in_place: float = 1.2
    goal_tolerance: float = 0.4
    stuck_time: float = 6.0
    progress_eps: float = 0.15
    margin_cost: float = 20.0
    obstacle_cost: float = 1000.0
    min_resolution: float = 0.05


def validate(cfg: NavConfig) -> None:
    """Raise :class:`UserError` naming the first bad field of ``cfg``."""
    for name in (
        "robot_radius",
        "lookahead",
        "min_resolution",
        "max_forward",
        "max_yaw_rate",
        "yaw_gain",
        "turn_in_place",
        "goal_tolerance",
        "stuck_time",
        "progress_eps",
    ):
        value = getattr(cfg, name)
        require(
            value > 0 and math.isfinite(value), f"nav.{name} must be > 0, got {value}"
        )
    require(cfg.n_goals >= 2, f"nav.n_goals must be >= 2, got {cfg.n_goals}")
    require(
        cfg.goal_spacing >= 0, f"nav.goal_spacing must be >= 0, got {cfg.goal_spacing}"
    )
    require(
        1.0 <= cfg.margin_cost <= cfg.obstacle_cost,
        f"nav: need 1 <= margin_cost <= obstacle_cost, got {cfg.margin_cost}, "
        f"{cfg.obstacle_cost}",
    )


class NavPlan(NamedTuple):
    """Device-side plan of a scene (arrays only, so it passes through jit).

    Attributes:
        fields: float32 ``[K, ny, nx]``: cost-weighted distance (m) to each goal.
        goal_xy: float32 ``[K, 2]``: the goals' world positions (m).
        origin: float32 ``[2]``: world (x, y) of the grid's lower-left corner (m).
        resolution: float32 ``[]``: cell size (m).
    """

    fields: object
    goal_xy: object
    origin: object
    resolution: object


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


class NavState(NamedTuple):
    """Navigation state of one robot (all scalars).

    Attributes:
        goal: int32: index of the current goal in the pool.
        best: float32: smallest distance-to-goal seen since the goal was set (m).
        since_progress: float32: time since ``best`` last improved (s).
        reached: int32: goals reached so far.
        replans: int32: times the robot was stuck and re-planned.
    """

    goal: object
    best: object
    since_progress: object
    reached: object
    replans: object


# ----------------------------------------------------------------------------- host


def inflate(walkable: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells of ``walkable`` farther than ``radius_cells`` (cell units) from any
    non-walkable cell or the grid border."""
    import cv2

    walkable = np.asarray(walkable, bool)
    padded = np.pad(walkable, 1, constant_values=False).astype(np.uint8)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return walkable & (dist > radius_cells)


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a bool grid (all False if empty)."""
    import cv2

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
    from scipy.sparse import csr_matrix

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
    from scipy.sparse.csgraph import dijkstra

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


def make_plan(occupancy, cfg: NavConfig = NavConfig(), seed: int = 0):
    """Goal pool and distance fields of a scene's walkable grid.

    Args:
        occupancy: :class:`mpjax.sim.scenes.base.Occupancy`.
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


# --------------------------------------------------------------------------- device


def nav_init(key, plan: NavPlan) -> NavState:
    """Initial state of one robot: a random first goal."""
    import jax
    import jax.numpy as jnp

    n_goals = plan.goal_xy.shape[0]
    return NavState(
        goal=jax.random.randint(key, (), 0, n_goals, dtype=jnp.int32),
        best=jnp.asarray(jnp.inf, jnp.float32),
        since_progress=jnp.zeros((), jnp.float32),
        reached=jnp.zeros((), jnp.int32),
        replans=jnp.zeros((), jnp.int32),
    )


def _cell(plan: NavPlan, position):
    import jax.numpy as jnp

    _, ny, nx = plan.fields.shape
    ij = jnp.floor((position - plan.origin) / plan.resolution).astype(jnp.int32)
    return jnp.clip(ij[1], 0, ny - 1), jnp.clip(ij[0], 0, nx - 1)


def _field_at(plan: NavPlan, goal, iy, ix):
    import jax.numpy as jnp

    _, ny, nx = plan.fields.shape
    iy = jnp.clip(iy, 0, ny - 1)
    ix = jnp.clip(ix, 0, nx - 1)
    return plan.fields.reshape(-1)[(goal * ny + iy) * nx + ix]


def carrot(plan: NavPlan, goal, position, lookahead: float, max_hops: int = 16):
    """Steering target: the cell ``lookahead`` m down the steepest descent of the field.

    Args:
        plan: the shared plan. goal: int32 goal index. position: ``[2]`` (m).
        lookahead: distance ahead (m); at most ``max_hops`` cells are walked.

    Returns:
        ``(target [2] (m), distance_to_goal [] (m, field value at position))``.
    """
    import jax
    import jax.numpy as jnp

    iy, ix = _cell(plan, position)
    here = _field_at(plan, goal, iy, ix)
    moves = jnp.asarray(MOVES, jnp.int32)  # [8, 2]
    n_hops = jnp.ceil(lookahead / plan.resolution)

    def hop(k, carry):
        iy, ix, value = carry
        ny_ = iy + moves[:, 0]
        nx_ = ix + moves[:, 1]
        vals = _field_at(plan, goal, ny_, nx_)  # [8] (clipped at the border)
        best = jnp.argmin(vals)
        better = (vals[best] < value) & (k < n_hops)
        return (
            jnp.where(better, ny_[best], iy),
            jnp.where(better, nx_[best], ix),
            jnp.where(better, vals[best], value),
        )

    iy, ix, _ = jax.lax.fori_loop(0, max_hops, hop, (iy, ix, here))
    _, ny, nx = plan.fields.shape
    iy, ix = jnp.clip(iy, 0, ny - 1), jnp.clip(ix, 0, nx - 1)
    cell = jnp.stack([ix, iy]).astype(jnp.float32)
    target = plan.origin + (cell + 0.5) * plan.resolution
    goal_xy = plan.goal_xy[goal]
    # close to the goal, aim at the goal itself
    near = jnp.sum((goal_xy - position) ** 2) < lookahead**2
    return jnp.where(near, goal_xy, target), here


def steer(position, heading, target, cfg: NavConfig):
    """Command ``[2]`` (forward m/s, yaw rate rad/s) turning towards ``target``."""
    import jax.numpy as jnp

    delta = target - position
    bearing = jnp.arctan2(delta[1], delta[0])
    error = jnp.mod(bearing - heading + jnp.pi, 2 * jnp.pi) - jnp.pi
    yaw = jnp.clip(cfg.yaw_gain * error, -cfg.max_yaw_rate, cfg.max_yaw_rate)
    forward = cfg.max_forward * jnp.clip(
        1.0 - jnp.abs(error) / cfg.turn_in_place, 0.0, 1.0
    )
    return jnp.stack([forward, yaw]).astype(jnp.float32)


def nav_step(
    key, state: NavState, position, heading, plan: NavPlan, cfg: NavConfig, dt: float
):
    """One navigation decision for ONE robot (vmap at the call site).

    Args:
        key: PRNG key (used when a new goal is drawn).
        state: :class:`NavState`.
        position: ``[2]`` world position (m). heading: ``[]`` yaw (rad).
        plan: :class:`NavPlan` (shared by all robots).
        cfg: static settings.
        dt: time since the last call (s).

    Returns:
        ``(state, command)``: the new state and ``[2]`` (forward m/s, yaw rate rad/s).
    """
    import jax
    import jax.numpy as jnp

    n_goals = plan.goal_xy.shape[0]
    max_hops = int(math.ceil(cfg.lookahead / cfg.min_resolution))
    target, here = carrot(plan, state.goal, position, cfg.lookahead, max_hops)
    improved = (here < state.best - cfg.progress_eps) | ~jnp.isfinite(state.best)
    best = jnp.where(improved, here, state.best)
    since = jnp.where(improved, 0.0, state.since_progress + dt)
    reached = (
        jnp.sum((plan.goal_xy[state.goal] - position) ** 2) < cfg.goal_tolerance**2
    )
    stuck = (since > cfg.stuck_time) & ~reached
    change = reached | stuck
    draw = jax.random.randint(key, (), 0, n_goals - 1, dtype=jnp.int32)
    new_goal = draw + (draw >= state.goal).astype(jnp.int32)  # any goal but this one
    goal = jnp.where(change, new_goal, state.goal)
    command = steer(position, heading, target, cfg)
    new_state = NavState(
        goal=goal.astype(jnp.int32),
        best=jnp.where(change, jnp.inf, best).astype(jnp.float32),
        since_progress=jnp.where(change, 0.0, since).astype(jnp.float32),
        reached=state.reached + reached.astype(jnp.int32),
        replans=state.replans + stuck.astype(jnp.int32),
    )
    return new_state, command
