"""Online landmark identification and navigation (paper Methods, "Downstream tasks",
Fig. 6d-f), in simulation.

Paper: four landmarks are predefined; the latents ``h_t`` of training frames at these
landmarks form a memory bank (:mod:`mpjax.metrics.landmarks`); in a trial the robot
observes a query, its latent is matched to the nearest bank embedding to identify the
landmark, and the robot then navigates to the predicted landmark. A trial succeeds if
the robot identified and reached the landmark truly nearest to it.

Here one trial is, for ONE robot (trials are vmapped on the device):

1. **Start** (host, seeded, :func:`sample_starts`): a pose on the navigable trail within
   ``spawn_radius`` of a landmark, facing along the shortest path to a random waypoint
   of the dataset's goal pool ``query_min .. query_max`` metres away.
2. **Query walk**: the robot walks towards that waypoint with the dataset's follower
   (:func:`mpjax.sim.navigation.carrot` + :func:`~mpjax.sim.navigation.steer`, the
   command :func:`~mpjax.sim.navigation.nav_step` gives) for ``warmup_windows`` + 1
   windows of ``seq_len`` frames, recording first-person frames and ego-motion exactly
   as the dataset generator (:func:`mpjax.sim.dataset.make_chunk`): a frame at the
   start of each frame interval, the velocity averaged over the interval after it. The
   last window is the query, so the model sees in-distribution input.
3. **Identification**: ``model.embed(window)`` gives the latents ``[T-1, D]`` of the
   window (``h_2 .. h_T`` as in :func:`mpjax.pc.evaluate.collect`); the last one, which
   has seen the whole window and is paired with the last frame's position, is the
   query latent; its nearest memory-bank row names the predicted landmark
   (:func:`mpjax.metrics.landmarks.identify`). The truth is the landmark nearest to
   that query position.
4. **Navigation**: the robot homes on the predicted landmark with the same follower
   over a distance field to it (host planning as :func:`mpjax.sim.navigation.make_plan`,
   one field per landmark appended to the goal pool), stops within
   ``nav.goal_tolerance`` of it, and runs for ``nav_frames`` frames. Success: the final
   position lies within ``goal_radius`` of the TRUE nearest landmark.

All models of a run see the same trials (starts, query walks, query frames); only
identification and the navigation that follows differ. A robot is a :class:`Body`:
:func:`quadruped_body` is the MJX quadruped with its ray-cast camera (the dataset's
robot); :func:`unicycle_body` is a kinematic stand-in for fast tests. Metres, seconds,
radians.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from mpjax.errors import require
from mpjax.sim import navigation
from mpjax.sim.navigation import NavConfig, NavPlan

LANDMARKS = ("bridge", "pond", "gravel", "vegetation")
METRICS = ("l2", "cosine")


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
        goal_radius: success if the robot ends within this of the true nearest
            landmark (m).
        metric: memory-bank distance, ``"l2"`` or ``"cosine"``.
    """

    trials: int = 50
    landmarks: tuple[str, ...] = LANDMARKS
    seq_len: int = 10
    warmup_windows: int = 1
    spawn_radius: float = 3.0
    query_min: float = 2.0
    query_max: float = 8.0
    nav_frames: int = 400
    goal_radius: float = 1.0
    metric: str = "l2"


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
    for name in ("spawn_radius", "goal_radius", "query_max"):
        value = getattr(cfg, name)
        require(value > 0 and math.isfinite(value), f"{name} must be > 0, got {value}")
    require(
        0 <= cfg.query_min <= cfg.query_max,
        f"need 0 <= query_min <= query_max, got {cfg.query_min}, {cfg.query_max}",
    )
    require(
        cfg.metric in METRICS, f"metric must be one of {METRICS}, got {cfg.metric!r}"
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


# ---------------------------------------------------------------------------- bodies


class Body(NamedTuple):
    """How ONE robot moves and sees (static functions; vmapped by the trial chunk).

    Attributes:
        init: host ``(spawns [N, 3] (x, y, yaw), seed) -> state`` with leading axis N.
        pose: ``state -> (position [2] (m), heading [] (rad))``.
        control: ``(key, state, command [2], time []) -> (state, velocity [3])``: one
            control period of ``control_dt`` s from ``time`` (s) under ``command``
            (forward m/s, yaw rate rad/s); ``velocity`` is the ego-motion estimate
            (forward m/s, lateral m/s, yaw rate rad/s) at its end.
        observe: ``(state, time) -> frame uint8 [H, W, 3]``.
        control_dt: seconds per control period.
        controls_per_frame: control periods per recorded frame (``1 / (fps dt)``).
    """

    init: Callable
    pose: Callable
    control: Callable
    observe: Callable
    control_dt: float
    controls_per_frame: int


def quadruped_body(gen_cfg, parts) -> Body:
    """The dataset's robot: MJX quadruped, gait controller, ray-cast camera.

    Args:
        gen_cfg: the dataset's :class:`~mpjax.sim.dataset.GenerateConfig` (fps,
            ego-motion noise).
        parts: :func:`mpjax.sim.dataset.build_world` of that config.
    """
    import jax
    import jax.numpy as jnp

    from mpjax.sim import camera, world
    from mpjax.sim import dataset as ds
    from mpjax.sim import quadruped as qd

    scene, robot_cfg, cam_cfg = parts["scene"], parts["robot_cfg"], parts["cam_cfg"]
    mj_model, mjx_model = parts["mj_model"], parts["mjx_model"]
    control_dt = float(robot_cfg.timestep * robot_cfg.substeps)
    noise = qd.EgoNoise(
        std=np.asarray(gen_cfg.noise_std, np.float32),
        bias=np.asarray(gen_cfg.noise_bias, np.float32),
    )

    def init(spawns, seed):
        data = ds.host_init(mj_model, mjx_model, spawns, robot_cfg, seed)
        data = jax.tree.map(jnp.asarray, data)
        n = len(spawns)
        ctrl = jax.tree.map(
            lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))),
            qd.controller_init(robot_cfg),
        )
        return data, ctrl

    def pose(state):
        return qd.planar_pose(state[0])

    def control(key, state, command, time):
        data, ctrl = state
        # moving bodies at the end of the period, as the dataset
        data = ds._set_mocap(data, scene, time + control_dt)
        # the gait controller broadcasts implicitly ([4, 2] * [2]), see dataset.py
        with jax.numpy_rank_promotion("allow"):
            data, ctrl = world.step(mjx_model, data, command, ctrl, cfg=robot_cfg)
        velocity = qd.ego_motion(data, robot_cfg, key, noise)
        return (data, ctrl), velocity

    def observe(state, time):
        with jax.numpy_rank_promotion("allow"):  # the camera broadcasts [N, 1] * [3]
            rgb, _ = camera.render(mjx_model, state[0], cam_cfg, scene.light_at(time))
        return camera.to_uint8(rgb)

    return Body(
        init, pose, control, observe, control_dt, ds.frame_every(gen_cfg, robot_cfg)
    )


