"""Registers, spills and shared memory of the Pallas (Triton) kernels, without a GPU.

    pip install triton                  # not a dependency of mpjax; any recent 3.x
    python benchmarks/kernel_resources.py
    python benchmarks/kernel_resources.py --warps 4,8 --cols 32,64 --blocks 32,64,64
    python benchmarks/kernel_resources.py --smoke   # the recurrence kernels only

Lowers the PI recurrence kernels (:mod:`mpjax.pi.recurrence_kernel`) and the decoder
+ cross-entropy kernels (:mod:`mpjax.pi.decoder_kernel`) at paper size for a CUDA
target on this (CPU) machine, captures each kernel's Triton IR, compiles it with the
pip ``triton`` package for ``sm_90a`` (H100/H200) and reads ``ptxas -v``. A kernel
that spills or needs more than the 227 KB of shared memory of a Hopper SM shows up
here before a GPU lease is spent on it. Caveat: XLA compiles the same IR with its
own bundled Triton, which may allocate differently; the numbers are a guide.
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def capture_ir(cols_list, blocks_list):
    """``[(label, ttir_text)]`` of every kernel at paper size."""
    import jax
    import jax.numpy as jnp
    from jax._src.pallas.triton import pallas_call_registration as registration

    from mpjax.motion.place_cells import PlaceCellConfig, place_cell_centres
    from mpjax.pi import decoder_kernel, pallas_support, recurrence_kernel
    from mpjax.pi.cells import CellParams

    captured = []
    lower = registration.lowering.lower_jaxpr_to_triton_module

    def capture(*args, **kwargs):
        result = lower(*args, **kwargs)
        captured.append(result.module.operation.get_asm(enable_debug_info=False))
        return result

    registration.lowering.lower_jaxpr_to_triton_module = capture
    pallas_support.interpret = lambda: False  # lower for CUDA on this machine
    out = []

    def take(label):
        for text in captured:
            name = re.search(r"tt.func (?:public )?@(\w+)", text).group(1)
            out.append((f"{name} ({label})", text))
        captured.clear()

    steps, batch, n_h, n_p = 20, 200, 256, 3600
    f32 = jnp.float32
    cell = CellParams(
        w_rec=jnp.zeros((n_h, n_h), f32),
        threshold=jnp.zeros((1, n_h), f32),
        tau_s=jnp.asarray(0.3, f32),
        alpha=jnp.asarray(0.9, f32),
        spiking=jnp.asarray(1.0, f32),
        analog=jnp.asarray(1.0, f32),
        slope=jnp.asarray(5.0, f32),
        hidden_mask=jnp.ones((1, n_h), f32),
    )
    drive, latent0 = jnp.zeros((steps, batch, n_h)), jnp.zeros((batch, n_h))
    for cols in cols_list:

        def loss(c, d, g, cols=cols):
            outs = recurrence_kernel.recurrence(c, d, g, "fast_sigmoid", cols)
            return sum(jnp.sum(o) for o in outs)

        grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))
        grad.trace(cell, drive, latent0).lower(lowering_platforms=("cuda",))
        take(f"{cols}-unit blocks")
    cfg = PlaceCellConfig(n_place=n_p)
    centres, mask = place_cell_centres(cfg), jnp.ones(n_p)
    position = jnp.zeros((batch, steps, 2))
    for blocks in blocks_list:
        for dtype in ("float32", "bfloat16"):

            def ce(latent, w, dtype=dtype, blocks=blocks):
                return decoder_kernel.cross_entropy(
                    latent, w, position, centres, mask, cfg, dtype, blocks
                )

            grad = jax.jit(jax.value_and_grad(ce, argnums=(0, 1)))
            grad.trace(jnp.zeros((batch, steps, n_h)), jnp.zeros((n_h, n_p))).lower(
                lowering_platforms=("cuda",)
            )
            take(f"blocks {tuple(blocks)}, {dtype}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--smoke", action="store_true", help="the two recurrence kernels only"
    )
    p.add_argument("--warps", default="8", help="comma list of num_warps")
    p.add_argument("--cols", default="64", help="recurrence column blocks")
    p.add_argument(
        "--blocks",
        default=None,
        help="decoder kernel blocks rows,cells,cells_w (default: decoder_kernel's)",
    )
    args = p.parse_args(argv)
    try:
        import triton
        from triton.backends.compiler import GPUTarget
    except ImportError:
        p.error("needs the pip 'triton' package (pip install triton)")
    from mpjax.pi import decoder_kernel

    blocks = (
        decoder_kernel.Blocks(*(int(x) for x in args.blocks.split(",")))
        if args.blocks
        else decoder_kernel.BLOCKS
    )
    kernels = capture_ir(
        [int(c) for c in args.cols.split(",")], [] if args.smoke else [blocks]
    )
    bin_dir = Path(triton.__file__).parent / "backends" / "nvidia" / "bin"
    ptxas = next(
        (str(p) for p in sorted(glob.glob(str(bin_dir / "ptxas*")), reverse=True)), None
    )
    target = GPUTarget("cuda", 90, 32)
    print(f"triton {triton.__version__}, {os.path.basename(ptxas)}, sm_90a\n")
    print("| kernel | warps | shared (KB) | registers | spill stores (bytes) |")
    print("|---|---:|---:|---:|---:|")
    workdir = Path(os.environ.get("TMPDIR", "/tmp")) / "mpjax_kernel_resources"
    workdir.mkdir(parents=True, exist_ok=True)
    for i, (label, text) in enumerate(kernels):
        ir_path = workdir / f"k{i}.ttir"
        ir_path.write_text(text)
        for warps in (int(w) for w in args.warps.split(",")):
            options = {"num_warps": warps, "num_stages": 1}
            kernel = triton.compile(str(ir_path), target=target, options=options)
            ptx = workdir / f"k{i}_{warps}.ptx"
            ptx.write_text(kernel.asm["ptx"])
            report = subprocess.run(
                [ptxas, "-v", "--gpu-name", "sm_90a", str(ptx), "-o", os.devnull],
                capture_output=True,
                text=True,
            ).stderr
            regs = re.search(r"Used (\d+) registers", report)
            spills = re.search(r"(\d+) bytes spill stores", report)
            print(
                f"| {label} | {warps} | {kernel.metadata.shared / 1024:.0f} | "
                f"{regs.group(1) if regs else '?'} | "
                f"{spills.group(1) if spills else '?'} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
