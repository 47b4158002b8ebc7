"""Dataset generation (``mpjax data generate``): batched simulation written as shards.

Generation (:func:`generate`) is one jitted ``lax.scan`` over the frames of a chunk;
inside, robots are vmapped and each frame runs ``control_hz / fps`` control periods
(navigation -> gait controller -> MJX physics) and one first-person render. Each chunk
becomes one shard of the layout in :mod:`mpjax.sim.dataset`, with the simulation state
after it as the resume point.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import shutil
import time as _time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from tqdm import tqdm

from mpjax.config import to_dict
from mpjax.errors import UserError, require
from mpjax.io import atomic_write_json, load_checkpoint
from mpjax.sim import camera, gait, navigation, planning, world
from mpjax.sim import quadruped as qd
from mpjax.sim._mjx import mjx
from mpjax.sim.dataset import (
    FIELDS,
    FORMAT_NAME,
    FORMAT_VERSION,
    SHARD_PREFIX,
    UNITS,
    load_shard,
    read_meta,
    shard_name,
    write_shard,
)
from mpjax.sim.navigation import NavConfig
from mpjax.sim.scenes import build_scene

SCENE_NAMES = ("aliased", "dynamic_indoor", "forest_cave_river", "eden")


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """What ``mpjax data generate`` produces (everything that changes the bytes).

    Attributes:
        scene: scene name. scene_seed: seed of the scene layout.
        scene_params: scene parameter overrides as ``("key=value", ...)``.
        robots: number of robots R (vmapped). steps: frames per robot.
        fps: frames per second. resolution: frame height = width (pixels).
        seed: seed of spawns, goals, navigation choices and sensor noise.
        chunk: frames per shard.
        noise_std, noise_bias: ego-motion sensor noise ``[3]`` (m/s, m/s, rad/s).
        nav: navigation settings.
    """

    scene: str = "aliased"
    scene_seed: int = 0
    scene_params: tuple[str, ...] = ()
    robots: int = 64
    steps: int = 2000
    fps: float = 10.0
    resolution: int = 64
    seed: int = 0
    chunk: int = 100
    noise_std: tuple[float, ...] = (0.0, 0.0, 0.0)
    noise_bias: tuple[float, ...] = (0.0, 0.0, 0.0)
    nav: NavConfig = NavConfig()


def smoke_config(cfg: GenerateConfig) -> GenerateConfig:
    """A tiny version of ``cfg`` (finishes in about a minute on CPU)."""
    return dataclasses.replace(
        cfg,
        robots=min(cfg.robots, 2),
        steps=min(cfg.steps, 12),
        chunk=min(cfg.chunk, 6),
        resolution=min(cfg.resolution, 16),
        nav=dataclasses.replace(cfg.nav, n_goals=min(cfg.nav.n_goals, 8)),
    )


def parse_scene_params(items) -> dict[str, Any]:
    """``("key=value", ...)`` -> dict with numbers parsed (lists as ``a,b``)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise UserError(f"scene parameter must be key=value, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = value.strip()
    return out


def validate_config(cfg: GenerateConfig) -> None:
    """Raise :class:`UserError` naming the first bad value (before JAX sees it)."""
    require(
        cfg.scene in SCENE_NAMES,
        f"unknown scene {cfg.scene!r} (known: {', '.join(SCENE_NAMES)})",
    )
    require(cfg.robots >= 1, f"--robots must be >= 1, got {cfg.robots}")
    require(cfg.steps >= 1, f"--steps must be >= 1, got {cfg.steps}")
    require(cfg.chunk >= 1, f"--chunk must be >= 1, got {cfg.chunk}")
    require(cfg.fps > 0 and math.isfinite(cfg.fps), f"--fps must be > 0, got {cfg.fps}")
    require(
        8 <= cfg.resolution <= 1024,
        f"--resolution must be in [8, 1024], got {cfg.resolution}",
    )
    require(cfg.seed >= 0, f"--seed must be >= 0, got {cfg.seed}")
    require(cfg.scene_seed >= 0, f"scene seed must be >= 0, got {cfg.scene_seed}")
    for name in ("noise_std", "noise_bias"):
        value = getattr(cfg, name)
        require(len(value) == 3, f"{name} must have 3 values, got {value}")
    require(min(cfg.noise_std) >= 0, f"noise_std must be >= 0, got {cfg.noise_std}")
    navigation.validate(cfg.nav)
    frame_every(cfg, qd.QuadrupedConfig())  # fps must divide the control rate


def config_record(cfg: GenerateConfig) -> dict:
    """The JSON record of ``cfg`` stored in ``meta.json``."""
    return json.loads(json.dumps(to_dict(cfg)))


class SimCarry(NamedTuple):
    """Batched simulation state carried across frames and shards.

    Attributes:
        data: ``mjx.Data`` with leading axis R. ctrl: controller state [R].
        nav: :class:`~mpjax.sim.navigation.NavState` [R]. key: PRNG key.
        tick: int32 ``[]`` control periods since the start (time = tick * control_dt).
    """

    data: Any
    ctrl: Any
    nav: Any
    key: Any
    tick: Any


def build_world(cfg: GenerateConfig):
    """Scene, MJCF models, navigation plan and camera settings of a config.

    Returns:
        dict with ``scene``, ``mj_model``, ``mjx_model``, ``plan`` (NumPy
        :class:`NavPlan`), ``host`` (:class:`HostPlan`), ``robot_cfg``, ``cam_cfg``.
    """
    scene = build_scene(
        cfg.scene, cfg.scene_seed, **parse_scene_params(cfg.scene_params)
    )
    robot_cfg = qd.QuadrupedConfig()
    mjcf = world.compose_world(
        scene.worldbody_xml, robot_cfg, assets_xml=scene.assets_xml
    )
    mj_model, mjx_model = world.load_world(mjcf)
    plan, host = planning.make_plan(scene.occupancy, cfg.nav, seed=cfg.seed)
    cam_cfg = camera.CameraConfig(
        width=cfg.resolution, height=cfg.resolution, depth=False
    )
    return dict(
        scene=scene,
        mj_model=mj_model,
        mjx_model=mjx_model,
        plan=plan,
        host=host,
        robot_cfg=robot_cfg,
        cam_cfg=cam_cfg,
    )


def frame_every(cfg: GenerateConfig, robot_cfg) -> int:
    """Control periods per frame (``control_hz / fps``, must be a whole number)."""
    control_dt = robot_cfg.timestep * robot_cfg.substeps
    ratio = 1.0 / (cfg.fps * control_dt)
    n = int(round(ratio))
    require(
        n >= 1 and abs(ratio - n) < 1e-6,
        f"--fps {cfg.fps} must divide the control rate {1.0 / control_dt:g} Hz",
    )
    return n


def host_init(mj_model, mjx_model, spawns, robot_cfg, seed: int, joint_noise=0.02):
    """Batched ``mjx.Data`` of robots standing at ``spawns``, computed on the host.

    Same state as ``vmap(mpjax.sim.world.init)`` (trunk ``spawn_height`` + 1 cm above
    the terrain under the spawn, nominal joints plus Gaussian jitter, a forward pass),
    but with MuJoCo's C forward pass per robot instead of a jitted ``mjx.forward``,
    which saves a long XLA compilation. The joint jitter comes from ``seed`` (NumPy).

    Args:
        mj_model, mjx_model: from :func:`mpjax.sim.world.load_world`.
        spawns: ``[R, 3]`` x (m), y (m), yaw (rad).
        robot_cfg: the robot configuration the world was composed with.
        seed: seed of the joint jitter.
        joint_noise: jitter std (rad).

    Returns:
        ``mjx.Data`` with a leading robot axis R (NumPy leaves).
    """
    rng = np.random.default_rng(seed + 104729)
    nominal = qd.nominal_joint_angles(robot_cfg)
    groups = np.zeros(6, np.uint8)
    groups[world.TERRAIN_GROUP] = 1
    geomid = np.zeros(1, np.int32)
    datas = []
    for x, y, yaw in np.asarray(spawns, np.float64):
        d = mujoco.MjData(mj_model)
        mujoco.mj_kinematics(mj_model, d)
        dist = mujoco.mj_ray(
            mj_model,
            d,
            np.array([x, y, 50.0]),
            np.array([0, 0, -1.0]),
            groups,
            1,
            -1,
            geomid,
        )
        ground = 50.0 - dist if geomid[0] >= 0 else 0.0
        d.qpos[0:7] = [
            x,
            y,
            ground + robot_cfg.spawn_height + 0.01,
            math.cos(yaw / 2),
            0.0,
            0.0,
            math.sin(yaw / 2),
        ]
        d.qpos[7 : 7 + qd.NU] = nominal + joint_noise * rng.standard_normal(qd.NU)
        d.ctrl[0 : qd.NU] = nominal
        mujoco.mj_forward(mj_model, d)
        datas.append(d)
    template = mjx.put_data(mj_model, datas[0], impl="jax")
    r = len(datas)

    def fill(path, leaf):
        name = getattr(path[-1], "name", None)
        leaf = np.asarray(leaf)
        if len(path) == 1 and name is not None and hasattr(datas[0], name):
            values = [np.asarray(getattr(d, name)) for d in datas]
            if values[0].size == leaf.size:
                return np.stack([v.reshape(leaf.shape) for v in values]).astype(
                    leaf.dtype
                )
        return np.broadcast_to(leaf, (r, *leaf.shape)).copy()

    return jax.tree_util.tree_map_with_path(fill, template)


def init_carry(cfg: GenerateConfig, parts) -> SimCarry:
    """The simulation state at time 0 (spawns, controller, first goals)."""

    scene, host = parts["scene"], parts["host"]
    spawns = planning.sample_spawns(
        host, scene.occupancy, cfg.robots, seed=cfg.seed, region=scene.spawn_region
    )
    key = jax.random.key(cfg.seed)
    key, k_nav = jax.random.split(key)
    robot_cfg = parts["robot_cfg"]
    data = host_init(parts["mj_model"], parts["mjx_model"], spawns, robot_cfg, cfg.seed)
    data = jax.tree.map(jnp.asarray, data)
    data = set_mocap(data, scene, jnp.zeros((), jnp.float32))
    ctrl = jax.tree.map(
        lambda x: jnp.broadcast_to(x, (cfg.robots, *jnp.shape(x))),
        gait.controller_init(robot_cfg),
    )
    plan = jax.tree.map(jnp.asarray, parts["plan"])
    nav = jax.vmap(navigation.nav_init, in_axes=(0, None))(
        jax.random.split(k_nav, cfg.robots), plan
    )
    return SimCarry(data, ctrl, nav, key, jnp.zeros((), jnp.int32))


def set_mocap(data, scene, t):
    """Put the scene's mocap bodies at their time-``t`` pose (one robot's data or a
    batch: the pose is broadcast to ``data.mocap_pos`` / ``mocap_quat``)."""
    if not scene.mocap_bodies:
        return data
    pos, quat = scene.mocap_at(t)
    return data.replace(
        mocap_pos=jnp.broadcast_to(pos, data.mocap_pos.shape).astype(
            data.mocap_pos.dtype
        ),
        mocap_quat=jnp.broadcast_to(quat, data.mocap_quat.shape).astype(
            data.mocap_quat.dtype
        ),
    )


def make_chunk(cfg: GenerateConfig, parts):
    """``chunk(carry, plan, n_frames) -> (carry, outputs)`` (jitted; model closed over).

    ``outputs`` are the :data:`FIELDS` arrays with time first: ``[T, R, ...]``.
    """

    scene = parts["scene"]
    robot_cfg = parts["robot_cfg"]
    cam_cfg = parts["cam_cfg"]
    n_sub = frame_every(cfg, robot_cfg)
    control_dt = float(robot_cfg.timestep * robot_cfg.substeps)
    nav_cfg = cfg.nav
    noise = qd.EgoNoise(
        std=jnp.asarray(cfg.noise_std, jnp.float32),
        bias=jnp.asarray(cfg.noise_bias, jnp.float32),
    )
    R = cfg.robots
    step_one = functools.partial(world.step, cfg=robot_cfg)

    def control(mjx_model, plan, carry, _):
        data, ctrl, nav, key, tick = carry
        key, k_nav, k_noise = jax.random.split(key, 3)
        position, heading = jax.vmap(qd.planar_pose)(data)
        nav, command = jax.vmap(
            navigation.nav_step, in_axes=(0, 0, 0, 0, None, None, None)
        )(jax.random.split(k_nav, R), nav, position, heading, plan, nav_cfg, control_dt)
        data = set_mocap(data, scene, (tick + 1).astype(jnp.float32) * control_dt)
        with jax.numpy_rank_promotion("allow"):  # see the camera call below
            data, ctrl = jax.vmap(step_one, in_axes=(None, 0, 0, 0))(
                mjx_model, data, command, ctrl
            )
        velocity = jax.vmap(lambda d, k: qd.ego_motion(d, robot_cfg, k, noise))(
            data, jax.random.split(k_noise, R)
        )
        return (data, ctrl, nav, key, tick + 1), velocity

    def frame(mjx_model, plan, carry, _):
        data, ctrl, nav, key, tick = carry
        t = tick.astype(jnp.float32) * control_dt
        position, heading = jax.vmap(qd.planar_pose)(data)
        light = scene.light_at(t)
        # camera.render and the gait controller broadcast
        # implicitly ([N, 1] * [3], [4, 2] * [2]): allow rank promotion while tracing
        # them, so generation also works under jax_numpy_rank_promotion="raise"
        with jax.numpy_rank_promotion("allow"):
            rgb, _ = jax.vmap(camera.render, in_axes=(None, 0, None, None))(
                mjx_model, data, cam_cfg, light
            )
        pixels = camera.to_uint8(rgb)
        carry, velocity = jax.lax.scan(
            functools.partial(control, mjx_model, plan),
            (data, ctrl, nav, key, tick),
            None,
            length=n_sub,
        )
        out = dict(
            frames=pixels,
            velocity=jnp.mean(velocity, axis=0).astype(jnp.float32),
            position=position.astype(jnp.float32),
            heading=heading.astype(jnp.float32),
            time=jnp.broadcast_to(t, (R,)).astype(jnp.float32),
        )
        return carry, out

    # the camera reads the model's geometry tables on the host: close over the model
    mjx_model = parts["mjx_model"]

    @functools.partial(jax.jit, static_argnames=("n_frames",))
    def chunk(carry: SimCarry, plan, n_frames: int):
        carry, out = jax.lax.scan(
            functools.partial(frame, mjx_model, plan),
            tuple(carry),
            None,
            length=n_frames,
        )
        return SimCarry(*carry), out

    return chunk


def _existing_shards(root: Path, meta: dict, cfg: GenerateConfig) -> int:
    """Validate the shards already written; returns how many consecutive are
    complete."""
    h = cfg.resolution
    done = 0
    for k, entry in enumerate(meta.get("shards", [])):
        require(
            entry.get("name") == shard_name(k),
            f"{root / 'meta.json'}: shard {k} is listed as {entry.get('name')!r}",
        )
        t = int(entry["stop"]) - int(entry["start"])
        load_shard(root / entry["name"], expect=(cfg.robots, t, h, h))
        done = k + 1
    # a shard renamed into place just before an interruption but not yet listed
    while (root / shard_name(done)).is_dir():
        start, stop = _shard_range(cfg, done)
        load_shard(root / shard_name(done), expect=(cfg.robots, stop - start, h, h))
        require(
            (root / shard_name(done) / "state.npz").is_file(),
            f"{root / shard_name(done)} has no state.npz: cannot resume after it",
        )
        done += 1
    return done


def _shard_range(cfg: GenerateConfig, index: int) -> tuple[int, int]:
    start = index * cfg.chunk
    return start, min(cfg.steps, start + cfg.chunk)


def n_shards(cfg: GenerateConfig) -> int:
    """Number of shards of a run."""
    return int(math.ceil(cfg.steps / cfg.chunk))


def _meta(cfg: GenerateConfig, scene, shards: list[dict], extra=None) -> dict:
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "scene": scene.describe(),
        "config": config_record(cfg),
        "fps": cfg.fps,
        "resolution": [cfg.resolution, cfg.resolution],
        "robots": cfg.robots,
        "steps": cfg.steps,
        "fields": list(FIELDS),
        "units": UNITS,
        "shards": shards,
        "complete": len(shards) == n_shards(cfg),
    }
    if extra:
        meta.update(extra)
    return meta


