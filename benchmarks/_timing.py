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
