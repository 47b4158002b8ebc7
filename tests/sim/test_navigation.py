"""Navigation: A* and the distance fields agree, paths go around walls, and the pure-JAX
follower drives a kinematic robot to its waypoints without entering obstacles."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.sim import navigation as nav
from mpjax.sim import planning
from mpjax.sim.scenes.occupancy import Occupancy


def _two_rooms(res=0.1):
    """8 x 4 m, a wall at x = 4 m with a 1 m door near the top (y in [3, 4))."""
    walk = np.ones((40, 80), bool)
    walk[:, 39:41] = False
    walk[30:40, 39:41] = True  # the door
    walk[0, :] = walk[-1, :] = walk[:, 0] = walk[:, -1] = False
    return Occupancy(walk, res, (0.0, 0.0))


def test_astar_goes_around_the_wall_and_matches_the_distance_field():
    occ = _two_rooms()
    cfg = nav.NavConfig(robot_radius=0.2, n_goals=4)
    free = planning.inflate(occ.walkable, cfg.robot_radius / occ.resolution)
    cost = planning.cost_map(occ.walkable, free, cfg)
    start, goal = (5, 10), (5, 70)  # bottom left -> bottom right
    path, length = planning.astar(cost, start, goal, occ.resolution)
    assert path is not None and tuple(path[0]) == start and tuple(path[-1]) == goal
    assert free[path[:, 0], path[:, 1]].all()  # never through the wall or its margin
    assert path[:, 0].max() >= 30  # it had to go up to the door
    # lower bound: straight lines via the door's lowest point (x = 4, y = 3)
    via_door = 2 * math.hypot(3.0, 2.5)
    assert via_door - 1e-6 <= length <= 1.1 * via_door
    field = planning.distance_fields(cost, occ.resolution, np.asarray([goal]))[0]
    assert field[start] == pytest.approx(length, rel=1e-5)
    down = planning.descend(field, start)
    assert tuple(down[-1]) == goal
    # a wall-blocked A* (obstacles impassable) finds the same cost in free space
    path2, length2 = planning.astar(cost, start, goal, occ.resolution, max_cost=1.0)
    assert length2 == pytest.approx(length, rel=1e-6)
    # no door -> unreachable when obstacles are impassable
    closed = occ.walkable.copy()
    closed[:, 39:41] = False
    free_c = planning.inflate(closed, 2.0)
    cost_c = planning.cost_map(closed, free_c, cfg)
    assert planning.astar(cost_c, start, goal, occ.resolution, max_cost=1.0)[0] is None


def test_plan_goals_are_reachable_and_spread():
    occ = _two_rooms()
    cfg = nav.NavConfig(robot_radius=0.25, n_goals=12, goal_spacing=1.0)
    plan, host = planning.make_plan(occ, cfg, seed=0)
    assert plan.fields.shape == (12, 40, 80) and np.isfinite(plan.fields).all()
    assert host.component[host.goal_cells[:, 0], host.goal_cells[:, 1]].all()
    d = np.hypot(*(plan.goal_xy[:, None] - plan.goal_xy[None]).transpose(2, 0, 1))
    assert d[~np.eye(12, dtype=bool)].min() >= 1.0 - 1e-6
    # reaching any goal from any free cell never needs an obstacle cell
    comp = np.argwhere(host.component)
    costs = plan.fields[:, comp[:, 0], comp[:, 1]]
    assert costs.max() < cfg.margin_cost * 20.0
    with pytest.raises(UserError, match="robot_radius"):
        planning.make_plan(occ, dataclasses.replace(cfg, robot_radius=-1.0))
    with pytest.raises(UserError, match="too small"):
        planning.make_plan(occ, dataclasses.replace(cfg, robot_radius=3.0))


def _unicycle_rollout(occ, cfg, n_robots, n_steps, dt, seed):
    plan_np, host = planning.make_plan(occ, cfg, seed=seed)
    plan = jax.tree.map(jnp.asarray, plan_np)
    spawn = planning.sample_spawns(host, occ, n_robots, seed=seed + 1)
    step_nav = jax.vmap(nav.nav_step, in_axes=(0, 0, 0, 0, None, None, None))

    def step(carry, key):
        position, heading, state = carry
        state, command = step_nav(
            jax.random.split(key, n_robots), state, position, heading, plan, cfg, dt
        )
        direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1)
        position = position + dt * command[:, :1] * direction
        heading = heading + dt * command[:, 1]
        return (position, heading, state), position

    k_init, k_run = jax.random.split(jax.random.key(seed))
    state = jax.vmap(nav.nav_init, in_axes=(0, None))(
        jax.random.split(k_init, n_robots), plan
    )
    carry = (jnp.asarray(spawn[:, :2]), jnp.asarray(spawn[:, 2]), state)
    run = jax.jit(lambda c, k: jax.lax.scan(step, c, k))
    (_, _, state), traj = run(carry, jax.random.split(k_run, n_steps))
    return state, np.asarray(traj)


def test_follower_reaches_waypoints_without_entering_walls():
    occ = _two_rooms()
    cfg = nav.NavConfig(robot_radius=0.3, n_goals=8, max_forward=0.6)
    state, traj = _unicycle_rollout(occ, cfg, n_robots=4, n_steps=1200, dt=0.1, seed=0)
    reached = np.asarray(state.reached)
    assert (reached >= 4).all(), reached  # 120 s at 0.6 m/s: several waypoints each
    assert (np.asarray(state.replans) == 0).all()
    cells = occ.to_cell(traj)
    assert occ.walkable[cells[..., 0], cells[..., 1]].all()
    # robots crossed between the rooms, through the door
    assert ((traj[..., 0] < 3.5).any(axis=0) & (traj[..., 0] > 4.5).any(axis=0)).all()


def test_stuck_robot_is_replanned_not_teleported():
    occ = _two_rooms()
    cfg = nav.NavConfig(robot_radius=0.3, n_goals=4, stuck_time=2.0)
    plan_np, host = planning.make_plan(occ, cfg, seed=0)
    plan = jax.tree.map(jnp.asarray, plan_np)
    state = nav.nav_init(jax.random.key(0), plan)
    position = jnp.asarray(plan_np.goal_xy[(int(state.goal) + 1) % 4])
    heading = jnp.float32(0.0)
    keys = jax.random.split(jax.random.key(1), 40)
    step = jax.jit(lambda k, s: nav.nav_step(k, s, position, heading, plan, cfg, 0.1))
    goals = []
    for key in keys:  # a robot that never moves: stuck after stuck_time
        state, command = step(key, state)
        goals.append(int(state.goal))
        assert command.shape == (2,)
    assert int(state.replans) >= 1
    assert len(set(goals)) >= 2  # a new goal was drawn
