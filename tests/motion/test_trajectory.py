"""Trajectory generator: statistics, wall rule, confinement, exact integration."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.motion import (
    TrajectoryConfig,
    sample_trajectories,
    sample_trajectory,
    validate_trajectory_config,
    wall_turn,
)

CFG = TrajectoryConfig()


@pytest.fixture(scope="module")
def batch():
    sample = jax.jit(sample_trajectories, static_argnums=(1, 2))
    return jax.device_get(sample(jax.random.key(0), CFG, 4000))


def test_shapes_and_paper_defaults(batch):
    assert (CFG.arena_size, CFG.dt, CFG.speed_scale, CFG.turn_std, CFG.n_steps) == (
        1.2,
        0.1,
        0.18,
        2.304,
        20,
    )
    assert batch.velocity.shape == (4000, 20, 2)
    assert batch.position.shape == (4000, 21, 2)
    assert batch.heading.shape == (4000, 21)
    one = jax.eval_shape(lambda k: sample_trajectory(k, CFG), jax.random.key(1))
    assert one.velocity.shape == (20, 2) and one.position.shape == (21, 2)


def test_velocity_integrates_exactly_to_positions(batch):
    pos = batch.position.astype(np.float64)
    integrated = pos[:, :1] + np.cumsum(batch.velocity.astype(np.float64), axis=1)
    np.testing.assert_allclose(integrated, pos[:, 1:], atol=2e-6, rtol=0)
    # the step is literally position[t+1] - position[t]
    np.testing.assert_allclose(np.diff(pos, axis=1), batch.velocity, atol=1e-6, rtol=0)


def test_start_is_uniform_in_the_arena(batch):
    start = batch.position[:, 0]
    half = CFG.arena_size / 2
    assert np.all(np.abs(start) <= half)
    # uniform on [-0.6, 0.6]: mean 0, variance L^2 / 12
    np.testing.assert_allclose(start.mean(0), 0.0, atol=0.02)
    np.testing.assert_allclose(start.var(0), CFG.arena_size**2 / 12, rtol=0.05)


def test_speed_and_turning_statistics_away_from_walls(batch):
    half = CFG.arena_size / 2
    pos = batch.position[:, :-1]
    far = np.min(half - np.abs(pos), axis=-1) > 0.2  # wall rule and step cap inactive
    assert far.sum() > 30_000
    speed = np.linalg.norm(batch.velocity, axis=-1)[far] / CFG.dt
    scale = CFG.speed_scale
    # Rayleigh(scale): mean scale*sqrt(pi/2), E[v^2] = 2 scale^2, median scale*sqrt(2 ln
    # 2)
    np.testing.assert_allclose(speed.mean(), scale * np.sqrt(np.pi / 2), rtol=0.01)
    np.testing.assert_allclose(np.mean(speed**2), 2 * scale**2, rtol=0.02)
    np.testing.assert_allclose(
        np.median(speed), scale * np.sqrt(2 * np.log(2)), rtol=0.02
    )
    omega = np.diff(batch.heading, axis=1)[far] / CFG.dt
    np.testing.assert_allclose(omega.mean(), CFG.turn_mean, atol=0.03)
    np.testing.assert_allclose(omega.std(), CFG.turn_std, rtol=0.015)
    # Gaussian: kurtosis 3
    z = (omega - omega.mean()) / omega.std()
    np.testing.assert_allclose(np.mean(z**4), 3.0, atol=0.1)


def test_positions_never_leave_the_arena(batch):
    half = CFG.arena_size / 2
    assert np.max(np.abs(batch.position)) <= half - CFG.margin + 1e-6


def test_fast_agents_never_leave_the_arena():
    # agents 10x faster than the paper's hit the walls all the time (Rayleigh tails make
    # steps far longer than the wall border); the step cap must still confine them
    cfg = dataclasses.replace(CFG, speed_scale=2.0)
    sample = jax.jit(sample_trajectories, static_argnums=(1, 2))
    traj = jax.device_get(sample(jax.random.key(3), cfg, 5000))
    half = cfg.arena_size / 2
    assert np.max(np.abs(traj.position)) <= half - cfg.margin + 1e-6
    assert np.all(np.isfinite(traj.position))
    # and they do reach the walls
    assert np.mean(np.max(np.abs(traj.position), axis=-1) > half - 0.03) > 0.1


def test_wall_rule_turns_parallel_and_slows_down():
    half = CFG.arena_size / 2
    wall = jax.jit(wall_turn, static_argnums=2)
    for normal, position in [
        (0.0, (half - 0.01, 0.0)),
        (np.pi / 2, (0.1, half - 0.01)),
        (np.pi, (-half + 0.01, 0.2)),
        (3 * np.pi / 2, (0.0, -half + 0.02)),
    ]:
        for offset in (-1.2, -0.3, 0.0, 0.4, 1.5):
            heading = jnp.float32(normal + offset)
            near, turn = wall(jnp.asarray(position, jnp.float32), heading, CFG)
            assert bool(near)
            new = float(heading + turn)
            # parallel: direction orthogonal to the wall normal
            normal_vec = np.array([np.cos(normal), np.sin(normal)])
            direction = np.array([np.cos(new), np.sin(new)])
            assert abs(direction @ normal_vec) < 1e-5
        # heading away from the wall: no turn
        near, turn = wall(
            jnp.asarray(position, jnp.float32), jnp.float32(normal + np.pi), CFG
        )
        assert not bool(near) and float(turn) == 0.0
    # far from walls: no turn
    near, turn = wall(jnp.zeros(2), jnp.float32(0.3), CFG)
    assert not bool(near) and float(turn) == 0.0


def test_slowdown_near_walls():
    # a start hugging the +x wall, heading into it: the first step is parallel and
    # slowed
    from mpjax.motion.trajectory import trajectory_step

    half = CFG.arena_size / 2
    carry = (jnp.array([half - 0.01, 0.0]), jnp.float32(0.2))
    step = jax.jit(trajectory_step, static_argnums=2)
    (_, _), (disp, new_pos, _) = step(carry, (jnp.float32(0.2), jnp.float32(0.0)), CFG)
    np.testing.assert_allclose(
        np.linalg.norm(disp), 0.2 * CFG.wall_slowdown * CFG.dt, rtol=1e-5
    )
    assert abs(float(disp[0])) < 1e-6  # parallel to the wall


def test_bad_config_is_a_user_error():
    with pytest.raises(UserError, match="n_steps"):
        validate_trajectory_config(dataclasses.replace(CFG, n_steps=0))
    with pytest.raises(UserError, match="arena_size"):
        validate_trajectory_config(dataclasses.replace(CFG, arena_size=-1.0))
    with pytest.raises(UserError, match="'sideways'"):
        validate_trajectory_config(dataclasses.replace(CFG, wall_rule="sideways"))


def _reference_walk(start, heading0, speeds, omegas, cfg):
    """float64 NumPy port of Sorscher et al.'s generator loop (one agent): the wall
    turn and the noise rotate the heading after the step along the old heading."""
    half = cfg.arena_size / 2
    position, heading, out = np.array(start, np.float64), float(heading0), []
    for speed, omega in zip(speeds, omegas, strict=True):
        dists = [half - position[0], half - position[1], half + position[0]]
        dists.append(half + position[1])
        theta = np.argmin(dists) * np.pi / 2
        a_wall = np.mod(np.mod(heading, 2 * np.pi) - theta + np.pi, 2 * np.pi) - np.pi
        near = min(dists) < cfg.border and abs(a_wall) < np.pi / 2
        turn = np.sign(a_wall) * (np.pi / 2 - abs(a_wall)) if near else 0.0
        v = speed * (cfg.wall_slowdown if near else 1.0)
        position = position + v * cfg.dt * np.array([np.cos(heading), np.sin(heading)])
        heading = heading + turn + cfg.dt * omega
        out.append(position.copy())
    return np.array(out)


def test_step_first_is_the_reference_walk_float64():
    """wall_rule="step_first" equals the reference loop on the same noise wherever
    the step cap does not bind; "turn_first" steps exactly along x or y after each
    wall turn, the reference never does."""
    from scipy.special import ndtri

    from mpjax.motion.trajectory import trajectory_from_uniforms

    task = dataclasses.replace(
        CFG, arena_size=2.2, dt=0.02, speed_scale=0.13 * 2 * np.pi, turn_std=11.52
    )
    n, bound = task.n_steps, task.arena_size / 2 - task.margin
    uniforms = np.random.default_rng(0).uniform(1e-6, 1 - 1e-6, (300, 3 + 2 * n))
    walks, axis_share = {}, {}
    with jax.enable_x64(True):
        for rule in ("step_first", "turn_first"):
            cfg = dataclasses.replace(task, wall_rule=rule)
            walks[rule] = jax.device_get(
                jax.jit(jax.vmap(lambda u, c=cfg: trajectory_from_uniforms(u, c)))(
                    jnp.asarray(uniforms, jnp.float64)
                )
            )
            v = walks[rule].velocity.reshape(-1, 2)
            along_axis = np.min(np.abs(v), axis=1) < 1e-12
            moving = np.max(np.abs(v), axis=1) > 1e-9  # capped steps at a wall are 0
            axis_share[rule] = np.mean(along_axis & moving)
    checked = 0
    for u, position in zip(uniforms, walks["step_first"].position, strict=True):
        start = (u[0:2] - 0.5) * 2 * bound
        speeds = task.speed_scale * np.sqrt(-2.0 * np.log1p(-u[3 : 3 + n]))
        omegas = task.turn_mean + task.turn_std * ndtri(u[3 + n :])
        want = _reference_walk(start, 2 * np.pi * u[2], speeds, omegas, task)
        if np.max(np.abs(want)) < bound:  # the step cap never binds
            np.testing.assert_allclose(position[0], start, atol=1e-12)
            np.testing.assert_allclose(position[1:], want, atol=1e-9)
            checked += 1
    assert checked > 250
    assert axis_share["step_first"] == 0.0
    assert axis_share["turn_first"] > 0.01
