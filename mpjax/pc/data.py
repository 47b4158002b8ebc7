"""Window loader for predictive-coding training: fixed-length windows of every robot's
trajectory, shuffled per epoch from a seed, read from memory-mapped shards and
prefetched on a background thread.

Dataset layout (``mpjax data generate``): ``DATA_DIR/meta.json`` plus shard folders,
each holding ``frames.npy`` uint8 ``[R, T_chunk, H, W, 3]``, ``velocity.npy`` float32
``[R, T_chunk, 3]`` (body-frame forward m/s, lateral m/s, yaw rate rad/s),
``position.npy`` float32 ``[R, T_chunk, 2]`` (world m), ``heading.npy`` ``[R, T_chunk]``
(rad) and ``time.npy`` ``[R, T_chunk]`` (s). Shards are consecutive chunks in time of
the same ``R`` robots; a window may straddle two shards.

Held-out trajectories are whole robots (the last ``ceil(val_fraction R)`` robots);
with a single robot (EDEN) the last ``val_fraction`` of its trajectory is held out
instead.

Batches are a deterministic function of ``(seed, epoch, batch index)``, so a resumed run
sees exactly the batches the uninterrupted run would have seen.
"""

from __future__ import annotations

import json
import math
import queue
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mpjax.errors import UserError, require

FIELDS = ("frames", "velocity", "position", "heading", "time")


class Trajectories:
    """Per-robot access to a dataset directory's memory-mapped shards.

    Attributes:
        n_robots: ``R``.
        n_steps: total frames per robot over all shards.
        resolution: ``(H, W)``.
        meta: the parsed ``meta.json``.
    """

    def __init__(self, path: str | Path):
        path = Path(path)
        require(path.is_dir(), f"dataset directory not found: {path}")
        meta_path = path / "meta.json"
        require(meta_path.is_file(), f"not a dataset directory (no meta.json): {path}")
        try:
            self.meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise UserError(f"corrupt {meta_path}: {err}") from None
        shard_dirs = self._shard_dirs(path)
        require(bool(shard_dirs), f"dataset {path} has no shards")
        self.path = path
        self.shards: list[dict[str, np.ndarray]] = []
        for shard in shard_dirs:
            arrays = {}
            for name in FIELDS:
                file = shard / f"{name}.npy"
                require(file.is_file(), f"dataset shard is missing {file}")
                try:
                    arrays[name] = np.load(file, mmap_mode="r", allow_pickle=False)
                except (ValueError, OSError, EOFError) as err:
                    raise UserError(f"corrupt dataset file {file}: {err}") from None
            self._check_shard(shard, arrays)
            self.shards.append(arrays)
        self.n_robots = int(self.shards[0]["frames"].shape[0])
        for shard, arrays in zip(shard_dirs, self.shards, strict=True):
            require(
                arrays["frames"].shape[0] == self.n_robots
                and arrays["frames"].shape[2:] == self.shards[0]["frames"].shape[2:],
                f"shard {shard} does not match the first shard's robots/resolution",
            )
        lengths = [int(a["frames"].shape[1]) for a in self.shards]
        self.starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self.n_steps = int(self.starts[-1])
        self.resolution = tuple(int(s) for s in self.shards[0]["frames"].shape[2:4])

    def _shard_dirs(self, path: Path) -> list[Path]:
        listed = self.meta.get("shards") if isinstance(self.meta, dict) else None
        if isinstance(listed, list) and listed:
            dirs = []
            for entry in listed:
                name = (
                    entry.get("name", entry.get("path"))
                    if isinstance(entry, dict)
                    else entry
                )
                dirs.append(path / str(name))
            return dirs
        return sorted(
            p for p in path.iterdir() if p.is_dir() and (p / "frames.npy").exists()
        )

    @staticmethod
    def _check_shard(shard: Path, arrays: dict[str, np.ndarray]) -> None:
        frames = arrays["frames"]
        require(
            frames.ndim == 5 and frames.shape[-1] == 3 and frames.dtype == np.uint8,
            f"{shard}/frames.npy must be uint8 [R, T, H, W, 3], got "
            f"{frames.dtype} {frames.shape}",
        )
        r, t = frames.shape[:2]
        want = {
            "velocity": (r, t, 3),
            "position": (r, t, 2),
            "heading": (r, t),
            "time": (r, t),
        }
        for name, shape in want.items():
            require(
                tuple(arrays[name].shape) == shape,
                f"{shard}/{name}.npy has shape {arrays[name].shape}, expected {shape}",
            )

    def read(self, robot: int, start: int, length: int) -> dict[str, np.ndarray]:
        """Frames ``start .. start+length-1`` of ``robot`` (copies, host numpy)."""
        out = {name: [] for name in FIELDS}
        stop = start + length
        first = int(np.searchsorted(self.starts, start, side="right") - 1)
        for s in range(first, len(self.shards)):
            lo, hi = self.starts[s], self.starts[s + 1]
            if lo >= stop:
                break
            a, b = max(start, lo) - lo, min(stop, hi) - lo
            for name in FIELDS:
                out[name].append(np.asarray(self.shards[s][name][robot, a:b]))
        return {
            name: (parts[0] if len(parts) == 1 else np.concatenate(parts))
            for name, parts in out.items()
        }


