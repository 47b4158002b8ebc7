"""Tiny synthetic datasets in the exact ``mpjax data generate`` layout.

A robot drives smooth random curves (forward 0.3 m/s, smooth yaw rate) in a 1 m box;
its 16 x 16 frame is a panorama of coloured stripes seen at its heading, brightened by
its x position and tinted by its y position, so both the next frame and the position are
predictable from the past. Positions integrate the velocities with the same midpoint
rule as ``mpjax.pc.constraint.ego_displacements``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pc_synthetic import render, synthetic_trajectories


def write_dataset(
    path: Path,
    robots: int = 4,
    steps: int = 40,
    shards: int = 2,
    size: int = 16,
    seed: int = 0,
) -> Path:
    """A synthetic dataset written with mpjax.sim.dataset's shard writer."""
    from mpjax.sim import dataset

    velocity, position, heading, time = synthetic_trajectories(robots, steps, seed)
    frames = render(position, heading, size)
    path.mkdir(parents=True, exist_ok=True)
    bounds = np.linspace(0, steps, shards + 1).astype(int)
    entries = []
    for s in range(shards):
        a, b = int(bounds[s]), int(bounds[s + 1])
        arrays = {
            "frames": frames,
            "velocity": velocity,
            "position": position,
            "heading": heading,
            "time": time,
        }
        arrays = {k: np.ascontiguousarray(v[:, a:b]) for k, v in arrays.items()}
        dataset.write_shard(path, s, arrays)
        entries.append({"name": dataset.shard_name(s), "start": a, "stop": b})
    meta = {
        "format": "mpjax-sim-dataset",
        "format_version": dataset.FORMAT_VERSION,
        "scene": {"name": "synthetic (tests/pc/conftest.py)"},
        "config": {"robots": robots, "resolution": size, "steps": steps, "fps": 10.0},
        "fps": 10.0,
        "resolution": [size, size],
        "robots": robots,
        "steps": steps,
        "fields": list(dataset.FIELDS),
        "units": dataset.UNITS,
        "shards": entries,
        "complete": True,
    }
    (path / "meta.json").write_text(json.dumps(meta))
    return path


@pytest.fixture(scope="package")
def tiny_dataset(tmp_path_factory) -> Path:
    return write_dataset(
        tmp_path_factory.mktemp("pcdata") / "data", robots=6, steps=60, shards=2
    )


@pytest.fixture(scope="package")
def tiny_dataset_other(tmp_path_factory) -> Path:
    """The sizes of ``tiny_dataset`` with other trajectories (seed 1)."""
    return write_dataset(
        tmp_path_factory.mktemp("pcdata") / "data", robots=6, steps=60, shards=2, seed=1
    )
