"""Device-time breakdown of a jitted function from a ``jax.profiler`` trace.

Importable as ``_profile`` (a script's own folder is on ``sys.path``). The profiler
writes a Chrome-format ``*.trace.json.gz``; this sums the kernel events on the device
stream lines: device-busy time (the union of kernel intervals), kernel count and the
kernels that take the most time, per step. A step whose busy time is far below its
wall time is bound by launch latency, not by its kernels.
"""

import collections
import gzip
import json
import tempfile
import time
from pathlib import Path


def profile_steps(run, calls: int, steps_per_call: int, top: int = 15):
    """Trace ``calls`` calls of ``run()`` (after two warm-up calls).

    ``run`` must return its outputs (they are blocked on). Returns ``(summary
    markdown, wall seconds per step under the profiler)``.
    """
    import jax

    for _ in range(2):
        jax.block_until_ready(run())
    with tempfile.TemporaryDirectory() as log_dir:
        jax.profiler.start_trace(log_dir)
        start = time.perf_counter()
        for _ in range(calls):
            out = run()
        jax.block_until_ready(out)
        wall = time.perf_counter() - start
        jax.profiler.stop_trace()
        trace = read_trace(Path(log_dir))
    n_steps = calls * steps_per_call
    return summarise(trace, n_steps, top), wall / n_steps


def read_trace(log_dir: Path) -> dict:
    (path,) = sorted(log_dir.rglob("*.trace.json.gz"))[-1:]
    with gzip.open(path, "rb") as handle:
        return json.load(handle)


def device_lines(trace: dict):
    """``{(pid, tid): thread name}`` of the device stream lines (kernels, copies)."""
    processes, threads = {}, {}
    for event in trace["traceEvents"]:
        if event.get("ph") != "M":
            continue
        if event.get("name") == "process_name":
            processes[event["pid"]] = event["args"]["name"]
        elif event.get("name") == "thread_name":
            threads[(event["pid"], event["tid"])] = event["args"]["name"]
    lines = {}
    for (pid, tid), name in threads.items():
        process = processes.get(pid, "")
        if "/device:GPU" in process and "stream" in name.lower():
            lines[(pid, tid)] = f"{process} {name}"
    return lines, processes, threads


def busy_time(intervals) -> float:
    """Length of the union of ``(start, end)`` intervals."""
    total, end_so_far = 0.0, -float("inf")
    for start, end in sorted(intervals):
        if start > end_so_far:
            total += end - start
            end_so_far = end
        elif end > end_so_far:
            total += end - end_so_far
            end_so_far = end
    return total


def summarise(trace: dict, n_steps: int, top: int = 15) -> str:
    lines, processes, threads = device_lines(trace)
    out = []
    if not lines:
        names = sorted(f"{processes.get(p, p)}: {t}" for (p, _), t in threads.items())
        return "no device stream lines in the trace; threads: " + "; ".join(names)
    per_name = collections.defaultdict(lambda: [0.0, 0])
    intervals, count = [], 0
    for event in trace["traceEvents"]:
        if event.get("ph") != "X" or (event.get("pid"), event.get("tid")) not in lines:
            continue
        start, dur = float(event["ts"]), float(event.get("dur", 0.0))
        intervals.append((start, start + dur))
        per_name[event["name"]][0] += dur
        per_name[event["name"]][1] += 1
        count += 1
    span = max(e for _, e in intervals) - min(s for s, _ in intervals)
    busy = busy_time(intervals)
    out.append(f"device lines: {sorted(set(lines.values()))}")
    out.append(
        f"per step: device span {span / n_steps:.1f} us, busy {busy / n_steps:.1f} us "
        f"({100 * busy / span:.0f} % of span), {count / n_steps:.1f} device ops"
    )
    out.append("| op | us / step | calls / step |")
    out.append("|---|---:|---:|")
    ranked = sorted(per_name.items(), key=lambda item: -item[1][0])
    for name, (dur, calls) in ranked[:top]:
        out.append(f"| {name[:90]} | {dur / n_steps:.1f} | {calls / n_steps:.1f} |")
    return "\n".join(out)