def generate(
    cfg: GenerateConfig, out, progress: bool = True, stop_after: int | None = None
) -> Path:
    """Generate (or resume) a dataset in ``out``.

    Args:
        cfg: what to generate (validated first).
        out: dataset folder (created; an existing one must hold the same config).
        progress: show a tqdm bar.
        stop_after: write at most this many new shards, then return (tests of resume).

    Returns:
        The dataset folder.
    """
    validate_config(cfg)
    root = Path(out)
    record = config_record(cfg)
    done = 0
    if (root / "meta.json").exists():
        meta = read_meta(root)
        if meta.get("config") != record:
            diffs = _diff(meta.get("config", {}), record)
            raise UserError(
                f"{root} holds a dataset generated with a different config ({diffs}); "
                "use a new --out folder"
            )
        done = _existing_shards(root, meta, cfg)
    elif root.exists():
        require(root.is_dir(), f"--out {root} is not a folder")
        require(
            not any(p.name.startswith(SHARD_PREFIX) for p in root.iterdir()),
            f"--out {root} holds shards but no meta.json; use a new folder",
        )
    parts = build_world(cfg)  # bad scene parameters fail here, before any writing
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(f".{SHARD_PREFIX}*.tmp"):  # our own interrupted temp folders
        shutil.rmtree(stale, ignore_errors=True)

    scene = parts["scene"]
    total = n_shards(cfg)
    shards = [
        {
            "name": shard_name(k),
            "start": _shard_range(cfg, k)[0],
            "stop": _shard_range(cfg, k)[1],
        }
        for k in range(done)
    ]
    atomic_write_json(root / "meta.json", _meta(cfg, scene, shards))
    if done == total:
        return root
    carry = init_carry(cfg, parts)
    if done > 0:
        carry, _ = load_checkpoint(root / shard_name(done - 1) / "state.npz", carry)
        carry = SimCarry(*carry)
    chunk = make_chunk(cfg, parts)
    plan = jax.tree.map(jnp.asarray, parts["plan"])
    bar = None
    if progress:
        bar = tqdm(total=total, initial=done, unit="shard", desc=f"data {cfg.scene}")
    written = 0
    compiled = _COMPILED.setdefault(json.dumps(record, sort_keys=True), {})
    timing = {"compile_s": 0.0, "simulate_s": 0.0, "write_s": 0.0, "frames": 0}
    for k in range(done, total):
        if stop_after is not None and written >= stop_after:
            break
        start, stop = _shard_range(cfg, k)
        n = stop - start
        t0 = _time.perf_counter()
        if n not in compiled:  # ahead-of-time: one compilation per chunk length
            compiled[n] = chunk.lower(carry, plan, n_frames=n).compile()
        t1 = _time.perf_counter()
        carry, out = compiled[n](carry, plan)
        out = jax.device_get(out)  # waits for the device
        t2 = _time.perf_counter()
        times = (np.arange(start, stop, dtype=np.float64) / cfg.fps).astype(np.float32)
        arrays = {name: np.swapaxes(np.asarray(out[name]), 0, 1) for name in FIELDS}
        arrays["time"] = np.broadcast_to(times, (cfg.robots, stop - start)).copy()
        write_shard(root, k, arrays, state=carry)
        shards.append({"name": shard_name(k), "start": start, "stop": stop})
        nav = jax.device_get(carry.nav)
        t3 = _time.perf_counter()
        timing["compile_s"] += t1 - t0
        timing["simulate_s"] += t2 - t1
        timing["write_s"] += t3 - t2
        timing["frames"] += n * cfg.robots
        quat = np.asarray(jax.device_get(carry.data.qpos[:, 3:7]))
        up = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)  # trunk z . world z
        stats = {
            "goals_reached": int(np.sum(nav.reached)),
            "replans": int(np.sum(nav.replans)),
            "fallen": int(np.sum(up < 0.5)),
            "device": str(jax.devices()[0].device_kind),
            "last_run": {
                **{k_: round(v, 3) for k_, v in timing.items() if k_ != "frames"},
                "frames": timing["frames"],
                "frames_per_s": round(
                    timing["frames"] / max(timing["simulate_s"], 1e-9)
                ),
            },
        }
        atomic_write_json(
            root / "meta.json", _meta(cfg, scene, shards, {"stats": stats})
        )
        written += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                sim_fps=f"{timing['frames'] / max(timing['simulate_s'], 1e-9):.0f}"
            )
    if bar is not None:
        bar.close()
    return root


#: Compiled chunk programs of this process, by config record and chunk length: a resumed
#: or repeated run with the same config (same model, scene and plan) compiles once.
_COMPILED: dict[str, dict] = {}


def _diff(old: dict, new: dict, prefix="") -> str:
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            sub = _diff(a, b, f"{prefix}{key}.")
            if sub:
                out.append(sub)
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} there vs {b!r} now")
    return "; ".join(out)
