"""Pixel units of the PC model's frames.

Two modes (``PCConfig.pixels``):

* ``"standardised"`` (default), the recipe of the reference predictive coder (Gornet &
  Thomson 2024, ``predictive_coding/dataset.py`` and ``trainer.py`` of
  ``jgornet/predictive-coding-recovers-maps``): every frame is standardised per
  channel, ``x = (frame - mean_c) / std_c`` on the 0-255 scale, the image decoder's
  output is linear in those units and ``L_img`` is the MSE there. The reference fixes
  its dataset's statistics as constants; mpjax measures them on the training split of
  each dataset (:func:`dataset_stats`) and records them in the run's config.
* ``"unit"`` (the recipe of runs made before standardisation): ``x = frame / 255`` in
  ``[0, 1]``, a sigmoid output and the MSE in ``[0, 1]`` units. Run directories whose
  config predates the field load in this mode.

``to_unit_scale`` converts model units into ``[0, 1]`` units per channel, so that
next-image errors of both modes can be reported on one scale.
"""

from __future__ import annotations

import numpy as np

from mpjax.errors import require

PIXEL_MODES = ("standardised", "unit")
#: frames read per chunk when measuring a dataset's statistics
_CHUNK = 500


def dataset_stats(traj, val_fraction: float) -> tuple[tuple, tuple]:
    """Per-channel mean and standard deviation (0-255 scale) of every pixel of the
    training split's frames (``traj.split_robots("train", val_fraction)``).

    Returns:
        ``(mean, std)``, each a tuple of 3 floats (population std, float64 sums).
    """
    robots, lo, hi = traj.split_robots("train", val_fraction)
    total = np.zeros(3, np.float64)
    squares = np.zeros(3, np.float64)
    count = 0
    for robot in np.asarray(robots):
        for start in range(lo, hi, _CHUNK):
            length = min(_CHUNK, hi - start)
            frames = traj.read(int(robot), start, length)["frames"]
            flat = frames.reshape(-1, frames.shape[-1]).astype(np.float64)
            total += flat.sum(axis=0)
            squares += np.square(flat).sum(axis=0)
            count += flat.shape[0]
    require(count > 0, "the dataset's training split holds no frames")
    mean = total / count
    std = np.sqrt(np.maximum(squares / count - np.square(mean), 1e-12))
    return tuple(float(m) for m in mean), tuple(float(s) for s in std)


def check(mode: str, mean: tuple, std: tuple) -> None:
    """Raise :class:`~mpjax.errors.UserError` for an unknown mode or bad statistics
    (empty statistics are allowed: training measures them)."""
    require(
        mode in PIXEL_MODES,
        f"pixels must be one of {PIXEL_MODES}, got {mode!r}",
    )
    if mode == "standardised" and (mean or std):
        require(
            len(mean) == 3 and len(std) == 3,
            f"pixel_mean and pixel_std need 3 channels, got {mean!r} and {std!r}",
        )
        require(all(s > 0 for s in std), f"pixel_std must be > 0, got {std!r}")


def offset_scale(mode: str, mean: tuple, std: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``(offset [3], scale [3])`` with ``x = (frame - offset) / scale`` (float32)."""
    if mode == "unit":
        return np.zeros(3, np.float32), np.full(3, 255.0, np.float32)
    require(
        bool(mean) and bool(std),
        "standardised pixels need the dataset's pixel_mean and pixel_std "
        "(mpjax.pc.pixels.dataset_stats; training records them)",
    )
    return np.asarray(mean, np.float32), np.asarray(std, np.float32)
