"""Importing the simulator prints nothing: MJX's notice about its optional Warp backend
("Failed to import warp") stays off stdout, and the shard reader loads no MuJoCo."""

import subprocess
import sys

SIMULATOR = (
    "mpjax.sim",
    "mpjax.sim.bodies",
    "mpjax.sim.camera",
    "mpjax.sim.cli",
    "mpjax.sim.generate",
    "mpjax.sim.navigation",
    "mpjax.sim.online",
    "mpjax.sim.quadruped",
    "mpjax.sim.render_gl",
    "mpjax.sim.scenes",
    "mpjax.sim.world",
)


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )


def test_importing_the_simulator_prints_nothing():
    done = _run(f"import {', '.join(SIMULATOR)}")
    assert done.returncode == 0, done.stderr
    assert done.stdout == "", done.stdout
    assert done.stderr == "", done.stderr


def test_the_shard_reader_loads_no_mujoco():
    done = _run("import sys, mpjax.sim.dataset; print('mujoco' in sys.modules)")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
