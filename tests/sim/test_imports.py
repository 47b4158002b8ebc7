"""Importing the simulator prints nothing: MJX's notice about its optional Warp backend
("Failed to import warp") stays off stdout, the shard reader loads no MuJoCo, and the
simulator imports nothing from the stages after it (metrics, PC, PI, the command
line)."""

import ast
import subprocess
import sys
from pathlib import Path

import mpjax.sim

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


def test_the_simulator_imports_no_later_stage():
    later = ("mpjax.metrics", "mpjax.pc", "mpjax.pi", "mpjax.cli")
    root = Path(mpjax.sim.__file__).parent
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                assert not name.startswith(later), f"{path.name} imports {name}"
