"""Where a PI training step spends its device time: a ``jax.profiler`` trace, summed.

    python benchmarks/profile_pi.py                  # hidden 256, 3600 cells, GPU
    python benchmarks/profile_pi.py --smoke          # tiny CPU check

Traces ``--chunks`` jitted chunks of ``--chunk`` steps (after a warm-up), then reads the
trace file the profiler writes (``*.trace.json.gz``, Chrome trace format) and prints,
per training step: wall time, device-busy time (the union of kernel intervals on the
device's stream lines), kernel count, and the kernels that take the most time. A step
whose busy time is far below its wall time is bound by launch latency, not by the
kernels themselves.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny CPU sizes")
    parser.add_argument("--variant", default="brain")
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--place-cells", type=int, default=3600)
    parser.add_argument("--batch", type=int, default=200)
    parser.add_argument("--unroll", type=int, default=20)
    parser.add_argument("--gradient", default="fused", help="fused or autodiff")
    parser.add_argument("--decoder-dtype", default="float32")
    parser.add_argument("--chunk", type=int, default=20)
    parser.add_argument("--chunks", type=int, default=3)
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--hlo", help="also write the optimised HLO text to this file")
    args = parser.parse_args(argv)
    if args.smoke:
        args.hidden, args.place_cells, args.batch = 32, 144, 32

    import jax

    from mpjax.motion import TrajectoryConfig
    from mpjax.pi import model, train
    from mpjax.pi.model import PIConfig

    cfg = PIConfig(
        n_hidden=args.hidden,
        n_place=args.place_cells,
        unroll=args.unroll,
        gradient=args.gradient,
        decoder_dtype=args.decoder_dtype,
    )
    traj_cfg = TrajectoryConfig(unroll=args.unroll)
    hparams = model.hparams_for_variant(args.variant, cfg)
    state = train.init_train_state(jax.random.key(0), cfg, hparams)
    chunk = train.make_train_chunk(cfg, traj_cfg, args.batch, args.chunk)
    key = jax.random.key(1)
    if args.hlo:
        hlo = chunk.lower(state, key, hparams).compile().as_text()
        Path(args.hlo).write_text(hlo)
    for _ in range(2):
        state, metrics = chunk(state, key, hparams)
    jax.block_until_ready((state, metrics))
    with tempfile.TemporaryDirectory() as log_dir:
        jax.profiler.start_trace(log_dir)
        start = time.perf_counter()
        for _ in range(args.chunks):
            state, metrics = chunk(state, key, hparams)
        jax.block_until_ready((state, metrics))
        wall = time.perf_counter() - start
        jax.profiler.stop_trace()
        trace = read_trace(Path(log_dir))
    n_steps = args.chunks * args.chunk
    print(
        f"{jax.devices()[0].device_kind}: {args.variant}, hidden {args.hidden}, "
        f"{args.place_cells} cells, batch {args.batch}, unroll {args.unroll}, "
        f"{args.gradient} gradient, decoder {args.decoder_dtype}; "
        f"wall {1e6 * wall / n_steps:.1f} us / step (under the profiler)"
    )
    print(summarise(trace, n_steps, args.top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
