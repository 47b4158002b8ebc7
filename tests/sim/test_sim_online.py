"""Online landmark trials (Fig. 6d-f) with a kinematic robot on a tiny corridor: an
oracle model (latent = true position, identified by its nearest landmark) walks to the
landmark nearest to its query, a constant model walks to its own landmark wherever it
starts, trials are deterministic for a seed, the query window follows the dataset's
conventions, and bad input is a one-line UserError. Scoring lives in
``tests/metrics/test_metrics_online.py``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sim_checks import integrated_steps

from mpjax.errors import UserError
from mpjax.sim import bodies, navigation, online, planning
from mpjax.sim.generate import GenerateConfig
from mpjax.sim.scenes.occupancy import Occupancy

NAMES = ("a", "b", "c", "d")
MARKS = {"a": (2.0, 1.0), "b": (5.0, 1.0), "c": (8.0, 1.0), "d": (11.0, 1.0)}
CFG = online.OnlineConfig(
    trials=8,
    landmarks=NAMES,
    seq_len=4,
    warmup_windows=1,
    spawn_radius=1.2,
    query_min=1.0,
    query_max=4.0,
    nav_frames=260,
)
BODY = bodies.unicycle_body(resolution=8)  # one body: the trial chunk compiles once
REACH = 0.8  # m: the follower stops within goal_tolerance (0.5 m) of its landmark


@pytest.fixture(scope="module")
def world():
    walk = np.zeros((20, 130), bool)
    walk[2:18, 2:128] = True  # a 1.6 m x 12.6 m corridor
    occ = Occupancy(walk, 0.1, (0.0, 0.0))
    nav_cfg = navigation.NavConfig(n_goals=8, goal_spacing=1.0)
    pool, host = planning.make_plan(occ, nav_cfg, seed=0)
    xy = online.landmark_positions(MARKS, NAMES)
    return online.make_world(BODY, occ, pool, host, xy, nav_cfg, fps=10.0)


def _nearest(world, xy):
    d = np.linalg.norm(np.asarray(xy)[:, None] - world.landmark_xy[None], axis=-1)
    return np.argmin(d, axis=1)


def _oracle(world):
    return online.OnlineModel(
        "oracle",
        lambda w: np.asarray(w["position"]),
        lambda latents: _nearest(world, latents),
    )


def _constant(world, k):
    def embed(w):
        n, t = w["position"].shape[:2]
        return np.zeros((n, t, 3), np.float32)

    return online.OnlineModel(
        f"constant {NAMES[k]}", embed, lambda latents: np.full(len(latents), k)
    )


@pytest.fixture(scope="module")
def trials(world):
    first = online.run_trials(world, [_oracle(world)], CFG, seed=0)["oracle"]
    k = int(_nearest(world, first.query_position)[0])
    models = [_oracle(world), _constant(world, k)]
    return k, online.run_trials(world, models, CFG, seed=0)


def test_oracle_walks_to_the_landmark_nearest_to_its_query(world, trials):
    _, rollouts = trials
    r = rollouts["oracle"]
    n, q = CFG.trials, 2 * CFG.seq_len
    assert r.path.shape == (n, q + CFG.nav_frames, 2) and r.query_frames == q
    assert r.latents.shape == (n, CFG.seq_len, 2)
    # the query latent is the last query-walk frame's position
    np.testing.assert_array_equal(r.query_position, r.path[:, q - 1])
    np.testing.assert_allclose(r.latents[:, -1], r.query_position, atol=1e-6)
    truth = _nearest(world, r.query_position)
    np.testing.assert_array_equal(r.predicted, truth)
    assert len(set(truth.tolist())) >= 2  # the starts spread over landmarks
    end = np.linalg.norm(r.path[:, -1] - world.landmark_xy[r.predicted], axis=-1)
    assert (end <= REACH).all(), end
    # starts are within spawn_radius of a landmark, on the navigable corridor
    s = np.linalg.norm(r.start[:, None, :2] - world.landmark_xy[None], axis=-1)
    assert (s.min(axis=1) <= CFG.spawn_radius + 1e-6).all()
    cells = world.occupancy.to_cell(r.path)
    assert world.occupancy.walkable[cells[..., 0], cells[..., 1]].all()


def test_constant_model_walks_to_its_landmark_from_the_same_starts(world, trials):
    k, rollouts = trials
    r = rollouts[f"constant {NAMES[k]}"]
    oracle = rollouts["oracle"]
    assert (r.predicted == k).all()
    # the same trials for every model: same starts and query walks
    np.testing.assert_array_equal(r.start, oracle.start)
    np.testing.assert_array_equal(r.path[:, : r.query_frames], oracle.path[:, :8])
    end = np.linalg.norm(r.path[:, -1] - world.landmark_xy[k], axis=-1)
    assert (end <= REACH).all(), end  # it went to its landmark, right or wrong


def test_trials_are_deterministic_for_a_seed(world, trials):
    k, rollouts = trials
    again = online.run_trials(world, [_oracle(world), _constant(world, k)], CFG, 0)
    for name, r in rollouts.items():
        for a, b in zip(r, again[name], strict=True):
            np.testing.assert_array_equal(a, b)
    other = online.run_trials(world, [_oracle(world)], CFG, seed=1)["oracle"]
    assert not np.array_equal(other.start, rollouts["oracle"].start)


def test_query_window_follows_the_dataset_conventions(world):
    """Frames at the start of each interval, velocity over the interval after it:
    position[t+1] = position[t] + R(heading[t]) velocity[t, :2] / fps."""
    starts = online.sample_starts(world, CFG, seed=3)
    chunk = online.make_chunk(BODY, world.nav, CFG.seq_len)
    carry = online.TrialCarry(
        BODY.init(starts.pose, 3),
        jax.random.split(jax.random.key(3), CFG.trials),
        jnp.zeros((CFG.trials,), jnp.int32),
    )
    plan = jax.tree.map(jnp.asarray, world.plan)
    _, frame = chunk(carry, plan, jnp.asarray(starts.query_goal))
    pos, vel, hd = (
        np.asarray(x) for x in (frame.position, frame.velocity, frame.heading)
    )
    assert frame.frames.shape == (CFG.trials, CFG.seq_len, 8, 8, 3)
    assert frame.frames.dtype == jnp.uint8
    step = integrated_steps(vel, hd, world.fps)
    np.testing.assert_allclose(step, np.diff(pos, axis=1), atol=1e-5)
    assert (vel[:, 1:, 0] > 0.1).all()  # walking (it starts facing its path)
    np.testing.assert_allclose(pos[:, 0], starts.pose[:, :2], atol=1e-6)


def test_bad_input_is_a_one_line_user_error(world):
    with pytest.raises(UserError, match="unknown landmark 'moon'") as err:
        online.landmark_positions(MARKS, ("a", "moon"))
    assert "\n" not in str(err.value)
    for change, word in (
        ({"trials": 0}, "--trials must be >= 1"),
        ({"trials": -3}, "--trials must be >= 1"),
        ({"nav_frames": 0}, "nav-frames"),
        ({"landmarks": ("a", "a")}, "repeat"),
        ({"landmarks": ("a", "b", "c")}, "4 landmarks"),
    ):
        cfg = online.OnlineConfig(**{**CFG.__dict__, **change})
        with pytest.raises(UserError, match=word) as err:
            online.run_trials(world, [_oracle(world)], cfg)
        assert "\n" not in str(err.value)
    outside = online.OnlineModel(
        "x", _oracle(world).embed, lambda z: np.full(len(z), 4)
    )
    with pytest.raises(UserError, match="landmark indices"):
        online.run_trials(world, [outside], CFG)
    flat = online.OnlineModel("x", lambda w: np.zeros((CFG.trials, 2)), None)
    with pytest.raises(UserError, match=r"\[N, T, D\]"):
        online.run_trials(world, [flat], CFG)
    with pytest.raises(UserError, match="repeat"):
        online.run_trials(world, [_oracle(world), _oracle(world)], CFG)


def test_eden_landmark_plans_lead_to_every_landmark():
    """Host planning on the real scene (no MJX step compiled): every start can walk
    down each landmark's field to within the follower's tolerance of it."""
    world = online.quadruped_world(GenerateConfig(scene="eden", resolution=16))
    assert world.plan.fields.shape[0] == world.n_pool + len(online.LANDMARKS)
    cfg = online.OnlineConfig(trials=6)
    starts = online.sample_starts(world, cfg, seed=0)
    assert starts.pose.shape == (6, 3) and starts.query_goal.max() < world.n_pool
    for k, xy in enumerate(world.landmark_xy):
        field = world.plan.fields[world.n_pool + k]
        for x, y, _ in starts.pose:
            cell = world.occupancy.to_cell(np.asarray([x, y]))
            path = planning.descend(field, tuple(cell))
            end = world.occupancy.cell_center(path[-1])
            assert np.linalg.norm(end - xy) < world.nav.goal_tolerance
            assert world.host.component[path[:, 0], path[:, 1]].mean() > 0.9
