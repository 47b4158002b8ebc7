"""Timing shared by the benchmark scripts.

Imported as ``benchmarks._timing``: the scripts run as ``python -m benchmarks.NAME``
from the repository root.
"""

import statistics
import time


def median_time(fn, repeats: int) -> float:
    """Median wall time (s) of ``repeats`` calls of ``fn``.

    ``fn`` must block on its result (``block_until_ready``) for the time to count.
    """
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def compile_timed(jitted, *args):
    """``(compiled, seconds)``: ``jitted.lower(*args).compile()`` and its wall time."""
    start = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - start


def compiled_memory_mib(compiled) -> float | None:
    """Temp + argument bytes (MiB) of a compiled JAX program, from XLA's memory
    analysis; ``None`` where the backend reports none."""
    try:
        stats = compiled.memory_analysis()
        return (stats.temp_size_in_bytes + stats.argument_size_in_bytes) / 2**20
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def device_line() -> str:
    """``"NVIDIA H100 80GB HBM3 (gpu), jax 0.11.2, 2026-12-19"``: the first device,
    the JAX version and today's UTC date."""
    import jax

    device = jax.devices()[0]
    date = time.strftime("%Y-%m-%d", time.gmtime())
    return f"{device.device_kind} ({device.platform}), jax {jax.__version__}, {date}"
