"""Synthetic quadruped datasets: batched generation, atomic shards, mmap reading.

Layout of ``DATA_DIR`` (format version :data:`FORMAT_VERSION`)::

    meta.json         format, scene (name, seed, params, landmarks), config, fps,
                      resolution, units, shards list (written atomically)
    shard_00000/      ``chunk`` frames of all R robots; a folder written under a
                      temporary name and renamed when complete, holding
      frames.npy        uint8   [R, T_chunk, H, W, 3]
      velocity.npy      float32 [R, T_chunk, 3]  forward m/s, lateral m/s,
                                                 yaw rate rad/s (body frame)
      position.npy      float32 [R, T_chunk, 2]  world x, y (m)
      heading.npy       float32 [R, T_chunk]     world yaw (rad)
      time.npy          float32 [R, T_chunk]     seconds since the start
      state.npz         simulation state after this shard (resume point)
    shard_00001/ ...

``velocity[r, t]`` is the robot's own ego-motion estimate (velocimeter + gyro, optional
noise) averaged over the interval ``[time[t], time[t] + 1/fps)`` that *follows* frame
``t``; ``frames``, ``position`` and ``heading`` are sampled at ``time[t]``. So
``position[t+1] ~ position[t] + R(heading[t]) velocity[t, :2] / fps``.
``state.npz`` holds the whole simulation state after the shard (MJX data, controller,
navigation, PRNG key): an interrupted run resumes at the next missing shard and produces
the same bytes as an uninterrupted run with the same seed.

Generation (:func:`generate`) is one jitted ``lax.scan`` over the frames of a chunk;
inside, robots are vmapped and each frame runs ``control_hz / fps`` control periods
(navigation -> gait controller -> MJX physics) and one first-person render.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import tempfile
import time as _time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mpjax.errors import UserError, require
from mpjax.sim.navigation import NavConfig

FORMAT_VERSION = 1
FIELDS = ("frames", "velocity", "position", "heading", "time")
UNITS = {
    "frames": "uint8 RGB",
    "velocity": "body-frame [forward m/s, lateral m/s, yaw rate rad/s], mean over the "
    "interval following the frame",
    "position": "world [x, y] m",
    "heading": "world yaw rad",
    "time": "s since the start",
}
SHARD_PREFIX = "shard_"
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
    from mpjax.sim import navigation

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
    from mpjax.sim.quadruped import QuadrupedConfig

    frame_every(cfg, QuadrupedConfig())  # fps must divide the control rate


def config_record(cfg: GenerateConfig) -> dict:
    """The JSON record of ``cfg`` stored in ``meta.json``."""
    from mpjax.config import to_dict

    return json.loads(json.dumps(to_dict(cfg)))


# --------------------------------------------------------------------- shard I/O


def shard_name(index: int) -> str:
    """Folder name of shard ``index``."""
    return f"{SHARD_PREFIX}{index:05d}"


def write_shard(
    root, index: int, arrays: dict[str, np.ndarray], state: Any = None
) -> Path:
    """Write shard ``index`` atomically: a temporary folder, renamed when complete.

    Args:
        root: dataset folder.
        index: shard number.
        arrays: the :data:`FIELDS` arrays of this chunk.
        state: optional pytree saved as ``state.npz`` (resume point after this shard).

    Returns:
        The shard folder. An existing shard folder is never overwritten.
    """
    from mpjax.io import save_checkpoint

    root = Path(root)
    final = root / shard_name(index)
    if final.exists():
        raise UserError(f"refusing to overwrite existing shard {final}")
    check_arrays(arrays, source=str(final))
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{final.name}.", suffix=".tmp"))
    try:
        for name in FIELDS:
            with open(tmp / f"{name}.npy", "wb") as f:
                np.save(f, np.ascontiguousarray(arrays[name]), allow_pickle=False)
                f.flush()
                os.fsync(f.fileno())
        if state is not None:
            save_checkpoint(tmp / "state.npz", state)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def check_arrays(arrays: dict[str, np.ndarray], source: str, expect=None) -> None:
    """Check dtypes and shapes of one shard's arrays (:class:`UserError` naming the
    file).

    Args:
        arrays: field -> array.
        source: shard folder named in errors.
        expect: optional ``(R, T, H, W)`` the shard must have.
    """
    for name in FIELDS:
        require(name in arrays, f"{source}: missing {name}.npy")
    frames = arrays["frames"]
    require(
        frames.ndim == 5 and frames.shape[-1] == 3 and frames.dtype == np.uint8,
        f"{source}/frames.npy must be uint8 [R, T, H, W, 3], got {frames.dtype} "
        f"{tuple(frames.shape)}",
    )
    r, t, h, w = frames.shape[:4]
    if expect is not None:
        require(
            (r, t, h, w) == tuple(expect),
            f"{source}/frames.npy has [R, T, H, W] = {(r, t, h, w)}, expected "
            f"{tuple(expect)} (mismatched shard)",
        )
    want = {
        "velocity": (r, t, 3),
        "position": (r, t, 2),
        "heading": (r, t),
        "time": (r, t),
    }
    for name, shape in want.items():
        a = arrays[name]
        require(
            tuple(a.shape) == shape and a.dtype == np.float32,
            f"{source}/{name}.npy must be float32 {list(shape)}, got {a.dtype} "
            f"{list(a.shape)}",
        )


def load_shard(folder, expect=None, mmap: bool = True) -> dict[str, np.ndarray]:
    """Memory-map one shard's arrays, checking them (corrupt -> :class:`UserError`)."""
    folder = Path(folder)
    require(folder.is_dir(), f"dataset shard not found: {folder}")
    arrays = {}
    for name in FIELDS:
        file = folder / f"{name}.npy"
        require(file.is_file(), f"dataset shard is missing {file}")
        try:
            arrays[name] = np.load(
                file, mmap_mode="r" if mmap else None, allow_pickle=False
            )
        except (ValueError, OSError, EOFError) as err:
            raise UserError(f"corrupt dataset file {file}: {err}") from None
    check_arrays(arrays, str(folder), expect)
    return arrays


