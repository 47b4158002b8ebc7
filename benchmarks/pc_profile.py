"""Profile: where the device time of one PC training step goes.

Runs the jitted PC train step that ``benchmarks/pc_train.py`` times (the same config
and flags, paper size by default) under ``jax.profiler.trace`` into a temporary
folder, reads the trace (``plugins/profile/*/*.trace.json.gz``) and prints markdown
tables:

- device time per step by category: convolution forward / backward, transposed-conv
  forward / backward, BatchNorm and other reductions, matmuls (attention, dense),
  transposes / copies, elementwise fusions, the optimizer (ops outside the
  differentiated loss), and the gaps (step wall time minus the time some kernel runs);
- the top kernels by total time, with their XLA op and JAX op name;
- XLA's cost-analysis FLOPs and bytes of the compiled step and the achieved TFLOP/s
  and GB/s at the untraced step time.

A kernel's category comes from its XLA op (the trace event's ``hlo_op``, looked up in
the compiled HLO: opcodes of the fused computation, custom-call target, JAX op name;
``mpjax.nn`` runs its layers under named scopes ``conv2d``, ``conv_transpose2d``,
``batch_norm``, ``layer_norm``, and autodiff's backward ops are named
``transpose(jvp(...))``), else from the event's ``long_name``; a second column
categorises by the kernel's name alone. On a GPU the kernels are the events of the
device's stream lines; on a CPU the XLA thunks of the host (coarse, but the same
tables).

    python -m benchmarks.pc_profile                     # paper size
    python -m benchmarks.pc_profile --out profile.md   # also write the report
    python -m benchmarks.pc_profile --smoke             # seconds on CPU
"""

from __future__ import annotations

import collections
import gzip
import json
import re
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import pc_train
from benchmarks._timing import device_line, median_time