class Windows(NamedTuple):
    """Window index: ``robot [N]`` and ``start [N]`` (frame offsets), int64."""

    robot: np.ndarray
    start: np.ndarray


def split_windows(
    traj: Trajectories,
    length: int,
    split: str,
    val_fraction: float = 0.1,
    stride: int | None = None,
) -> Windows:
    """Windows of ``length`` frames of the ``"train"`` or ``"val"`` trajectories.

    Args:
        traj: the dataset.
        length: frames per window ``T``.
        split: ``"train"``, ``"val"`` or ``"all"``.
        val_fraction: fraction of robots (or of the single robot's frames) held out.
        stride: frames between window starts (default ``length``: non-overlapping).
    """
    require(split in ("train", "val", "all"), f"unknown split {split!r}")
    require(length >= 2, f"window length must be >= 2, got {length}")
    require(
        0.0 <= val_fraction < 1.0, f"val_fraction must be in [0, 1), got {val_fraction}"
    )
    stride = length if stride is None else stride
    require(stride >= 1, f"window stride must be >= 1, got {stride}")
    robots = np.arange(traj.n_robots)
    lo, hi = 0, traj.n_steps
    if split != "all" and traj.n_robots >= 2:
        n_val = (
            max(1, math.ceil(val_fraction * traj.n_robots)) if val_fraction > 0 else 0
        )
        n_val = min(n_val, traj.n_robots - 1)
        robots = (
            robots[traj.n_robots - n_val :]
            if split == "val"
            else robots[: traj.n_robots - n_val]
        )
    elif split != "all":
        cut = int(round((1.0 - val_fraction) * traj.n_steps))
        lo, hi = (cut, traj.n_steps) if split == "val" else (0, cut)
    starts = np.arange(lo, hi - length + 1, stride, dtype=np.int64)
    robot = np.repeat(robots.astype(np.int64), starts.size)
    start = np.tile(starts, robots.size)
    return Windows(robot, start)


def read_batch(
    traj: Trajectories, windows: Windows, idx: np.ndarray, length: int
) -> dict:
    """Stack windows ``idx`` into a batch of host arrays ``[B, T, ...]``."""
    items = [
        traj.read(int(windows.robot[i]), int(windows.start[i]), length) for i in idx
    ]
    batch = {name: np.stack([it[name] for it in items]) for name in FIELDS}
    batch["velocity"] = batch["velocity"].astype(np.float32)
    batch["position"] = batch["position"].astype(np.float32)
    batch["heading"] = batch["heading"].astype(np.float32)
    batch["time"] = batch["time"].astype(np.float32)
    return batch


class Loader:
    """Shuffled, prefetched batches of windows (host numpy dicts).

    Args:
        traj: the dataset.
        windows: which windows to draw (see :func:`split_windows`).
        length: frames per window.
        batch_size: windows per batch; the last partial batch of an epoch is dropped.
        seed: shuffling seed (epoch ``e`` uses ``np.random.default_rng((seed, e))``).
        shuffle: False for evaluation (windows in index order, last batch kept).
        prefetch: batches read ahead on a background thread.
    """

    def __init__(
        self,
        traj: Trajectories,
        windows: Windows,
        length: int,
        batch_size: int,
        seed: int = 0,
        shuffle: bool = True,
        prefetch: int = 4,
    ):
        require(batch_size >= 1, f"batch size must be >= 1, got {batch_size}")
        self.traj, self.windows, self.length = traj, windows, length
        self.batch_size, self.seed, self.shuffle = batch_size, seed, shuffle
        self.prefetch = max(1, prefetch)
        self.transform = None  # optional callable applied to each batch on the thread
        n = windows.robot.size
        require(
            n >= (batch_size if shuffle else 1),
            f"only {n} windows of {length} frames, fewer than batch size {batch_size}",
        )

    @property
    def batches_per_epoch(self) -> int:
        n = self.windows.robot.size
        return n // self.batch_size if self.shuffle else math.ceil(n / self.batch_size)

    def order(self, epoch: int) -> np.ndarray:
        n = self.windows.robot.size
        if not self.shuffle:
            return np.arange(n)
        return np.random.default_rng((self.seed, epoch)).permutation(n)

    def epoch(self, epoch: int, start_batch: int = 0) -> Iterator[dict]:
        """Batches ``start_batch..`` of ``epoch``, read ahead on a thread."""
        order = self.order(epoch)
        slices = [
            order[b * self.batch_size : (b + 1) * self.batch_size]
            for b in range(start_batch, self.batches_per_epoch)
        ]
        q: queue.Queue = queue.Queue(maxsize=self.prefetch)
        stop = threading.Event()
        done = object()

        def work():
            try:
                for idx in slices:
                    if stop.is_set():
                        return
                    batch = read_batch(self.traj, self.windows, idx, self.length)
                    if self.transform is not None:
                        batch = self.transform(batch)
                    q.put(batch)
                q.put(done)
            except BaseException as err:  # surfaced in the consumer
                q.put(err)

        thread = threading.Thread(target=work, daemon=True)
        thread.start()
        try:
            while True:
                item = q.get()
                if item is done:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            stop.set()
            while thread.is_alive():
                try:
                    q.get_nowait()
                except queue.Empty:
                    thread.join(timeout=0.05)
