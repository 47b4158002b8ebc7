"""Online landmark trials (Fig. 6d-f) with a kinematic robot on a tiny corridor: an
oracle model (latent = true position) always identifies and reaches the nearest
landmark, a constant model fails exactly where its landmark is not the nearest, trials
are deterministic for a seed, the query window follows the dataset's conventions, and
bad input is a one-line UserError."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sim_checks import integrated_steps

from mpjax.errors import UserError
from mpjax.metrics import landmarks as lm
from mpjax.sim import navigation, online
from mpjax.sim.scenes.base import Occupancy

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
    goal_radius=0.8,
)
BODY = online.unicycle_body(resolution=8)  # one body: the trial chunk compiles once


@pytest.fixture(scope="module")
def world():
    walk = np.zeros((20, 130), bool)
    walk[2:18, 2:128] = True  # a 1.6 m x 12.6 m corridor
    occ = Occupancy(walk, 0.1, (0.0, 0.0))
    nav_cfg = navigation.NavConfig(n_goals=8, goal_spacing=1.0)
    pool, host = navigation.make_plan(occ, nav_cfg, seed=0)
    xy = online.landmark_positions(MARKS, NAMES)
    return online.make_world(BODY, occ, pool, host, xy, nav_cfg, fps=10.0)


def _oracle_bank(world):
    """Every walkable cell's position as its own latent."""
    cells = np.argwhere(world.occupancy.walkable)
    xy = world.occupancy.cell_center(cells)
    return lm.build_memory_bank(xy, xy, world.landmark_xy, 1.0)


def _oracle(world):
    return online.OnlineModel(
        "oracle", lambda w: np.asarray(w["position"][:, 1:]), _oracle_bank(world)
    )


def _constant(world, k):
    def embed(w):
        n, t = w["position"].shape[:2]
        return np.broadcast_to(world.landmark_xy[k], (n, t - 1, 2)).copy()

    return online.OnlineModel(f"constant {NAMES[k]}", embed, _oracle_bank(world))


@pytest.fixture(scope="module")
def trials(world):
    first = online.run_trials(world, [_oracle(world)], CFG, seed=0)["oracle"]
    k = int(first.true[0])
    models = [_oracle(world), _constant(world, k)]
    return k, online.run_trials(world, models, CFG, seed=0)


def test_oracle_identifies_and_reaches_the_nearest_landmark(world, trials):
    _, records = trials
    r = records["oracle"]
    n, q = CFG.trials, 2 * CFG.seq_len
    assert r.path.shape == (n, q + CFG.nav_frames, 2) and r.query_frames == q
    d = np.linalg.norm(r.query_position[:, None] - world.landmark_xy[None], axis=-1)
    np.testing.assert_array_equal(r.true, np.argmin(d, axis=1))
    assert (r.second != r.true).all()
    assert r.identified.all() and r.success.all(), (r.predicted, r.distance_true)
    assert (r.distance_true <= CFG.goal_radius).all()
    assert len(set(r.true.tolist())) >= 2  # the starts spread over landmarks
    # starts are within spawn_radius of a landmark, on the navigable corridor
    s = np.linalg.norm(r.start[:, None, :2] - world.landmark_xy[None], axis=-1)
    assert (s.min(axis=1) <= CFG.spawn_radius + 1e-6).all()
    cells = world.occupancy.to_cell(r.path)
    assert world.occupancy.walkable[cells[..., 0], cells[..., 1]].all()
    summary = online.summarize(r)
    assert summary["success_rate"] == 1.0 and summary["failures"] == 0
    assert summary["identification_accuracy"] == 1.0
    assert np.isnan(summary["second_closest_share"])


def test_constant_model_fails_where_its_landmark_is_not_the_nearest(trials):
    k, records = trials
    r = records[f"constant {NAMES[k]}"]
    oracle = records["oracle"]
    assert (r.predicted == k).all()
    # the same trials for every model: same starts and query walks
    np.testing.assert_array_equal(r.start, oracle.start)
    np.testing.assert_array_equal(r.path[:, : r.query_frames], oracle.path[:, :8])
    np.testing.assert_array_equal(r.success, r.true == k)
    np.testing.assert_array_equal(r.identified, r.true == k)
    assert r.success.any() and (~r.success).any()
    assert r.reached_predicted.all()  # it went to its (wrong) landmark
    summary = online.summarize(r)
    fail = ~r.success
    assert summary["failures"] == int(fail.sum())
    assert summary["failures_second_closest"] == int((fail & (r.second == k)).sum())
    assert summary["success_rate"] == pytest.approx(np.mean(r.true == k))


def test_trials_are_deterministic_for_a_seed(world, trials):
    k, records = trials
    again = online.run_trials(world, [_oracle(world), _constant(world, k)], CFG, 0)
    for name, r in records.items():
        for a, b in zip(r, again[name], strict=True):
            np.testing.assert_array_equal(a, b)
    other = online.run_trials(world, [_oracle(world)], CFG, seed=1)["oracle"]
    assert not np.array_equal(other.start, records["oracle"].start)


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
        ({"metric": "manhattan"}, "metric"),
        ({"landmarks": ("a", "a")}, "repeat"),
    ):
        cfg = online.OnlineConfig(**{**CFG.__dict__, **change})
        with pytest.raises(UserError, match=word) as err:
            online.run_trials(world, [_oracle(world)], cfg)
        assert "\n" not in str(err.value)
    empty = lm.MemoryBank(jnp.zeros((3, 2)), jnp.full((3,), -1, jnp.int32))
    with pytest.raises(UserError, match="memory bank holds no latent"):
        online.run_trials(world, [online.OnlineModel("x", None, empty)], CFG)
    with pytest.raises(UserError, match="repeat"):
        online.run_trials(world, [_oracle(world), _oracle(world)], CFG)


def test_eden_landmark_plans_lead_to_every_landmark():
    """Host planning on the real scene (no MJX step compiled): every start can walk
    down each landmark's field to within the follower's tolerance of it."""
    from mpjax.sim.dataset import GenerateConfig

    world = online.quadruped_world(GenerateConfig(scene="eden", resolution=16))
    assert world.plan.fields.shape[0] == world.n_pool + len(online.LANDMARKS)
    cfg = online.OnlineConfig(trials=6)
    starts = online.sample_starts(world, cfg, seed=0)
    assert starts.pose.shape == (6, 3) and starts.query_goal.max() < world.n_pool
    for k, xy in enumerate(world.landmark_xy):
        field = world.plan.fields[world.n_pool + k]
        for x, y, _ in starts.pose:
            cell = world.occupancy.to_cell(np.asarray([x, y]))
            path = navigation.descend(field, tuple(cell))
            end = world.occupancy.cell_center(path[-1])
            assert np.linalg.norm(end - xy) < world.nav.goal_tolerance
            assert world.host.component[path[:, 0], path[:, 1]].mean() > 0.9