CONV = ("conv forward", "conv backward")
TCONV = ("transposed conv forward", "transposed conv backward")
CATEGORIES = (
    *CONV,
    *TCONV,
    "BatchNorm / reductions",
    "matmul (attention, dense)",
    "transposes / copies",
    "elementwise fusions",
    "optimizer (outside the gradient)",
    "other",
)
MOVE_OPS = {
    "bitcast",
    "broadcast",
    "concatenate",
    "constant",
    "copy",
    "dynamic-slice",
    "dynamic-update-slice",
    "fusion",
    "get-tuple-element",
    "pad",
    "parameter",
    "reshape",
    "reverse",
    "slice",
    "transpose",
    "tuple",
}
# derived timeline lines of a device in the trace (not kernels)
DERIVED_LINES = (
    "XLA Ops",
    "XLA Modules",
    "Steps",
    "Framework",
    "Scope",
    "Source",
    "TensorFlow",
    "TraceMe",
    "Launch",
)
_INSTRUCTION = re.compile(r"^\s+(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_COMPUTATION = re.compile(r"^(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{$")
_OPCODE = re.compile(r"\s([a-z][a-z0-9\-]*)\(")


def parse_args(argv=None):
    def extra(p):
        p.add_argument("--out", metavar="FILE.md", help="also write the report here")
        p.add_argument("--steps", type=int, default=5, help="steps traced")
        p.add_argument("--top", type=int, default=15, help="kernels listed")
        p.add_argument("--trace-dir", help="keep the trace here (default: temporary)")

    args = pc_train.parse_args(
        argv, "python -m benchmarks.pc_profile", __doc__.split("\n\n")[0], extra
    )
    if args.smoke:
        args.steps = min(args.steps, 2)
    return args


def parse_hlo(text: str) -> tuple[str, dict]:
    """``(module name, {instruction: (opcodes, op_names, custom-call target)})`` of
    an HLO module's text, the opcodes and op names of fused computations included."""
    module = re.match(r"HloModule\s+([^\s,]+)", text)
    computations, instructions, current = {}, {}, None
    for line in text.splitlines():
        header = _COMPUTATION.match(line)
        if header and not line.startswith(" "):
            current = computations.setdefault(header.group(1), [])
            continue
        found = _INSTRUCTION.match(line)
        if not found or current is None:
            continue
        name, rest = found.groups()
        opcode = _OPCODE.search(" " + rest)
        op_name = re.search(r'op_name="([^"]*)"', rest)
        target = re.search(r'custom_call_target="([^"]*)"', rest)
        labels = re.search(r"dim_labels=([\w>\-]+)", rest)
        record = {
            "opcode": opcode.group(1) if opcode else "",
            "op_name": op_name.group(1) if op_name else "",
            "target": target.group(1) if target else "",
            "labels": labels.group(1) if labels else "",
            "calls": re.findall(r"calls=%?([\w.\-]+)", rest),
        }
        current.append(record)
        instructions[name] = record

    def gather(record, seen):
        ops, names = {record["opcode"]}, [record["op_name"]]
        targets = [record["target"], record["labels"]]
        for callee in record["calls"]:
            if callee in seen:
                continue
            seen.add(callee)
            for inner in computations.get(callee, []):
                more = gather(inner, seen)
                ops |= more[0]
                names += more[1]
                targets += more[2]
        return ops, names, targets

    table = {}
    for name, record in instructions.items():
        ops, names, targets = gather(record, set())
        table[name] = (ops, [n for n in names if n], " ".join(t for t in targets if t))
    return (module.group(1) if module else ""), table


def categorise(ops: set, op_names: list, target: str) -> str:
    """Category of one XLA kernel from its opcodes, JAX op names and call target (and
    convolution dimension labels).

    A convolution XLA made without a JAX op name is backward when its custom-call
    target says so, or when its dimension labels are not the layers' NHWC x HWIO ->
    NHWC (``b01f_01io->b01f``: a weight gradient's are not).
    """
    text = " ".join(op_names)
    lowered = target.lower()
    if "convolution" in ops or "conv" in lowered:
        pair = TCONV if "conv_transpose2d" in text else CONV
        if text:
            backward = "transpose(jvp(" in text
        else:
            backward = "backward" in lowered or (
                "->" in lowered and "b01f_01io->b01f" not in lowered
            )
        return pair[1] if backward else pair[0]
    if "dot" in ops or any(k in lowered for k in ("gemm", "matmul", "cublas")):
        return "matmul (attention, dense)"
    if text and "jvp(" not in text:
        return "optimizer (outside the gradient)"
    if ops & {"reduce", "reduce-window", "select-and-scatter", "scatter", "sort"}:
        return "BatchNorm / reductions"
    ops = ops - {""}
    if ops and ops <= MOVE_OPS and ops & {"copy", "transpose", "concatenate", "pad"}:
        return "transposes / copies"
    if not ops:
        return "other"
    return "elementwise fusions"


def categorise_name(kernel: str) -> str:
    """Category of a kernel from its name alone (cuDNN / cuBLAS / XLA fusion names)."""
    name = kernel.lower()
    if any(k in name for k in ("dgrad", "wgrad", "bprop")):
        return CONV[1]
    if any(k in name for k in ("fprop", "conv", "implicit_gemm", "cudnn")):
        return CONV[0]
    if any(k in name for k in ("gemm", "cutlass", "cublas", "matmul", "dot")):
        return "matmul (attention, dense)"
    if "reduce" in name or "reduction" in name:
        return "BatchNorm / reductions"
    if any(k in name for k in ("transpose", "copy", "memcpy", "memset", "concat")):
        return "transposes / copies"
    if "fusion" in name or "loop" in name or "wrapped" in name:
        return "elementwise fusions"
    return "other"


def kernel_events(trace: dict, module: str) -> list[dict]:
    """The kernel events of a trace: a device's stream lines where the trace has a
    device (GPU), else the host's XLA thunks (events naming an ``hlo_op``); only
    those of ``module`` where an event names its module."""
    events = trace.get("traceEvents", [])
    processes, threads = {}, {}
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            processes[e.get("pid")] = e.get("args", {}).get("name", "")
        if e.get("ph") == "M" and e.get("name") == "thread_name":
            threads[(e.get("pid"), e.get("tid"))] = e.get("args", {}).get("name", "")
    devices = {pid for pid, name in processes.items() if "/device:" in name}
    kept = []
    for e in events:
        if e.get("ph") != "X" or not e.get("dur"):
            continue
        args = e.get("args", {})
        if args.get("hlo_module") not in (None, module):
            continue
        line = threads.get((e.get("pid"), e.get("tid")), "")
        if devices:
            if e.get("pid") in devices and not any(d in line for d in DERIVED_LINES):
                kept.append(e)
        elif "hlo_op" in args and not e.get("name", "").startswith("end:"):
            kept.append(e)
    return kept


def _op_of_kernel(kernel: str, table: dict) -> str:
    """The XLA op a kernel is named after (``loop_add_fusion_3`` for
    ``loop_add_fusion.3``), or ``""``."""
    if kernel in table:
        return kernel
    head, _, tail = kernel.rpartition("_")
    dotted = f"{head}.{tail}"
    return dotted if tail.isdigit() and dotted in table else ""


def busy_time(events: list[dict]) -> float:
    """Microseconds during which at least one of ``events`` runs."""
    total, end = 0.0, float("-inf")
    for start, stop in sorted((e["ts"], e["ts"] + e["dur"]) for e in events):
        if stop <= end:
            continue
        total += stop - max(start, end)
        end = stop
    return total


def summarise(trace: dict, hlo_text: str, steps: int, step_ms: float, top: int):
    """The report's tables (markdown lines) from a trace of ``steps`` steps."""
    module, table = parse_hlo(hlo_text)
    events = kernel_events(trace, module)
    by_op = collections.defaultdict(float)
    by_name = collections.defaultdict(float)
    counts = collections.Counter()
    kernels = collections.defaultdict(lambda: [0.0, 0, "", ""])
    for e in events:
        args = e.get("args", {})
        name = e.get("name", "")
        op = args.get("hlo_op") or _op_of_kernel(name, table)
        if op in table:
            category = categorise(*table[op])
            op_name = (table[op][1] or [""])[0]
        elif args.get("long_name"):
            long = args["long_name"]
            ops = set(_OPCODE.findall(" " + long))
            found = re.search(r'custom_call_target="([^"]*)"', long)
            category = categorise(ops, [], found.group(1) if found else "")
            op_name = ""
        else:
            category, op_name = categorise_name(name), ""
        ms = e["dur"] / 1e3 / steps
        by_op[category] += ms
        by_name[categorise_name(name)] += ms
        counts[category] += 1
        entry = kernels[(name, op)]
        entry[0] += ms
        entry[1] += 1
        entry[2], entry[3] = category, op_name
    summed = sum(by_op.values())
    busy = busy_time(events) / 1e3 / steps
    lines = [
        "| category | ms/step (XLA op) | % of step | kernels/step | ms/step (kernel "
        "name) |",
        "|---|---|---|---|---|",
    ]
    for category in CATEGORIES:
        if by_op.get(category) or by_name.get(category):
            lines.append(
                f"| {category} | {by_op[category]:.3f} "
                f"| {100 * by_op[category] / step_ms:.1f} "
                f"| {counts[category] / steps:.0f} | {by_name[category]:.3f} |"
            )
    gap = step_ms - busy
    lines += [
        f"| gaps (step wall - device busy) | {gap:.3f} | {100 * gap / step_ms:.1f} "
        "| | |",
        f"| **step wall (untraced)** | {step_ms:.3f} | 100.0 "
        f"| {len(events) / steps:.0f} | |",
        "",
        f"Kernels: {len(events) / steps:.0f} per step, {summed:.3f} ms summed, "
        f"{busy:.3f} ms with some kernel running (streams may overlap).",
        "",
        f"Top {top} kernels by total time:",
        "",
        "| kernel | XLA op | category | calls/step | ms/step | JAX op name |",
        "|---|---|---|---|---|---|",
    ]
    ranked = sorted(kernels.items(), key=lambda kv: -kv[1][0])[:top]
    for (name, op), (ms, calls, category, op_name) in ranked:
        short = name if len(name) <= 60 else name[:57] + "..."
        lines.append(
            f"| `{short}` | `{op}` | {category} | {calls / steps:.0f} | {ms:.3f} "
            f"| `{op_name[-70:]}` |"
        )
    return lines, {"events": len(events), "summed_ms": summed, "busy_ms": busy}


def read_trace(folder: Path) -> dict:
    """The newest ``*.trace.json.gz`` written under ``folder`` by the profiler."""
    found = sorted(folder.glob("plugins/profile/*/*.trace.json.gz"))
    if not found:
        raise SystemExit(
            f"python -m benchmarks.pc_profile: error: no trace under {folder}"
        )
    with gzip.open(max(found, key=lambda p: p.stat().st_mtime), "rt") as f:
        return json.load(f)


def cost(compiled) -> dict:
    """XLA's cost analysis of a compiled program as one dict."""
    try:
        analysis = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend reports it
        return {}
    if isinstance(analysis, (list, tuple)):
        analysis = analysis[0] if analysis else {}
    return dict(analysis or {})


def main(argv=None) -> int:
    import jax

    args = parse_args(argv)
    batch = pc_train.make_batch(args)
    built = pc_train.build_step(args, batch)
    compiled = built["compiled"]
    inputs = (built["batch"], built["source"], built["hparams"])
    carry = {"state": built["state"]}

    def run():
        carry["state"], metrics = compiled(carry["state"], *inputs)
        jax.block_until_ready(metrics["loss"])

    run()
    step_ms = 1e3 * median_time(run, args.repeats)
    with tempfile.TemporaryDirectory(prefix="pc-profile-") as tmp:
        folder = Path(args.trace_dir or tmp)
        start = time.perf_counter()
        with jax.profiler.trace(str(folder)):
            for _ in range(args.steps):
                run()
        traced_ms = 1e3 * (time.perf_counter() - start) / args.steps
        trace = read_trace(folder)
    tables, totals = summarise(trace, compiled.as_text(), args.steps, step_ms, args.top)
    analysis = cost(compiled)
    flops = float(analysis.get("flops", float("nan")))
    moved = float(analysis.get("bytes accessed", float("nan")))
    report = [
        f"# PC train step profile on {device_line()}",
        "",
        f"batch {args.batch} x {args.seq} frames of {args.size}x{args.size}, "
        f"{args.n_place} place cells, {args.dtype}{' (smoke)' if args.smoke else ''}"
        f"; {args.steps} steps traced.",
        "",
        f"Step wall time: {step_ms:.3f} ms untraced (median of {args.repeats}), "
        f"{traced_ms:.3f} ms traced. Compile: {built['compile_s']:.1f} s.",
        "",
        f"XLA cost analysis of the compiled step: {flops / 1e9:.2f} GFLOP, "
        f"{moved / 1e9:.3f} GB accessed; achieved {flops / step_ms / 1e9:.2f} TFLOP/s "
        f"and {moved / step_ms / 1e6:.0f} GB/s at the untraced step time.",
        "",
        *tables,
        "",
    ]
    text = "\n".join(report)
    print(text)
    if totals["events"] == 0:
        print("(no kernel events in the trace: categories are empty)")
    if args.out:
        from mpjax.io import atomic_write_text

        atomic_write_text(args.out, text)
        print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