def unicycle_body(
    resolution: int = 8, control_dt: float = 0.1, controls_per_frame: int = 1
) -> Body:
    """A kinematic unicycle that executes its command exactly (tests, planner checks).

    Its velocity reading is the command (forward, 0, yaw rate); its frames are black.
    """
    import jax.numpy as jnp

    def init(spawns, seed):
        del seed
        spawns = jnp.asarray(spawns, jnp.float32)
        return {"position": spawns[:, :2], "heading": spawns[:, 2]}

    def pose(state):
        return state["position"], state["heading"]

    def control(key, state, command, time):
        del key, time
        heading = state["heading"]
        direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        state = {
            "position": state["position"] + control_dt * command[0] * direction,
            "heading": heading + control_dt * command[1],
        }
        zero = jnp.zeros((), command.dtype)
        return state, jnp.stack([command[0], zero, command[1]])

    def observe(state, time):
        del state, time
        return jnp.zeros((resolution, resolution, 3), jnp.uint8)

    return Body(init, pose, control, observe, float(control_dt), controls_per_frame)


# ----------------------------------------------------------------------- host planning


class TrialWorld(NamedTuple):
    """Everything the trials need about a scene.

    Attributes:
        body: the robot (:class:`Body`).
        occupancy: :class:`~mpjax.sim.scenes.base.Occupancy` of the scene.
        host: :class:`~mpjax.sim.navigation.HostPlan` of the goal pool.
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
        pool, host: :func:`mpjax.sim.navigation.make_plan` of the scene.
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
    fields = navigation.distance_fields(host.cost, res, cells)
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
        gen_cfg: :class:`~mpjax.sim.dataset.GenerateConfig` (e.g. of the training data,
            ``mpjax.config.from_dict(GenerateConfig, meta["config"])``).
        landmarks: landmark names of the scene.
    """
    from mpjax.sim import dataset as ds

    ds.validate_config(gen_cfg)
    parts = ds.build_world(gen_cfg)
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
        path = navigation.descend(pool[goal], (iy, ix), max_steps=ahead)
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
    import jax.numpy as jnp

    max_hops = int(math.ceil(cfg.lookahead / cfg.min_resolution))
    target, _ = navigation.carrot(plan, goal, position, cfg.lookahead, max_hops)
    command = navigation.steer(position, heading, target, cfg)
    arrived = jnp.sum((plan.goal_xy[goal] - position) ** 2) < cfg.goal_tolerance**2
    return jnp.where(arrived, jnp.zeros_like(command), command)