def read_meta(root) -> dict:
    """Parse ``meta.json`` of a dataset folder (missing/corrupt ->
    :class:`UserError`)."""
    root = Path(root)
    path = root / "meta.json"
    require(root.is_dir(), f"dataset directory not found: {root}")
    require(path.is_file(), f"not a dataset directory (no meta.json): {root}")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"corrupt {path}: {err}") from None
    require(
        isinstance(meta, dict) and meta.get("format") == "mpjax-sim-dataset",
        f"{path} is not an mpjax dataset record",
    )
    require(
        meta.get("format_version") == FORMAT_VERSION,
        f"{path}: format version {meta.get('format_version')} is not {FORMAT_VERSION}",
    )
    return meta


# --------------------------------------------------------------------------- reader


class Dataset:
    """A dataset folder with memory-mapped shards.

    Attributes:
        path: the folder. meta: parsed ``meta.json``.
        n_robots: R. n_steps: frames per robot over all shards.
        resolution: ``(H, W)``. fps: frames per second.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.meta = read_meta(self.path)
        shards = self.meta.get("shards", [])
        require(bool(shards), f"dataset {self.path} has no shards yet")
        cfg = self.meta["config"]
        r, h = int(cfg["robots"]), int(cfg["resolution"])
        self.shards = []
        lengths = []
        for entry in shards:
            t = int(entry["stop"]) - int(entry["start"])
            self.shards.append(
                load_shard(self.path / entry["name"], expect=(r, t, h, h))
            )
            lengths.append(t)
        self.starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self.n_robots = r
        self.n_steps = int(self.starts[-1])
        self.resolution = (h, h)
        self.fps = float(self.meta["fps"])

    def __repr__(self):
        return (
            f"Dataset({str(self.path)!r}, robots={self.n_robots}, "
            f"steps={self.n_steps}, resolution={self.resolution})"
        )

    def array(self, name: str) -> np.ndarray:
        """The whole ``[R, T, ...]`` array of one field (concatenated: loads into
        RAM)."""
        require(name in FIELDS, f"unknown dataset field {name!r} (known: {FIELDS})")
        return np.concatenate([np.asarray(s[name]) for s in self.shards], axis=1)

    def read(self, robot: int, start: int, length: int) -> dict[str, np.ndarray]:
        """Frames ``start .. start+length-1`` of one robot (may straddle shards)."""
        require(0 <= robot < self.n_robots, f"robot {robot} out of range")
        require(
            0 <= start and start + length <= self.n_steps,
            f"window [{start}, {start + length}) out of range [0, {self.n_steps})",
        )
        out = {name: [] for name in FIELDS}
        k = int(np.searchsorted(self.starts, start, side="right") - 1)
        t = start
        while t < start + length:
            lo = t - self.starts[k]
            hi = min(start + length, self.starts[k + 1]) - self.starts[k]
            for name in FIELDS:
                out[name].append(self.shards[k][name][robot, lo:hi])
            t = self.starts[k] + hi
            k += 1
        return {name: np.concatenate(parts, axis=0) for name, parts in out.items()}

    def split_robots(self, split: str, val_fraction: float):
        """``(robots, t_lo, t_hi)`` of a split: held-out robots are the last
        ``ceil(val_fraction R)``; with one robot the last ``val_fraction`` of its
        time."""
        require(
            split in ("train", "val", "all"),
            f"split must be train, val or all, got {split!r}",
        )
        require(
            0.0 <= val_fraction < 1.0,
            f"val_fraction must be in [0, 1), got {val_fraction}",
        )
        if split == "all":
            return np.arange(self.n_robots), 0, self.n_steps
        if self.n_robots == 1:
            cut = self.n_steps - int(math.ceil(val_fraction * self.n_steps))
            return (
                (np.zeros(1, np.int64), 0, cut)
                if split == "train"
                else (np.zeros(1, np.int64), cut, self.n_steps)
            )
        n_val = int(math.ceil(val_fraction * self.n_robots)) if val_fraction > 0 else 0
        n_val = min(n_val, self.n_robots - 1)
        cut = self.n_robots - n_val
        robots = np.arange(cut) if split == "train" else np.arange(cut, self.n_robots)
        return robots, 0, self.n_steps

    def windows(
        self,
        length: int = 10,
        split: str = "train",
        val_fraction: float = 0.1,
        stride: int = 1,
    ) -> np.ndarray:
        """All windows of ``length`` frames of a split.

        Returns:
            int64 ``[N, 2]``: (robot, start frame) of each window.
        """
        require(length >= 1, f"window length must be >= 1, got {length}")
        require(stride >= 1, f"stride must be >= 1, got {stride}")
        robots, lo, hi = self.split_robots(split, val_fraction)
        starts = np.arange(lo, hi - length + 1, stride)
        if len(robots) == 0 or len(starts) == 0:
            return np.zeros((0, 2), np.int64)
        rr, ss = np.meshgrid(robots, starts, indexing="ij")
        return np.stack([rr.ravel(), ss.ravel()], axis=1).astype(np.int64)

    def batch(self, index: np.ndarray, length: int) -> dict[str, np.ndarray]:
        """Stack the windows ``index [B, 2]`` into arrays ``[B, length, ...]``."""
        items = [self.read(int(r), int(s), length) for r, s in index]
        return {name: np.stack([it[name] for it in items]) for name in FIELDS}

    def iter_batches(
        self,
        key_or_seed,
        batch_size: int,
        length: int = 10,
        split: str = "train",
        val_fraction: float = 0.1,
        shuffle: bool = True,
        drop_last: bool = True,
    ):
        """One epoch of batches (dicts of NumPy arrays ``[B, length, ...]``).

        Args:
            key_or_seed: an int seed or a JAX PRNG key (the order is a function of it).
            batch_size: windows per batch.
            length: frames per window.
            split, val_fraction: see :meth:`split_robots`.
            shuffle: random order (else in order). drop_last: skip a short last batch.
        """
        require(batch_size >= 1, f"batch_size must be >= 1, got {batch_size}")
        index = self.windows(length, split, val_fraction)
        if shuffle:
            index = index[
                np.random.default_rng(_seed_of(key_or_seed)).permutation(len(index))
            ]
        stop = len(index) - (len(index) % batch_size if drop_last else 0)
        for b in range(0, stop, batch_size):
            yield self.batch(index[b : b + batch_size], length)


def _seed_of(key_or_seed) -> int:
    if isinstance(key_or_seed, (int, np.integer)):
        return int(key_or_seed)
    import jax

    data = np.asarray(jax.random.key_data(key_or_seed)).ravel()
    return int(data.astype(np.uint64)[-1])


def open_dataset(path) -> Dataset:
    """Open a dataset folder written by :func:`generate` (memory-mapped)."""
    return Dataset(path)


# ------------------------------------------------------------------------ generation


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
    from mpjax.sim import camera, navigation, world
    from mpjax.sim import quadruped as qd
    from mpjax.sim.scenes import build_scene

    scene = build_scene(
        cfg.scene, cfg.scene_seed, **parse_scene_params(cfg.scene_params)
    )
    robot_cfg = qd.QuadrupedConfig()
    mjcf = world.compose_world(
        scene.worldbody_xml, robot_cfg, assets_xml=scene.assets_xml
    )
    mj_model, mjx_model = world.load_world(mjcf)
    plan, host = navigation.make_plan(scene.occupancy, cfg.nav, seed=cfg.seed)
    cam_cfg = _camera_config(camera, cfg.resolution)
    return dict(
        scene=scene,
        mj_model=mj_model,
        mjx_model=mjx_model,
        plan=plan,
        host=host,
        robot_cfg=robot_cfg,
        cam_cfg=cam_cfg,
    )


def _camera_config(camera, resolution: int):
    return camera.CameraConfig(width=resolution, height=resolution, depth=False)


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

    Same state as ``vmap(mpjax.sim.world.init)`` (trunk ``spawn_height`` + 1 cm
    above the
    terrain under the spawn, nominal joints plus Gaussian jitter, a forward pass), but
    with MuJoCo's C forward pass per robot instead of a jitted ``mjx.forward``, which
    saves a long XLA compilation. The joint jitter comes from ``seed`` (NumPy).

    Args:
        mj_model, mjx_model: from :func:`mpjax.sim.world.load_world`.
        spawns: ``[R, 3]`` x (m), y (m), yaw (rad).
        robot_cfg: the robot configuration the world was composed with.
        seed: seed of the joint jitter.
        joint_noise: jitter std (rad).

    Returns:
        ``mjx.Data`` with a leading robot axis R (NumPy leaves).
    """
    import jax
    import mujoco
    from mujoco import mjx

    from mpjax.sim import quadruped as qd
    from mpjax.sim.world import TERRAIN_GROUP

    rng = np.random.default_rng(seed + 104729)
    nominal = qd.nominal_joint_angles(robot_cfg)
    groups = np.zeros(6, np.uint8)
    groups[TERRAIN_GROUP] = 1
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
    import jax
    import jax.numpy as jnp

    from mpjax.sim import navigation
    from mpjax.sim import quadruped as qd

    scene, host = parts["scene"], parts["host"]
    spawns = navigation.sample_spawns(
        host, scene.occupancy, cfg.robots, seed=cfg.seed, region=scene.spawn_region
    )
    key = jax.random.key(cfg.seed)
    key, k_nav = jax.random.split(key)
    robot_cfg = parts["robot_cfg"]
    data = host_init(parts["mj_model"], parts["mjx_model"], spawns, robot_cfg, cfg.seed)
    data = jax.tree.map(jnp.asarray, data)
    data = _set_mocap(data, scene, jnp.zeros((), jnp.float32))
    ctrl = jax.tree.map(
        lambda x: jnp.broadcast_to(x, (cfg.robots, *jnp.shape(x))),
        qd.controller_init(robot_cfg),
    )
    plan = jax.tree.map(jnp.asarray, parts["plan"])
    nav = jax.vmap(navigation.nav_init, in_axes=(0, None))(
        jax.random.split(k_nav, cfg.robots), plan
    )
    return SimCarry(data, ctrl, nav, key, jnp.zeros((), jnp.int32))


def _set_mocap(data, scene, t):
    """Put the scene's mocap bodies at their time-``t`` pose (one robot's data or a
    batch: the pose is broadcast to ``data.mocap_pos`` / ``mocap_quat``)."""
    import jax.numpy as jnp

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
    import functools

    import jax
    import jax.numpy as jnp

    from mpjax.sim import camera, navigation, world
    from mpjax.sim import quadruped as qd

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
        data = _set_mocap(data, scene, (tick + 1).astype(jnp.float32) * control_dt)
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
        # camera.render and the gait controller (robot helper's modules) broadcast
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
        "format": "mpjax-sim-dataset",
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
    from mpjax.io import atomic_write_json, load_checkpoint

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

    import jax
    import jax.numpy as jnp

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
        from tqdm import tqdm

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
            "last_session": {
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
