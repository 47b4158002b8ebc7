"""Dataset format on disk: atomic shards, ``meta.json``, the memory-mapped reader and
the robots' motion streams without their frames (:func:`read_motion`, cut into windows
by :func:`window_index` and :func:`gather_windows`).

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
the same bytes as an uninterrupted run with the same seed. The generator that writes
this layout is :mod:`mpjax.sim.generate`.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mpjax.errors import UserError, require
from mpjax.io import read_json, save_checkpoint

FORMAT_VERSION = 1
FORMAT_NAME = "mpjax-sim-dataset"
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
    meta = read_json(path, f"not a dataset directory (no meta.json): {root}")
    require(
        isinstance(meta, dict) and meta.get("format") == FORMAT_NAME,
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
    data = np.asarray(jax.random.key_data(key_or_seed)).ravel()
    return int(data.astype(np.uint64)[-1])


def open_dataset(path) -> Dataset:
    """Open a dataset folder (memory-mapped; written by
    :func:`mpjax.sim.generate.generate`)."""
    return Dataset(path)


# --------------------------------------------------------------------- motion streams

MOTION_FIELDS = ("velocity", "time", "position", "heading")


def read_motion(path) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, meta)``: the dataset's ``velocity [R, S, 3]``, ``time [R, S]``,
    ``position [R, S, 2]`` and ``heading [R, S]`` (float32, all shards), without its
    frames. A dataset without (finite) velocities is a :class:`UserError`."""
    path = Path(path)
    meta = read_meta(path)
    shards = meta.get("shards") or []
    require(bool(shards), f"dataset {path} has no shards yet")
    for entry in shards:
        file = path / str(entry.get("name")) / "velocity.npy"
        require(
            file.is_file(),
            f"dataset {path} has no velocities ({file} is missing): zero-shot path "
            "integration needs the robot's ego-motion stream",
        )
    dataset = open_dataset(path)
    arrays = {name: dataset.array(name).astype(np.float32) for name in MOTION_FIELDS}
    require(
        bool(np.all(np.isfinite(arrays["velocity"]))),
        f"dataset {path} has non-finite velocities",
    )
    return arrays, dataset.meta


def window_index(
    n_robots: int,
    n_frames: int,
    steps: int,
    stride: int | None = None,
    max_windows: int | None = None,
    seed: int = 0,
) -> np.ndarray:
    """``[N, 2]`` (robot, first frame) of the windows of ``steps + 1`` frames,
    ``stride`` frames apart (default ``steps + 1``: non-overlapping), at most
    ``max_windows`` of them (a seeded subset, in order)."""
    require(steps >= 1, f"window must have >= 1 step, got {steps}")
    require(
        steps + 1 <= n_frames,
        f"a window of {steps} steps needs {steps + 1} frames, the dataset has "
        f"{n_frames} per robot",
    )
    stride = steps + 1 if stride is None else stride
    require(stride >= 1, f"window stride must be >= 1, got {stride}")
    starts = np.arange(0, n_frames - steps, stride, dtype=np.int64)
    robots = np.arange(n_robots, dtype=np.int64)
    index = np.stack(np.meshgrid(robots, starts, indexing="ij"), -1).reshape(-1, 2)
    if max_windows is not None and len(index) > max_windows:
        keep = np.random.default_rng(seed).choice(len(index), max_windows, False)
        index = index[np.sort(keep)]
    return index


def gather_windows(motion: dict, index: np.ndarray, steps: int) -> dict:
    """:data:`MOTION_FIELDS` of windows ``index [N, 2]`` of :func:`read_motion`'s
    arrays: ``[N, steps + 1, ...]``."""
    frames = index[:, 1:2] + np.arange(steps + 1)[None, :]  # [N, L+1]
    robots = index[:, 0:1]
    return {name: motion[name][robots, frames] for name in MOTION_FIELDS}
