"""A PI pretraining walk matched to the motion of robot datasets
(``mpjax pi train --match-motion DATASET ...``).

Every robot stream of the datasets is turned into the displacements the PC constraint
feeds a PI (:func:`mpjax.motion.displacement.ego_displacements`, whole trajectories),
its per-step speed and turn rate are pooled (:func:`mpjax.motion.match.step_kinematics`)
and the trajectory config's ``dt``, ``speed_scale``, ``turn_mean`` and ``turn_std`` are
set from them (:func:`mpjax.motion.match.matched_trajectory_config`). What was measured
and set is recorded in the run's ``config.json`` as ``motion_match``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from mpjax.errors import require
from mpjax.io import atomic_write_json
from mpjax.motion import match
from mpjax.motion.displacement import ego_displacements
from mpjax.motion.trajectory import TrajectoryConfig
from mpjax.pi.train import read_run_record
from mpjax.sim.dataset import read_motion


@jax.jit
def _stream_kinematics(velocity, time, scale):
    """Kinematics of the constraint's displacements of whole robot streams
    ``velocity [R, S, 3]``, ``time [R, S]``, and the step durations ``[R, S-1]``."""
    displacement = jax.vmap(ego_displacements, in_axes=(0, 0, None))(
        velocity, time, scale
    )
    dt = time[:, 1:] - time[:, :-1]
    return match.step_kinematics(displacement, dt), dt


def dataset_kinematics(
    data_dirs, velocity_scale: float = 1.0
) -> tuple[match.StepKinematics, np.ndarray]:
    """:func:`mpjax.motion.match.step_kinematics` of the displacement streams the
    constraint makes from every robot of ``data_dirs`` (whole trajectories, PI units),
    and their step durations ``dt`` (s)."""
    speeds, turns, valid, dts = [], [], [], []
    for path in data_dirs:
        motion, _ = read_motion(path)
        velocity, time = motion["velocity"], motion["time"]
        require(velocity.shape[1] >= 3, f"dataset {path} has fewer than 3 frames")
        kin, dt = _stream_kinematics(velocity, time, velocity_scale)
        speeds.append(np.asarray(kin.speed).ravel())
        turns.append(np.asarray(kin.turn_rate).ravel())
        valid.append(np.asarray(kin.turn_valid).ravel())
        dts.append(np.asarray(dt).ravel())
    kinematics = match.StepKinematics(
        np.concatenate(speeds), np.concatenate(turns), np.concatenate(valid)
    )
    return kinematics, np.concatenate(dts)


def matched_trajectory(
    base: TrajectoryConfig, data_dirs, velocity_scale: float = 1.0
) -> tuple[TrajectoryConfig, dict]:
    """``base`` matched to the pooled motion of ``data_dirs`` as the constraint feeds
    it (:func:`mpjax.motion.match.matched_trajectory_config`), and the JSON record of
    what was measured and set."""
    require(bool(data_dirs), "no dataset to match the motion of")
    kinematics, dt = dataset_kinematics(data_dirs, velocity_scale)
    stats = match.motion_stats(kinematics, dt)
    matched = match.matched_trajectory_config(stats, base)
    record = {
        "datasets": [str(p) for p in data_dirs],
        "velocity_scale": velocity_scale,
        "measured": dataclasses.asdict(stats),
        "set": {
            k: getattr(matched, k)
            for k in ("dt", "speed_scale", "turn_mean", "turn_std")
        },
    }
    return matched, record


def record_motion_match(run_dir, record: dict) -> None:
    """Add ``motion_match`` (:func:`matched_trajectory`'s record) to the PI run's
    ``config.json``."""
    config = read_run_record(run_dir)
    config["motion_match"] = record
    atomic_write_json(Path(run_dir) / "config.json", config)
