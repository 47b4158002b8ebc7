"""Timing shared by the benchmark scripts.

Importable as ``_timing``: a script's own folder is on ``sys.path`` when it runs as
``python benchmarks/NAME.py``.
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


def compiled_memory_mib(compiled) -> float | None:
    """Temp + argument bytes (MiB) of a compiled JAX program, from XLA's memory
    analysis; ``None`` where the backend reports none."""
    try:
        stats = compiled.memory_analysis()
        return (stats.temp_size_in_bytes + stats.argument_size_in_bytes) / 2**20
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None
