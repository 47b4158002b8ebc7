"""The PI sweep's program as XLA:GPU compiles it for an H100, without a GPU.

Compiles the 64-configuration sweep chunk of ``pi_sweep.py`` (or any ``--configs``)
for an NVIDIA H100 with a compile-only client (``jax.experimental.topologies``, a
deviceless XLA:GPU target; needs ``pip install "jax[cuda12]"`` matching the installed
jax, no GPU and no driver) and reads the optimised HLO: the kernels of one training
step, the bytes each reads and writes in HBM and the FLOPs of its dots. Per config-step
it prints the kernel count, the HBM traffic and the time that traffic takes at the
H100's 3.35 TB/s, by kind (gemm or other), and the largest kernels, for each
``--options`` set, so options can be compared in the program the GPU would run when
no GPU is at hand.

A model, not a timing: each kernel is charged its operands and outputs once (a slice
of an operand only its slice, an in-place update only the update), as if nothing stayed
in L2; a deviceless compile cannot autotune, so its gemms are Triton defaults, not the
cuBLAS kernels a GPU picks (``--no-triton-gemm`` compiles them as cuBLAS calls), and
kernel launch latency is not modelled.

    python benchmarks/gpu_hlo.py --configs 64 --options "" "leak_grads=true" \
        "time_major=true" "loss_reduction=window-two-pass"
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys

DTYPE_BYTES = {
    "pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2,
    "s32": 4, "u32": 4, "f32": 4, "s64": 8, "u64": 8, "f64": 8, "c64": 8,
    "c128": 16, "f8e4m3fn": 1, "f8e5m2": 1,
}  # fmt: skip
ARRAY = re.compile(r"\b(" + "|".join(DTYPE_BYTES) + r")\[([0-9,]*)\]")
INSTRUCTION = re.compile(r"^\s*(ROOT\s+)?%?([\w.\-]+) = (.*)$")
HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+) .*\{$")
# ops that launch no kernel of their own
NO_KERNEL = {
    "parameter", "constant", "get-tuple-element", "tuple", "bitcast", "while",
    "call", "conditional", "after-all", "opt-barrier", "partition-id", "replica-id",
    "add-dependency", "domain",
}  # fmt: skip
SLICES = {"slice", "dynamic-slice"}
# ops that update their operand 0 in place (XLA shares its buffer with the output),
# with the index of the operand holding the update (a scatter reads the old values
# there too)
IN_PLACE = {"dynamic-update-slice": 1, "scatter": 2}
# ops whose operands' elements map one to one (or in blocks) onto theirs
PASS_THROUGH = {
    "bitcast", "convert", "transpose", "reshape", "copy", "concatenate", "reverse",
    "pad", "bitcast-convert", "tuple", "get-tuple-element",
}  # fmt: skip
ELEMENTWISE = {
    "add", "subtract", "multiply", "divide", "maximum", "minimum", "select",
    "compare", "and", "or", "xor", "not", "negate", "abs", "exponential", "log",
    "sqrt", "rsqrt", "tanh", "logistic", "power", "remainder", "sign", "floor",
    "ceil", "round-nearest-even", "clamp", "sine", "cosine", "shift-left",
    "shift-right-logical", "shift-right-arithmetic", "exponential-minus-one",
    "log-plus-one", "is-finite", "atan2", "erf", "cbrt",
}  # fmt: skip
H100_HBM_BYTES_PER_S = 3.35e12

H100_TARGET = """
gpu_device_info {
  threads_per_block_limit: 1024 threads_per_warp: 32 shared_memory_per_block: 49152
  shared_memory_per_core: 233472 threads_per_core_limit: 2048 core_count: 132
  fpus_per_core: 128 block_dim_limit_x: 2147483647 block_dim_limit_y: 65535
  block_dim_limit_z: 65535 memory_bandwidth: 3352320000000 l2_cache_size: 52428800
  clock_rate_ghz: 1.98 device_memory_size: 84929347584
  shared_memory_per_block_optin: 232448 cuda_compute_capability { major: 9 }
  registers_per_core_limit: 65536 registers_per_block_limit: 65536
}
platform_name: "CUDA"
dnn_version_info { major: 9 minor: 7 }
runtime_version { major: 12 minor: 8 patch: 0 }
device_description_str: "NVIDIA H100 80GB HBM3"
"""


@dataclasses.dataclass
class Instruction:
    name: str
    shape: str  # the result type, e.g. "f32[8,256]{1,0}" or a tuple "(...)"
    opcode: str
    operands: list[str]
    args: str  # the text between the opcode's parentheses
    attributes: str
    root: bool


def _closing(text: str, start: int) -> int:
    """Index of the bracket closing the one at ``text[start]``."""
    pairs = {"(": ")", "{": "}", "[": "]"}
    stack = []
    for i in range(start, len(text)):
        c = text[i]
        if c in pairs:
            stack.append(pairs[c])
        elif stack and c == stack[-1]:
            stack.pop()
            if not stack:
                return i
    raise ValueError(f"unbalanced brackets in HLO line: {text[:120]!r}")


def parse_instruction(line: str) -> Instruction | None:
    """One HLO instruction line -> :class:`Instruction` (None for other lines)."""
    m = INSTRUCTION.match(line)
    if not m:
        return None
    root, name, rest = m.group(1) is not None, m.group(2), m.group(3)
    if rest.startswith("("):
        end = _closing(rest, 0) + 1
    else:
        end = rest.index(" ")
    shape, rest = rest[:end], rest[end:].lstrip()
    paren = rest.index("(")
    opcode = rest[:paren]
    close = _closing(rest, paren)
    args = rest[paren + 1 : close]
    operands = re.findall(r"%([\w.\-]+)", args)
    return Instruction(name, shape, opcode, operands, args, rest[close + 1 :], root)


def parse_module(text: str) -> tuple[dict[str, list[Instruction]], str]:
    """Optimised HLO text -> ``({computation: instructions}, entry name)``."""
    computations: dict[str, list[Instruction]] = {}
    entry, current = None, None
    for line in text.splitlines():
        header = HEADER.match(line)
        if header and " = " not in line.split("{")[0]:
            current = header.group(2)
            computations[current] = []
            if header.group(1):
                entry = current
            continue
        if current is None:
            continue
        if line.startswith("}"):
            current = None
            continue
        inst = parse_instruction(line)
        if inst is not None:
            computations[current].append(inst)
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")
    return computations, entry


def _arrays(shape: str) -> list[tuple[str, int]]:
    """``(dtype, elements)`` of every array in a (possibly tuple) HLO type."""
    return [
        (dtype, math.prod(int(d) for d in dims.split(",") if d))
        for dtype, dims in ARRAY.findall(shape)
    ]


def shape_bytes(shape: str) -> int:
    """Bytes of every array in a (possibly tuple) HLO type."""
    return sum(DTYPE_BYTES[dtype] * n for dtype, n in _arrays(shape))


def _elements(shape: str) -> int:
    return sum(n for _, n in _arrays(shape))


def _plain_bytes(inst: Instruction, shapes: dict) -> int:
    """HBM bytes of a kernel that reads all its operands and writes its output."""
    read = sum(shape_bytes(shapes.get(o, "")) for o in inst.operands)
    return read + shape_bytes(inst.shape)


def _dims(shape: str) -> list[int]:
    m = ARRAY.search(shape)
    return [int(d) for d in m.group(2).split(",") if d] if m else []


def _called(attributes: str, key: str) -> list[str]:
    m = re.search(r"\b" + key + r"=(\{[^}]*\}|%?[\w.\-]+)", attributes)
    return re.findall(r"%?([\w.\-]+)", m.group(1)) if m else []


def _gemm_flops(inst: Instruction, shapes: dict, contracting: str | None) -> float:
    """2 x output elements x contracted size, ``contracting`` the lhs dimensions as
    the HLO text lists them (None or no lhs shape: 0)."""
    lhs = _dims(shapes.get(inst.operands[0], ""))
    if contracting is None or not lhs:
        return 0.0
    contract = [int(d) for d in re.findall(r"\d+", contracting)]
    return 2.0 * math.prod(_dims(inst.shape)) * math.prod(lhs[d] for d in contract)


def _one_dot_flops(inst: Instruction, shapes: dict) -> float:
    """FLOPs of one ``dot`` instruction."""
    m = re.search(r"lhs_contracting_dims=\{([0-9,]*)\}", inst.attributes)
    return _gemm_flops(inst, shapes, m.group(1) if m else None)


def _dot_flops(comps, comp: str, seen=None) -> float:
    """FLOPs of the dots in ``comp`` and the computations it calls."""
    seen = set() if seen is None else seen
    if comp in seen or comp not in comps:
        return 0.0
    seen.add(comp)
    shapes = {i.name: i.shape for i in comps[comp]}
    flops = 0.0
    for inst in comps[comp]:
        if inst.opcode == "dot":
            flops += _one_dot_flops(inst, shapes)
        for key in ("calls", "to_apply"):
            for callee in _called(inst.attributes, key):
                flops += _dot_flops(comps, callee, seen)
    return flops


def _cublas_flops(inst: Instruction, shapes: dict) -> float:
    """FLOPs of one cuBLAS gemm custom call (its backend config's dimensions)."""
    m = re.search(r'"lhs_contracting_dimensions":\[([^\]]*)\]', inst.attributes)
    return _gemm_flops(inst, shapes, m.group(1) if m else None)


def utilization(body: list[Instruction]) -> dict[str, float]:
    """The fraction of each value of a fused computation that its kernel computes
    (or, for a parameter, reads): 1 at the root, an operand's share through slices
    (a slice of 1 / 20 of its operand needs 1 / 20 of it), passed through ops that
    keep the element count (elementwise, bitcast, transpose, concatenate ...), 0 for
    the buffer an in-place update writes into, a gather's share of its operand as if
    its picks did not overlap, 1 for an operand of any other op (reductions, dots,
    broadcasts read all of theirs). As XLA's operand utilisation, simplified.

    Users that read a value element for element need the same elements, so the
    largest of their shares counts (a kernel reads ``x[8]`` once for ``x[8] - m`` and
    ``clip(x[8])``); slices and gathers pick pieces, which add up. A value's share is
    the larger of the two, capped at 1. (Element-wise paths that end in different
    slices of one value are undercounted by this rule.)"""
    shapes = {inst.name: inst.shape for inst in body}
    dense: dict[str, float] = {}  # largest share of element-for-element users
    picked: dict[str, float] = {}  # summed shares of slicing / gathering users
    share: dict[str, float] = {}
    for inst in reversed(body):
        mine = (
            1.0
            if inst.root
            else min(max(dense.get(inst.name, 0.0), picked.get(inst.name, 0.0)), 1.0)
        )
        share[inst.name] = mine
        if mine == 0.0:
            continue
        for k, operand in enumerate(inst.operands):
            if inst.opcode in SLICES | {"gather"} and k == 0:  # reads its picks
                size = _elements(inst.shape) / max(_elements(shapes[operand]), 1)
                picked[operand] = picked.get(operand, 0.0) + mine * size
                continue
            if inst.opcode in IN_PLACE and k == 0:
                given = 0.0
            elif inst.opcode in PASS_THROUGH or inst.opcode in ELEMENTWISE:
                given = mine
            else:
                given = 1.0
            dense[operand] = max(dense.get(operand, 0.0), given)
    return share


def _through_bitcasts(name: str, by_name: dict) -> str:
    while name in by_name and by_name[name].opcode == "bitcast":
        name = by_name[name].operands[0]
    return name


def fusion_bytes(comps, inst: Instruction, shapes: dict) -> int:
    """HBM bytes of one fusion: its operands as read (slices, in-place buffers) plus
    its outputs as written (an in-place dynamic-update-slice writes its update, an
    in-place scatter reads and writes its updates' places)."""
    callee = (_called(inst.attributes, "calls") or [None])[0]
    body = comps.get(callee)
    if body is None:
        return _plain_bytes(inst, shapes)
    share = utilization(body)
    params = {int(b.args): b for b in body if b.opcode == "parameter"}
    params_by_name = {b.name for b in params.values()}
    read = 0
    for index, operand in enumerate(inst.operands):
        full = shape_bytes(shapes.get(operand, ""))
        param = params.get(index)
        read += full if param is None else full * min(share.get(param.name, 0), 1)
    by_name = {b.name: b for b in body}
    root = next((b for b in body if b.root), None)
    outputs = (
        [by_name.get(o) for o in root.operands]
        if root and root.opcode == "tuple"
        else [root]
    )
    written = 0
    for out in outputs:
        if out is None:
            continue
        update = IN_PLACE.get(out.opcode)
        if update is not None and _through_bitcasts(out.operands[0], by_name) in (
            params_by_name
        ):
            touched = shape_bytes(by_name[out.operands[update]].shape)
            written += touched * (2 if out.opcode == "scatter" else 1)
        else:
            written += shape_bytes(out.shape)
    return read + written


@dataclasses.dataclass
class Kernel:
    name: str
    opcode: str
    trips: int  # launches per program run
    in_step: bool  # inside the outermost loop (the training steps)
    bytes: int  # per launch
    flops: float  # per launch
    op_name: str


def kernels(comps, entry: str) -> list[Kernel]:
    """Every kernel of the program with its launches per run (loop trip counts)."""
    found: list[Kernel] = []

    def walk(comp: str, trips: int, in_step: bool, depth: int) -> None:
        body = comps[comp]
        shapes = {i.name: i.shape for i in body}
        for inst in body:
            if inst.opcode == "while":
                m = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', inst.attributes)
                n = int(m[1]) if m else 1
                for key in ("condition", "body"):
                    for callee in _called(inst.attributes, key):
                        walk(callee, trips * n, in_step or depth == 0, depth + 1)
                continue
            if inst.opcode in ("call", "conditional"):
                keys = ("to_apply", "calls", "branch_computations")
                for key in keys:
                    for callee in _called(inst.attributes, key):
                        if callee in comps:
                            walk(callee, trips, in_step, depth)
                continue
            if inst.opcode in NO_KERNEL:
                continue
            if inst.opcode == "fusion":
                nbytes = fusion_bytes(comps, inst, shapes)
                callee = _called(inst.attributes, "calls")
                flops = _dot_flops(comps, callee[0]) if callee else 0.0
            else:
                nbytes = _plain_bytes(inst, shapes)
                flops = 0.0
                if inst.opcode == "custom-call":
                    flops = _cublas_flops(inst, shapes)
                elif inst.opcode == "dot":
                    flops = _one_dot_flops(inst, shapes)
            m = re.search(r'op_name="([^"]*)"', inst.attributes)
            found.append(
                Kernel(
                    inst.name,
                    inst.opcode,
                    trips,
                    in_step,
                    nbytes,
                    flops,
                    m[1] if m else "",
                )
            )

    walk(entry, 1, False, 0)
    return found


def per_step(found: list[Kernel], n_steps: int, n_configs: int) -> dict:
    """Totals per config-step of the kernels inside the training-step loop."""
    step = [k for k in found if k.in_step]
    scale = 1.0 / (n_steps * n_configs)

    def total(ks, field):
        return sum(getattr(k, field) * k.trips for k in ks) * scale

    gemms = [k for k in step if k.flops > 0]
    others = [k for k in step if k.flops == 0]
    return {
        "kernels per step": sum(k.trips for k in step) / n_steps,
        "HBM MB": total(step, "bytes") / 1e6,
        "gemm HBM MB": total(gemms, "bytes") / 1e6,
        "other HBM MB": total(others, "bytes") / 1e6,
        "GFLOP": total(step, "flops") / 1e9,
        "HBM floor us": total(step, "bytes") / H100_HBM_BYTES_PER_S * 1e6,
        "other HBM floor us": total(others, "bytes") / H100_HBM_BYTES_PER_S * 1e6,
    }


def h100_topology():
    """A compile-only H100 (``jax[cuda12]``'s plugin, no GPU or driver needed)."""
    from jax.experimental import topologies

    return topologies.get_topology_desc(
        platform="cuda", target_config=H100_TARGET, topology="1x1x1"
    )


def compile_sweep_hlo(n_configs: int, options: dict, args, topology) -> str:
    """Optimised HLO text of the ``n_configs`` sweep chunk for ``topology`` (from
    :func:`h100_topology`)."""
    import jax
    import pi_sweep
    from jax.experimental import topologies

    from mpjax.pi import sweep

    bench = pi_sweep.spec_options(
        **dict(
            chunk=args.steps,
            batch=args.batch,
            decoder_dtype=args.decoder_dtype,
            unroll=args.unroll,
            hidden=args.hidden,
            cells=args.cells,
            recurrence="scan-barrier",
            loss_kernel="xla",
            loss_fence=False,
            time_major=False,
            loss_reduction="window",
        )  # fmt: skip
        | options
    )
    plan = sweep.plan_sweep(pi_sweep.spec_for(n_configs, bench), n_devices=1)
    carry = sweep.init_sweep_carry(plan)
    mesh = jax.sharding.Mesh(
        topologies.make_mesh(topology, (1,), ("x",)).devices, (sweep.CONFIG_AXIS,)
    )
    program = sweep.make_train_program(plan._replace(mesh=mesh))  # on the H100
    sharding = sweep.config_sharding(mesh)

    def abstract(tree):
        return jax.tree.map(
            lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding), tree
        )

    return program.lower(abstract(carry), abstract(plan.hparams)).compile().as_text()


