"""Which PI options `gpu_pending.sh` keeps after its `sweep_options` step.

    python3 benchmarks/_pick_options.py OUT_DIR/sweep_options.md

reads the log of the 64-config sweeps that step runs (batch-major with the default
loss, time-major with it, batch-major "window-two-pass"; `benchmarks/pi_sweep.py`'s
output, one "device: ..." header per sweep) and prints the flags that beat the
batch-major default, e.g. ``--time-major --loss-reduction window-two-pass``, or
nothing (no log, no baseline, no faster option).
"""

from __future__ import annotations

import re
import sys

TWO_PASS = "window-two-pass"
_ROW = re.compile(r"^\| \d+ \| vmapped sweep \| [\d.]+ \| [\d.]+ \| ([\d,]+) \|", re.M)


def sweep_rates(text: str) -> dict[tuple[bool, str], float]:
    """``{(time_major, loss_reduction): config-steps/s}`` of each sweep in the log
    (the reduction as the header names it: "auto", "window-two-pass", ...)."""
    rates = {}
    for part in text.split("device: ")[1:]:
        major = re.search(r"time-major (True|False)", part)
        loss = re.search(r"loss reduction ([\w-]+)", part)
        row = _ROW.search(part)
        if major and loss and row:
            key = (major.group(1) == "True", loss.group(1))
            rates[key] = float(row.group(1).replace(",", ""))
    return rates


def pick(text: str) -> str:
    """The flags (space-separated) of the options faster than the batch-major sweep
    with the default loss: ``--time-major`` and/or ``--loss-reduction
    window-two-pass``."""
    rates = sweep_rates(text)
    base = [r for (major, loss), r in rates.items() if not major and loss != TWO_PASS]
    if not base:
        return ""
    flags = []
    if max((r for (major, _), r in rates.items() if major), default=0.0) > base[0]:
        flags.append("--time-major")
    if rates.get((False, TWO_PASS), 0.0) > base[0]:
        flags.append(f"--loss-reduction {TWO_PASS}")
    return " ".join(flags)


if __name__ == "__main__":
    try:
        log = open(sys.argv[1]).read()
    except (IndexError, OSError):
        log = ""
    print(pick(log))
