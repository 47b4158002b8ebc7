"""`benchmarks/gpu_pending.sh` keeps the options its first step measured faster:
the picker on logs in `benchmarks/pi_sweep.py`'s format."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _picker():
    spec = importlib.util.spec_from_file_location(
        "_pick_options", ROOT / "benchmarks" / "_pick_options.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _log(rows):
    """A `pi_sweep.py --sizes 64` log: one header + table row per (time-major,
    loss reduction header text, config-steps/s)."""
    parts = []
    for major, loss, rate in rows:
        parts.append(
            f"device: NVIDIA H100 80GB HBM3 (gpu), jax 0.11.2; hidden 256, cells 3600, "
            f"batch 200, chunk 50 steps, decoder bfloat16, unroll 20, recurrence auto, "
            f"loss reduction {loss}, loss kernel xla, loss fence True, "
            f"time-major {major}; float32 matmul peak measured 400.0 TFLOP/s\n\n"
            "| configs | mode | compile (s) | chunk (s, median) | config-steps/s |\n"
            "| --- | --- | --- | --- | --- |\n"
            f"| 64 | vmapped sweep | 20.5 | 0.6211 | {rate:,} | n/a | 1 | 1% |\n"
        )
    return "\n".join(parts)


def test_the_faster_options_are_kept_and_the_slower_dropped():
    pick = _picker().pick
    default = "auto (window here)"
    both = _log(
        [
            (False, default, 5152),
            (True, default, 5400),
            (False, "window-two-pass", 5300),
        ]
    )
    assert pick(both) == "--time-major --loss-reduction window-two-pass"
    neither = _log(
        [
            (False, default, 5152),
            (True, default, 5100),
            (False, "window-two-pass", 4900),
        ]
    )
    assert pick(neither) == ""
    layout_only = _log([(False, default, 5152), (True, default, 5153)])
    assert pick(layout_only) == "--time-major"
    # no baseline (its sweep failed or timed out): nothing is changed
    assert pick(_log([(True, default, 9999)])) == ""
    assert pick("") == ""


def test_rates_are_read_per_sweep():
    rates = _picker().sweep_rates(
        _log([(False, "auto (separate here)", 2561), (True, "window-two-pass", 12)])
    )
    assert rates == {(False, "auto"): 2561.0, (True, "window-two-pass"): 12.0}
