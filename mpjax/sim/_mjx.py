"""MuJoCo's JAX backend (``mujoco.mjx``), imported once for every ``mpjax.sim`` module.

MJX prints ``Failed to import warp: ...`` and ``Failed to import mujoco_warp: ...`` to
stdout when the optional Warp backend is not installed, and offers no option to skip
that import. mpjax uses the JAX implementation only, so those two lines are dropped
while MJX is first imported; any other output passes through unchanged.
"""

from __future__ import annotations

import contextlib
import io
import sys

_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_mjx():
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx
    for line in captured.getvalue().splitlines(keepends=True):
        if not line.startswith(_WARP_LINES):
            sys.stdout.write(line)
    return mjx


mjx = _import_mjx()