def control_step(body: Body, plan, nav: NavConfig, goal, carry: TrialCarry, _):
    """One control period of one trial: follower command, then the body."""
    import jax
    import jax.numpy as jnp

    key, k_noise = jax.random.split(carry.key)
    position, heading = body.pose(carry.state)
    command = homing_command(plan, goal, position, heading, nav)
    time = carry.tick.astype(jnp.float32) * body.control_dt
    state, velocity = body.control(k_noise, carry.state, command, time)
    return TrialCarry(state, key, carry.tick + 1), velocity


def frame_step(body: Body, plan, nav: NavConfig, goal, carry: TrialCarry, _):
    """One recorded frame of one trial: observe, then ``controls_per_frame`` control
    periods (as :func:`mpjax.sim.dataset.make_chunk`)."""
    import jax
    import jax.numpy as jnp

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
    import jax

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
        embed: host ``window -> latents [N, T-1, D]``; ``window`` holds NumPy
            ``frames uint8 [N, T, H, W, 3]``, ``velocity [N, T, 3]``, ``position [N, T,
            2]`` and ``heading [N, T]``; latent ``i`` pairs with frame ``i + 1``.
        bank: :class:`~mpjax.metrics.landmarks.MemoryBank` of its training latents.
    """

    name: str
    embed: Callable
    bank: Any


class TrialRecord(NamedTuple):
    """Outcome of N trials of one model (NumPy).

    Attributes:
        start: ``[N, 3]`` start pose (x m, y m, yaw rad).
        query_position: ``[N, 2]`` position of the query latent's frame (m).
        true: ``int [N]`` index of the landmark nearest to ``query_position``.
        second: ``int [N]`` the second-nearest landmark.
        predicted: ``int [N]`` the identified landmark.
        path: ``[N, P, 2]`` positions of every frame, query walk then navigation (m).
        query_frames: ``P_q``: the first ``P_q`` path points are the query walk.
        final_position: ``[N, 2]`` (m).
        distance_true: ``[N]`` final distance to the true nearest landmark (m).
        distance_predicted: ``[N]`` final distance to the predicted landmark (m).
        identified: bool ``[N]``: predicted == true.
        reached_predicted: bool ``[N]``: ``distance_predicted <= goal_radius``.
        success: bool ``[N]``: ``distance_true <= goal_radius``.
        goal_radius: the success radius (m).
    """

    start: np.ndarray
    query_position: np.ndarray
    true: np.ndarray
    second: np.ndarray
    predicted: np.ndarray
    path: np.ndarray
    query_frames: int
    final_position: np.ndarray
    distance_true: np.ndarray
    distance_predicted: np.ndarray
    identified: np.ndarray
    reached_predicted: np.ndarray
    success: np.ndarray
    goal_radius: float


def _windows(chunk, carry, plan, goal, n_windows: int):
    """Run ``n_windows`` chunks; returns ``(carry, [Frame [N, T, ...]] per window)``."""
    import jax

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
) -> dict[str, TrialRecord]:
    """Online trials of every model on the same starts and query walks.

    Args:
        world: :func:`quadruped_world` / :func:`make_world`.
        models: sequence of :class:`OnlineModel` (distinct names).
        cfg: trial settings (validated first).
        seed: seed of the starts, the joint jitter and the sensor noise.
        progress: print a line per phase.

    Returns:
        ``{model name: TrialRecord}``. Deterministic for ``(world, models, cfg,
        seed)``.
    """
    import jax
    import jax.numpy as jnp

    from mpjax.metrics import landmarks as lm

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
    for m in models:
        labels = np.asarray(m.bank.labels)
        require(
            bool((labels >= 0).any()),
            f"model {m.name!r}: its memory bank holds no latent near any landmark "
            "(raise the bank radius)",
        )
        require(
            int(labels.max()) < n_land,
            f"model {m.name!r}: bank labels reach {int(labels.max())}, "
            f"but there are {n_land} landmarks",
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
    d = np.linalg.norm(
        query_position[:, None, :] - world.landmark_xy[None, :, :], axis=-1
    )
    order = np.argsort(d, axis=1, kind="stable")
    true, second = order[:, 0], order[:, 1]
    query_path = np.concatenate([w.position for w in walked], axis=1)
    # one key per (trial, model) for the navigation phase (never reused)
    nav_keys = jax.vmap(lambda k: jax.random.split(k, len(models)))(carry.key)
    n_nav = int(math.ceil(cfg.nav_frames / cfg.seq_len))
    records = {}
    for m_index, model in enumerate(models):
        latents = np.asarray(model.embed(window))
        require(
            latents.ndim == 3 and latents.shape[:2] == (cfg.trials, cfg.seq_len - 1),
            f"model {model.name!r}: embed must return [N, T-1, D] = "
            f"[{cfg.trials}, {cfg.seq_len - 1}, D], got {latents.shape}",
        )
        require(
            latents.shape[2] == np.shape(model.bank.embeddings)[1],
            f"model {model.name!r}: latents of size {latents.shape[2]} but bank "
            f"embeddings of size {np.shape(model.bank.embeddings)[1]}",
        )
        predicted, _ = lm.identify(model.bank, jnp.asarray(latents[:, -1]), cfg.metric)
        predicted = np.asarray(predicted, np.int64)
        goal = jnp.asarray(world.n_pool + predicted, jnp.int32)
        state = carry._replace(key=nav_keys[:, m_index])
        log(f"online: {model.name}: navigating {n_nav * cfg.seq_len} frames")
        _, moved = _windows(chunk, state, plan, goal, n_nav)
        nav_path = np.concatenate([w.position for w in moved], axis=1)
        path = np.concatenate([query_path, nav_path], axis=1).astype(np.float64)
        final = path[:, -1]
        rows = np.arange(cfg.trials)
        dist = np.linalg.norm(
            final[:, None, :] - world.landmark_xy[None, :, :], axis=-1
        )
        records[model.name] = TrialRecord(
            start=starts.pose.astype(np.float64),
            query_position=query_position,
            true=true,
            second=second,
            predicted=predicted,
            path=path,
            query_frames=int(query_path.shape[1]),
            final_position=final,
            distance_true=dist[rows, true],
            distance_predicted=dist[rows, predicted],
            identified=predicted == true,
            reached_predicted=dist[rows, predicted] <= cfg.goal_radius,
            success=dist[rows, true] <= cfg.goal_radius,
            goal_radius=float(cfg.goal_radius),
        )
    return records


def summarize(record: TrialRecord) -> dict:
    """Scores of one model's trials.

    Returns:
        dict: ``trials``, ``successes``, ``success_rate`` (identified and reached the
        true nearest landmark), ``identification_accuracy``, ``navigation_rate``
        (reached the predicted landmark, whatever it was), ``failures``,
        ``failures_second_closest`` (failures whose prediction was the second-closest
        landmark: the paper's failure mode) and its share ``second_closest_share``
        (NaN without failures), ``failures_misidentified``.
    """
    n = int(record.success.size)
    success = np.asarray(record.success, bool)
    fail = ~success
    second = fail & (record.predicted == record.second)
    n_fail = int(fail.sum())
    return {
        "trials": n,
        "successes": int(success.sum()),
        "success_rate": float(success.mean()),
        "identification_accuracy": float(np.mean(record.identified)),
        "navigation_rate": float(np.mean(record.reached_predicted)),
        "failures": n_fail,
        "failures_misidentified": int((fail & ~record.identified).sum()),
        "failures_second_closest": int(second.sum()),
        "second_closest_share": float(second.sum() / n_fail) if n_fail else math.nan,
    }
