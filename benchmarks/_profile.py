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
import re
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


_INSTRUCTION = re.compile(
    r"^\s*(?P<root>ROOT )?%(?P<name>[\w.\-]+) = (?P<shape>.+?) (?P<op>[\w\-]+)\("
    r"(?P<rest>.*)$"
)


def _hlo_name(kernel: str) -> str:
    """GPU kernel name -> HLO instruction name (``loop_add_fusion_9`` ->
    ``loop_add_fusion.9``; names without a numeric suffix are unchanged)."""
    return re.sub(r"_(\d+)$", r".\1", kernel)


def ranked_kernels(summary: str) -> list:
    """Kernel names of :func:`summarise`'s table, slowest first."""
    rows = [line.split("|") for line in summary.splitlines() if line.startswith("| ")]
    return [cells[1].strip() for cells in rows if cells[1].strip() not in ("op",)]


def annotate_kernels(hlo_text: str, kernels) -> str:
    """What each profiled kernel is, read from the optimised HLO text.

    For each kernel name that is an HLO instruction: its output shape, fusion kind,
    the op histogram of the computation it calls and the JAX ``op_name`` of the
    computation's root (which names the jaxpr op and function it came from).
    Returns a markdown table; kernels that are not HLO instructions (library
    kernels such as cuBLAS gemms) are left out.
    """
    instructions, computations, current = {}, {}, None
    for line in hlo_text.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            current = line.split(" ", 1)[0].lstrip("%")
            computations[current] = []
            continue
        match = _INSTRUCTION.match(line)
        if not match:
            continue
        instructions[match["name"]] = match
        if current is not None:
            computations[current].append(match)
    rows = [
        "| kernel | output | kind | ops inside | root's op_name |",
        "|---|---|---|---|---|",
    ]
    for kernel in kernels:
        match = instructions.get(_hlo_name(kernel)) or instructions.get(kernel)
        if match is None:
            continue
        rest = match["rest"]
        kind = re.search(r"kind=(\w+)", rest)
        called = re.search(r"calls=%([\w.\-]+)", rest)
        body = computations.get(called[1], []) if called else []
        ops = collections.Counter(m["op"] for m in body if m["op"] != "parameter")
        histogram = ", ".join(f"{op} {n}" for op, n in ops.most_common(8))
        root = next((m for m in body if m["root"]), None)
        source = root if root is not None else match
        op_name = re.search(r'op_name="([^"]+)"', source.string)
        kind = kind[1] if kind else match["op"]
        op_name = op_name[1][-110:] if op_name else ""
        rows.append(
            f"| {kernel[:40]} | {match['shape'][:60]} | {kind} | {histogram[:120]} "
            f"| {op_name} |"
        )
    return "\n".join(rows)
