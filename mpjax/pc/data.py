"""Window loader for predictive-coding training: fixed-length windows of every robot's
trajectory, shuffled per epoch from a seed, read from the dataset's memory-mapped shards
(:mod:`mpjax.sim.dataset`) and prefetched on a background thread.

Dataset layout (``mpjax data generate``): ``DATA_DIR/meta.json`` plus shard folders of
``frames`` uint8 ``[R, T_chunk, H, W, 3]``, ``velocity`` ``[R, T_chunk, 3]`` (body-frame
forward m/s, lateral m/s, yaw rate rad/s), ``position`` ``[R, T_chunk, 2]`` (world m),
``heading`` ``[R, T_chunk]`` (rad) and ``time`` ``[R, T_chunk]`` (s). Shards are
consecutive chunks in time of the same ``R`` robots; a window may straddle two shards.

Held-out trajectories are whole robots (the dataset's ``split_robots``: the last
``ceil(val_fraction R)`` robots; with a single robot, EDEN, the trailing
``val_fraction`` of its trajectory).

Batches are a deterministic function of ``(seed, epoch, batch index)``, so a resumed run
sees exactly the batches the uninterrupted run would have seen.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from jax import lax

from mpjax.errors import require
from mpjax.sim.dataset import open_dataset

FIELDS = ("frames", "velocity", "position", "heading", "time")


def open_trajectories(path: str | Path):
    """Open a dataset directory: :func:`mpjax.sim.dataset.open_dataset` (memory-mapped
    shards; ``n_robots``, ``n_steps``, ``resolution``, ``meta`` and
    ``read(robot, start, length)``). Missing or corrupt files are a
    :class:`~mpjax.errors.UserError` naming the file."""
    return open_dataset(path)


class Windows(NamedTuple):
    """Window index: ``robot [N]`` and ``start [N]`` (frame offsets), int64."""

    robot: np.ndarray
    start: np.ndarray


def split_windows(
    traj,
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
    robots, lo, hi = traj.split_robots(split, val_fraction)
    robots = np.asarray(robots)
    starts = np.arange(lo, hi - length + 1, stride, dtype=np.int64)
    robot = np.repeat(robots.astype(np.int64), starts.size)
    start = np.tile(starts, robots.size)
    return Windows(robot, start)


def read_batch(traj, windows: Windows, idx: np.ndarray, length: int) -> dict:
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


def device_trajectories(traj) -> dict:
    """Every robot's whole trajectory on the default device, as :func:`read_batch`
    types it: ``frames`` uint8 ``[R, N, H, W, 3]``, ``velocity [R, N, 3]``, ``position
    [R, N, 2]``, ``heading [R, N]``, ``time [R, N]`` (float32); read for
    :func:`gather_windows`."""
    robots = np.arange(traj.n_robots)
    full = read_batch(
        traj, Windows(robots, np.zeros_like(robots)), robots, traj.n_steps
    )
    return jax.device_put(full)


def gather_windows(data: dict, robot: jax.Array, start: jax.Array, length: int):
    """The batch of windows ``(robot [B], start [B])`` of ``length`` frames from
    :func:`device_trajectories` arrays, inside a jitted program: what
    :func:`read_batch` reads from the host."""

    def one(r, s):
        return {
            k: lax.dynamic_slice_in_dim(v[r], s, length, axis=0)
            for k, v in data.items()
        }

    return jax.vmap(one)(robot, start)


def window_indices(windows: Windows, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(robot, start)`` int32 of windows ``idx``: a batch for
    :func:`gather_windows`."""
    return (
        windows.robot[idx].astype(np.int32),
        windows.start[idx].astype(np.int32),
    )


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
        traj,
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

    def slices(self, epoch: int, start_batch: int = 0) -> list[np.ndarray]:
        """The window indices of batches ``start_batch..`` of ``epoch``."""
        order = self.order(epoch)
        return [
            order[b * self.batch_size : (b + 1) * self.batch_size]
            for b in range(start_batch, self.batches_per_epoch)
        ]

    def epoch(self, epoch: int, start_batch: int = 0) -> Iterator[dict]:
        """Batches ``start_batch..`` of ``epoch``, read ahead on a thread."""
        slices = self.slices(epoch, start_batch)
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
