"""Simulated rodent trajectories and centre-surround place-cell codes (paper Methods,
"Pretraining configuration of the PI module")."""

from mpjax.motion.place_cells import (
    PlaceCellConfig,
    decode,
    decoding_floor,
    encode,
    place_cell_centres,
    validate_place_cell_config,
)
from mpjax.motion.trajectory import (
    Trajectory,
    TrajectoryConfig,
    sample_trajectories,
    sample_trajectory,
    trajectory_step,
    validate_trajectory_config,
    wall_turn,
)

__all__ = [
    "PlaceCellConfig",
    "Trajectory",
    "TrajectoryConfig",
    "decode",
    "decoding_floor",
    "encode",
    "place_cell_centres",
    "sample_trajectories",
    "sample_trajectory",
    "trajectory_step",
    "validate_place_cell_config",
    "validate_trajectory_config",
    "wall_turn",
]
