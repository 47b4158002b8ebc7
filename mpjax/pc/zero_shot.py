"""A frozen PI on a dataset's windows exactly as the PC constraint feeds it, and a PI
walk matched to the datasets' motion.

The evaluation lives below the PC layer, where ``mpjax pi eval --data`` and
``mpjax pi train --match-motion`` use it: the windows' displacements in
:mod:`mpjax.motion.displacement`, the datasets' motion streams and their windows in
:mod:`mpjax.sim.dataset`, the zero-shot evaluation in :mod:`mpjax.pi.zero_shot` and the
motion match in :mod:`mpjax.pi.motion_match`. This module gathers them for the PC
studies.
"""

from __future__ import annotations

from mpjax.pi.motion_match import (
    dataset_kinematics,
    matched_trajectory,
    record_motion_match,
)
from mpjax.pi.train import read_run_record
from mpjax.pi.zero_shot import (
    ZeroShotSettings,
    check_layout,
    evaluate,
    evaluate_dataset,
    load_pi,
    summary,
)
from mpjax.sim.dataset import MOTION_FIELDS, gather_windows, read_motion, window_index

__all__ = [
    "MOTION_FIELDS",
    "ZeroShotSettings",
    "check_layout",
    "dataset_kinematics",
    "evaluate",
    "evaluate_dataset",
    "gather_windows",
    "load_pi",
    "matched_trajectory",
    "read_motion",
    "read_run_record",
    "record_motion_match",
    "summary",
    "window_index",
]
