"""Online landmark identification and navigation (paper Methods, "Downstream tasks",
Fig. 6d-f), in simulation: the closed-loop rollout of each trial.

Paper: four landmarks are predefined; the latents ``h_t`` of training frames at these
landmarks form a memory bank; in a trial the robot observes a query, its latent is
matched to the nearest bank embedding to identify the landmark, and the robot then
navigates to the predicted landmark. A trial succeeds if the robot identified and
reached the landmark truly nearest to it.

Here one trial is, for ONE robot (trials are vmapped on the device):

1. **Start** (host, seeded, :func:`sample_starts`): a pose on the navigable trail within
   ``spawn_radius`` of a landmark, facing along the shortest path to a random waypoint
   of the dataset's goal pool ``query_min .. query_max`` metres away.
2. **Query walk**: the robot walks towards that waypoint with the dataset's follower
   (:func:`mpjax.sim.navigation.carrot` + :func:`~mpjax.sim.navigation.steer`, the
   command :func:`~mpjax.sim.navigation.nav_step` gives) for ``warmup_windows`` + 1
   windows of ``seq_len`` frames, recording first-person frames and ego-motion exactly
   as the dataset generator (:func:`mpjax.sim.generate.make_chunk`): a frame at the
   start of each frame interval, the velocity averaged over the interval after it. The
   last window is the query, so the model sees in-distribution input.
3. **Identification**: ``model.embed(window)`` gives the latents ``[T, D]`` of the
   window (the output after each frame); the last one, which has seen the whole
   window and is paired with the last frame's position (the last-step protocol of
   :mod:`mpjax.pc.latents`), is the query latent; ``model.identify`` names the
   landmark it belongs to (e.g. the memory-bank search of
   :func:`mpjax.metrics.landmarks.landmark_identifier`).
4. **Navigation**: the robot homes on the predicted landmark with the same follower
   over a distance field to it (host planning as :func:`mpjax.sim.planning.make_plan`,
   one field per landmark appended to the goal pool), stops within
   ``nav.goal_tolerance`` of it, and runs for ``nav_frames`` frames.

:func:`run_trials` returns what happened (:class:`Rollout`: latents, positions,
paths); scoring against the true nearest landmark is
:func:`mpjax.metrics.landmarks.score_trials`. All models of a run see the same trials
(starts, query walks, query frames); only identification and the navigation that
follows differ. A robot is a :class:`~mpjax.sim.bodies.Body`. Metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require
from mpjax.sim import generate as gen
from mpjax.sim import navigation, planning
from mpjax.sim.bodies import Body, quadruped_body
from mpjax.sim.navigation import NavConfig, NavPlan

LANDMARKS = ("bridge", "pond", "gravel", "vegetation")


@dataclasses.dataclass(frozen=True)
class OnlineConfig:
    """Static settings of the online trials.

    Attributes:
        trials: number of trials (robots, vmapped).
        landmarks: names of the predefined landmarks (``scene.landmarks`` keys).
        seq_len: frames of the query window (the PC model's window, paper: 10).
        warmup_windows: windows walked before the query window (discarded): the robot
            settles after the spawn and is mid-walk when the query starts.
        spawn_radius: starts lie within this distance of a landmark (m).
        query_min, query_max: path distance from the start to the waypoint the
            query walk heads for (m).
        nav_frames: frames of the navigation phase (rounded up to whole windows).
    """

    trials: int = 50
    landmarks: tuple[str, ...] = LANDMARKS
    seq_len: int = 10
    warmup_windows: int = 1
    spawn_radius: float = 3.0
    query_min: float = 2.0
    query_max: float = 8.0
    nav_frames: int = 400


def validate(cfg: OnlineConfig) -> None:
    """Raise :class:`~mpjax.errors.UserError` naming the first bad field of ``cfg``."""
    require(cfg.trials >= 1, f"--trials must be >= 1, got {cfg.trials}")
    require(len(cfg.landmarks) >= 2, f"need >= 2 landmarks, got {cfg.landmarks}")
    require(
        len(set(cfg.landmarks)) == len(cfg.landmarks),
        f"landmark names repeat: {cfg.landmarks}",
    )
    require(cfg.seq_len >= 2, f"seq_len must be >= 2, got {cfg.seq_len}")
    require(
        cfg.warmup_windows >= 0,
        f"warmup_windows must be >= 0, got {cfg.warmup_windows}",
    )
    require(cfg.nav_frames >= 1, f"--nav-frames must be >= 1, got {cfg.nav_frames}")
    for name in ("spawn_radius", "query_max"):
        value = getattr(cfg, name)
        require(value > 0 and math.isfinite(value), f"{name} must be > 0, got {value}")
    require(
        0 <= cfg.query_min <= cfg.query_max,
        f"need 0 <= query_min <= query_max, got {cfg.query_min}, {cfg.query_max}",
    )


def landmark_positions(landmarks: dict, names) -> np.ndarray:
    """Positions ``float64 [L, 2]`` (m) of the named landmarks of a scene.

    Args:
        landmarks: ``scene.landmarks`` (name -> ``(x, y)``).
        names: the landmark names, in order.
    """
    for name in names:
        require(
            name in landmarks,
            f"unknown landmark {name!r} (known: {', '.join(sorted(landmarks))})",
        )
    return np.asarray([landmarks[name][:2] for name in names], np.float64)


# ----------------------------------------------------------------------- host planning


class TrialWorld(NamedTuple):
    """Everything the trials need about a scene.

    Attributes:
        body: the robot (:class:`Body`).
        occupancy: :class:`~mpjax.sim.scenes.occupancy.Occupancy` of the scene.
        host: :class:`~mpjax.sim.planning.HostPlan` of the goal pool.
        plan: NumPy :class:`~mpjax.sim.navigation.NavPlan` with ``K + L`` goals: the
            dataset's ``K`` pool waypoints, then the ``L`` landmarks.
        n_pool: ``K``.
        landmark_xy: ``float64 [L, 2]`` true landmark positions (m).
        nav: the follower's :class:`~mpjax.sim.navigation.NavConfig`.
        fps: frames per second.
    """

    body: Body
    occupancy: Any
    host: Any
    plan: NavPlan
    n_pool: int
    landmark_xy: np.ndarray
    nav: NavConfig
    fps: float


def snap_to_free(host, occupancy, xy) -> np.ndarray:
    """Navigable-component cells ``int [L, 2]`` (iy, ix) nearest to ``xy [L, 2]``."""
    cells = np.argwhere(host.component)
    require(len(cells) > 0, "navigation: the scene has no navigable cell")
    centres = occupancy.cell_center(cells)  # [C, 2]
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    d2 = np.sum((centres[None, :, :] - xy[:, None, :]) ** 2, axis=-1)  # [L, C]
    return cells[np.argmin(d2, axis=1)]


def make_world(
    body: Body, occupancy, pool: NavPlan, host, landmark_xy, nav: NavConfig, fps: float
) -> TrialWorld:
    """Append one distance field per landmark to the goal pool (host, Dijkstra).

    Args:
        body: the robot. occupancy: the scene's walkable grid.
        pool, host: :func:`mpjax.sim.planning.make_plan` of the scene.
        landmark_xy: ``[L, 2]`` landmark positions (m); each field leads to the
            navigable cell nearest to its landmark.
        nav: the follower's settings. fps: frames per second.
    """
    landmark_xy = np.asarray(landmark_xy, np.float64)
    require(
        landmark_xy.ndim == 2 and landmark_xy.shape[1] == 2,
        f"landmark positions must be [L, 2], got {landmark_xy.shape}",
    )
    frame_dt = body.control_dt * body.controls_per_frame
    require(
        fps > 0 and abs(frame_dt * fps - 1.0) < 1e-6,
        f"fps {fps} does not match the body's frame interval {frame_dt} s",
    )
    cells = snap_to_free(host, occupancy, landmark_xy)
    res = float(occupancy.resolution)
    fields = planning.distance_fields(host.cost, res, cells)
    plan = NavPlan(
        fields=np.concatenate([np.asarray(pool.fields), fields]).astype(np.float32),
        goal_xy=np.concatenate(
            [np.asarray(pool.goal_xy), occupancy.cell_center(cells)]
        ).astype(np.float32),
        origin=np.asarray(pool.origin, np.float32),
        resolution=np.float32(pool.resolution),
    )
    n_pool = int(np.shape(pool.goal_xy)[0])
    return TrialWorld(body, occupancy, host, plan, n_pool, landmark_xy, nav, fps)


def quadruped_world(gen_cfg, landmarks=LANDMARKS) -> TrialWorld:
    """The trial world of a dataset config: its scene, robot, camera and goal pool.

    Args:
        gen_cfg: :class:`~mpjax.sim.generate.GenerateConfig` (e.g. of the training
            data, ``mpjax.config.from_dict(GenerateConfig, meta["config"])``).
        landmarks: landmark names of the scene.
    """
    gen.validate_config(gen_cfg)
    parts = gen.build_world(gen_cfg)
    scene = parts["scene"]
    landmark_xy = landmark_positions(scene.landmarks, landmarks)
    body = quadruped_body(gen_cfg, parts)
    return make_world(
        body,
        scene.occupancy,
        parts["plan"],
        parts["host"],
        landmark_xy,
        gen_cfg.nav,
        gen_cfg.fps,
    )


class Starts(NamedTuple):
    """Trial starts: ``pose float32 [N, 3]`` (x m, y m, yaw rad) and the pool waypoint
    ``query_goal int32 [N]`` the query walk heads for."""

    pose: np.ndarray
    query_goal: np.ndarray


def sample_starts(world: TrialWorld, cfg: OnlineConfig, seed: int) -> Starts:
    """Seeded starts within ``spawn_radius`` of a landmark (host, NumPy)."""
    occ, host, plan = world.occupancy, world.host, world.plan
    rng = np.random.default_rng([seed, 7919])
    cells = np.argwhere(host.component)
    centres = occ.cell_center(cells)
    d2 = np.sum((centres[:, None, :] - world.landmark_xy[None, :, :]) ** 2, axis=-1)
    near = np.flatnonzero(np.min(d2, axis=1) <= cfg.spawn_radius**2)
    require(
        near.size > 0,
        f"no navigable cell within spawn_radius={cfg.spawn_radius} m of a landmark",
    )
    pick = cells[rng.choice(near, size=cfg.trials)]
    pool = np.asarray(plan.fields[: world.n_pool])
    res = float(occ.resolution)
    ahead = max(1, int(math.ceil(world.nav.lookahead / res)))
    poses, goals = [], []
    for iy, ix in pick:
        dist = pool[:, iy, ix]  # [K] path distance to every pool waypoint
        ok = np.flatnonzero((dist >= cfg.query_min) & (dist <= cfg.query_max))
        if ok.size:
            goal = int(rng.choice(ok))
        else:  # none in range: the one closest to the middle of the range
            goal = int(np.argmin(np.abs(dist - 0.5 * (cfg.query_min + cfg.query_max))))
        xy = occ.cell_center(np.asarray([iy, ix]))
        path = planning.descend(pool[goal], (iy, ix), max_steps=ahead)
        target = occ.cell_center(path[-1])
        delta = target - xy
        yaw = math.atan2(delta[1], delta[0]) if np.any(delta) else 0.0
        poses.append([xy[0], xy[1], yaw])
        goals.append(goal)
    return Starts(np.asarray(poses, np.float32), np.asarray(goals, np.int32))


# ------------------------------------------------------------------------ device steps


class TrialCarry(NamedTuple):
    """State of ONE trial: ``state`` (the body's), ``key`` (PRNG) and ``tick`` (int32
    control periods since the start; time = tick * control_dt)."""

    state: Any
    key: Any
    tick: Any


class Frame(NamedTuple):
    """What one recorded frame holds (the dataset's fields): ``frames uint8 [H, W, 3]``,
    ``velocity float32 [3]`` (mean over the interval after the frame), ``position
    float32 [2]`` (m) and ``heading float32 []`` (rad) at the frame."""

    frames: Any
    velocity: Any
    position: Any
    heading: Any


def homing_command(plan: NavPlan, goal, position, heading, cfg: NavConfig):
    """The follower's command ``[2]`` (forward m/s, yaw rate rad/s) towards goal
    ``goal`` of ``plan``: steer to the carrot down its distance field; zero within
    ``cfg.goal_tolerance`` of the goal (the robot stops there)."""
    max_hops = int(math.ceil(cfg.lookahead / cfg.min_resolution))
    target, _ = navigation.carrot(plan, goal, position, cfg.lookahead, max_hops)
    command = navigation.steer(position, heading, target, cfg)
    arrived = jnp.sum((plan.goal_xy[goal] - position) ** 2) < cfg.goal_tolerance**2
    return jnp.where(arrived, jnp.zeros_like(command), command)


def control_step(body: Body, plan, nav: NavConfig, goal, carry: TrialCarry, _):
    """One control period of one trial: follower command, then the body."""
    key, k_noise = jax.random.split(carry.key)
    position, heading = body.pose(carry.state)
    command = homing_command(plan, goal, position, heading, nav)
    time = carry.tick.astype(jnp.float32) * body.control_dt
    state, velocity = body.control(k_noise, carry.state, command, time)
    return TrialCarry(state, key, carry.tick + 1), velocity


def frame_step(body: Body, plan, nav: NavConfig, goal, carry: TrialCarry, _):
    """One recorded frame of one trial: observe, then ``controls_per_frame`` control
    periods (as :func:`mpjax.sim.generate.make_chunk`)."""
    position, heading = body.pose(carry.state)
    time = carry.tick.astype(jnp.float32) * body.control_dt
    pixels = body.observe(carry.state, time)
    carry, velocity = jax.lax.scan(
        functools.partial(control_step, body, plan, nav, goal),
        carry,
        None,
        length=body.controls_per_frame,
    )
    frame = Frame(
        frames=pixels,
        velocity=jnp.mean(velocity, axis=0).astype(jnp.float32),
        position=position.astype(jnp.float32),
        heading=heading.astype(jnp.float32),
    )
    return carry, frame


@functools.lru_cache(maxsize=8)
def make_chunk(body: Body, nav: NavConfig, n_frames: int):
    """``chunk(carry [N], plan, goal int32 [N]) -> (carry, Frame [N, n_frames, ...])``:
    ``n_frames`` frames of N trials homing on their goals (jitted, trials vmapped;
    compiled once per trial count, shared by the query walk and the navigation)."""

    def one(carry, plan, goal):
        return jax.lax.scan(
            functools.partial(frame_step, body, plan, nav, goal),
            carry,
            None,
            length=n_frames,
        )

    return jax.jit(jax.vmap(one, in_axes=(0, None, 0)))


# ---------------------------------------------------------------------------- trials


class OnlineModel(NamedTuple):
    """A model deployed on the robot.

    Attributes:
        name: label in reports.
        embed: host ``window -> latents [N, T, D]``; ``window`` holds NumPy
            ``frames uint8 [N, T, H, W, 3]``, ``velocity [N, T, 3]``, ``position [N, T,
            2]`` and ``heading [N, T]``; latent ``i`` pairs with frame ``i + 1``.
        identify: host ``query latents [N, D] -> int [N]``: the landmark (index into
            the world's landmarks) the robot then navigates to.
    """

    name: str
    embed: Callable
    identify: Callable


class Rollout(NamedTuple):
    """What happened in N trials of one model (NumPy).

    Attributes:
        start: ``[N, 3]`` start pose (x m, y m, yaw rad).
        query_position: ``[N, 2]`` position of the query latent's frame (m).
        latents: ``[N, T, D]`` the model's latents of the query window.
        predicted: ``int [N]`` the identified landmark (the navigation target).
        path: ``[N, P, 2]`` positions of every frame, query walk then navigation (m).
        query_frames: ``P_q``: the first ``P_q`` path points are the query walk.
    """

    start: np.ndarray
    query_position: np.ndarray
    latents: np.ndarray
    predicted: np.ndarray
    path: np.ndarray
    query_frames: int


def _windows(chunk, carry, plan, goal, n_windows: int):
    """Run ``n_windows`` chunks; returns ``(carry, [Frame [N, T, ...]] per window)``."""
    out = []
    for _ in range(n_windows):
        carry, frame = chunk(carry, plan, goal)
        out.append(jax.device_get(frame))
    return carry, out


def run_trials(
    world: TrialWorld,
    models,
    cfg: OnlineConfig,
    seed: int = 0,
    progress: bool = False,
) -> dict[str, Rollout]:
    """Online trials of every model on the same starts and query walks.

    Args:
        world: :func:`quadruped_world` / :func:`make_world`.
        models: sequence of :class:`OnlineModel` (distinct names).
        cfg: trial settings (validated first).
        seed: seed of the starts, the joint jitter and the sensor noise.
        progress: print a line per phase.

    Returns:
        ``{model name: Rollout}``. Deterministic for ``(world, models, cfg, seed)``.
    """
    validate(cfg)
    models = list(models)
    require(len(models) >= 1, "run_trials needs at least one model")
    names = [m.name for m in models]
    require(len(set(names)) == len(names), f"model names repeat: {names}")
    n_land = world.landmark_xy.shape[0]
    require(
        n_land == len(cfg.landmarks),
        f"the world has {n_land} landmarks but the config names {len(cfg.landmarks)}",
    )
    log = print if progress else (lambda *a, **k: None)
    starts = sample_starts(world, cfg, seed)
    plan = jax.tree.map(jnp.asarray, world.plan)
    chunk = make_chunk(world.body, world.nav, cfg.seq_len)
    carry = TrialCarry(
        world.body.init(starts.pose, seed),
        jax.random.split(jax.random.key(seed), cfg.trials),
        jnp.zeros((cfg.trials,), jnp.int32),
    )
    log(f"online: {cfg.trials} trials, query walk of {cfg.warmup_windows + 1} windows")
    query_goal = jnp.asarray(starts.query_goal, jnp.int32)
    carry, walked = _windows(chunk, carry, plan, query_goal, cfg.warmup_windows + 1)
    window = walked[-1]._asdict()
    query_position = np.asarray(window["position"][:, -1], np.float64)  # [N, 2]
    query_path = np.concatenate([w.position for w in walked], axis=1)
    # one key per (trial, model) for the navigation phase (never reused)
    nav_keys = jax.vmap(lambda k: jax.random.split(k, len(models)))(carry.key)
    n_nav = int(math.ceil(cfg.nav_frames / cfg.seq_len))
    rollouts = {}
    for m_index, model in enumerate(models):
        latents = np.asarray(model.embed(window))
        require(
            latents.ndim == 3 and latents.shape[:2] == (cfg.trials, cfg.seq_len),
            f"model {model.name!r}: embed must return [N, T, D] = "
            f"[{cfg.trials}, {cfg.seq_len}, D], got {latents.shape}",
        )
        predicted = np.asarray(model.identify(latents[:, -1]), np.int64)
        require(
            predicted.shape == (cfg.trials,)
            and bool(((predicted >= 0) & (predicted < n_land)).all()),
            f"model {model.name!r}: identify must return landmark indices [N] in "
            f"[0, {n_land}), got {predicted.tolist()}",
        )
        goal = jnp.asarray(world.n_pool + predicted, jnp.int32)
        state = carry._replace(key=nav_keys[:, m_index])
        log(f"online: {model.name}: navigating {n_nav * cfg.seq_len} frames")
        _, moved = _windows(chunk, state, plan, goal, n_nav)
        nav_path = np.concatenate([w.position for w in moved], axis=1)
        rollouts[model.name] = Rollout(
            start=starts.pose.astype(np.float64),
            query_position=query_position,
            latents=latents,
            predicted=predicted,
            path=np.concatenate([query_path, nav_path], axis=1).astype(np.float64),
            query_frames=int(query_path.shape[1]),
        )
    return rollouts