def parse_options(text: str) -> dict:
    """``"leak_grads=true time_major=true"`` -> ``{"leak_grads": True, ...}``."""
    options = {}
    for item in text.split():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"option {item!r} is not KEY=VALUE")
        lowered = value.lower()
        options[key] = {"true": True, "false": False, "none": None}.get(lowered, value)
    return options


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", type=int, default=64)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--cells", type=int, default=3600)
    p.add_argument("--batch", type=int, default=200)
    p.add_argument("--unroll", type=int, default=20)
    p.add_argument("--steps", type=int, default=4, help="training steps per chunk")
    p.add_argument(
        "--decoder-dtype", default="bfloat16", choices=("float32", "bfloat16")
    )
    p.add_argument(
        "--options",
        nargs="+",
        default=[""],
        help="PIConfig settings per compile, e.g. 'leak_grads=true' ('' = defaults: "
        "recurrence scan-barrier, loss_reduction window, as 'auto' on a GPU)",
    )
    p.add_argument("--top", type=int, default=12, help="largest kernels to list")
    p.add_argument("--no-triton-gemm", action="store_true")
    p.add_argument("--save-hlo", default=None, help="folder for the HLO texts")
    p.add_argument("--smoke", action="store_true", help="tiny sizes (2 configs)")
    args = p.parse_args(argv)
    if args.smoke:
        args.configs, args.hidden, args.cells, args.batch = 2, 32, 144, 16
        args.steps = 2
    for name in ("configs", "hidden", "cells", "batch", "unroll", "steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1")
    try:
        option_sets = [parse_options(o) for o in args.options]
    except ValueError as err:
        p.error(str(err))
    from pi_sweep import SPEC_OPTIONS

    for options in option_sets:
        for key in options:
            if key not in SPEC_OPTIONS:
                p.error(f"option {key!r} is not one of {', '.join(SPEC_OPTIONS)}")
    if args.no_triton_gemm:
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_gpu_enable_triton_gemm=false"
    os.environ.setdefault("CUDA_VISIBLE_DEVICES", "-1")
    import jax

    jax.config.update("jax_platforms", "cpu")  # the H100 is a compile-only target
    try:
        topology = h100_topology()
    except Exception as err:  # noqa: BLE001 - the plugin's error, named
        p.error(
            f"no deviceless CUDA compiler ({type(err).__name__}: {err}); "
            'install the plugin matching jax: pip install "jax[cuda12]"'
        )
    print(
        f"deviceless XLA:GPU compile for an H100 (jax {jax.__version__}), "
        f"{args.configs} configs at {args.hidden} / {args.cells}, batch {args.batch}, "
        f"T {args.unroll}, {args.decoder_dtype} logits, "
        f"{'cuBLAS' if args.no_triton_gemm else 'Triton (untuned)'} gemms"
    )
    rows = []
    for options in option_sets:
        label = " ".join(f"{k}={v}" for k, v in options.items()) or "defaults"
        text = compile_sweep_hlo(args.configs, options, args, topology)
        if args.save_hlo:
            os.makedirs(args.save_hlo, exist_ok=True)
            path = os.path.join(
                args.save_hlo, re.sub(r"[^\w=.-]+", "_", label) + ".hlo"
            )
            with open(path + ".tmp", "w") as f:
                f.write(text)
            os.replace(path + ".tmp", path)
        comps, entry = parse_module(text)
        found = kernels(comps, entry)
        rows.append((label, per_step(found, args.steps, args.configs), found))
    keys = list(rows[0][1])
    print("\nper config-step (kernels: per training step of all configs)\n")
    print("| options | " + " | ".join(keys) + " |")
    print("|---|" + "---:|" * len(keys))
    for label, totals, _ in rows:
        print(f"| {label} | " + " | ".join(f"{totals[k]:.1f}" for k in keys) + " |")
    for label, _, found in rows:
        step = sorted(
            (k for k in found if k.in_step), key=lambda k: -k.bytes * k.trips
        )[: args.top]
        print(f"\nlargest kernels per config-step, {label}\n")
        print("| kernel | launches per step | HBM MB | GFLOP | op |")
        print("|---|---:|---:|---:|---|")
        scale = 1.0 / (args.steps * args.configs)
        for k in step:
            print(
                f"| {k.name} | {k.trips / args.steps:g} | "
                f"{k.bytes * k.trips * scale / 1e6:.2f} | "
                f"{k.flops * k.trips * scale / 1e9:.2f} | {k.op_name[-70:]} |"
            )
    print(json.dumps({label: totals for label, totals, _ in rows}))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
