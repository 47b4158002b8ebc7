"""Where a PI training step spends its device time: a ``jax.profiler`` trace, summed.

    python benchmarks/profile_pi.py                  # hidden 256, 3600 cells, GPU
    python benchmarks/profile_pi.py --smoke          # tiny CPU check
    python benchmarks/profile_pi.py --sweep 64       # the 64-config sweep program

Traces ``--chunks`` jitted chunks of ``--chunk`` steps (after a warm-up), then reads the
trace file the profiler writes (``*.trace.json.gz``, Chrome trace format) and prints,
per training step: wall time, device-busy time (the union of kernel intervals on the
device's stream lines), kernel count, and the kernels that take the most time. A step
whose busy time is far below its wall time is bound by launch latency, not by the
kernels themselves.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from _pi_step import add_step_arguments, step_setup
from _profile import annotate_kernels, profile_steps, ranked_kernels

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def sweep_runner(args):
    """``(run, hlo)``: one call of the vmapped sweep program of ``args.sweep``
    configurations (``pi_sweep.spec_for``, one chunk of ``args.chunk`` steps) and its
    optimised HLO text."""
    from pi_sweep import spec_for, spec_options

    from mpjax.pi import sweep

    opts = spec_options(
        hidden=args.hidden,
        cells=args.place_cells,
        batch=args.batch,
        chunk=args.chunk,
        decoder_dtype=args.decoder_dtype,
        unroll=args.unroll,
        recurrence=args.recurrence,
        loss_kernel=args.loss_kernel,
        loss_fence=args.loss_fence,
        time_major=args.time_major,
        loss_reduction=args.loss_reduction,
    )
    plan = sweep.plan_sweep(spec_for(args.sweep, opts), n_devices=1)
    program = sweep.make_train_program(plan)
    carry = sweep.init_sweep_carry(plan)
    compiled = program.lower(carry, plan.hparams).compile()
    state = {"carry": carry}

    def run():
        state["carry"], metrics = compiled(state["carry"], plan.hparams)
        return metrics

    return run, compiled.as_text()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_step_arguments(parser)
    parser.add_argument("--chunk", type=int, default=20)
    parser.add_argument("--chunks", type=int, default=3)
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--hlo", help="also write the optimised HLO text to this file")
    parser.add_argument(
        "--sweep",
        type=int,
        default=0,
        help="profile the vmapped sweep program of this many configurations "
        "(pi_sweep.py's mix of variants and alphas) instead of one training; "
        "times are then per sweep step (all configurations)",
    )
    args = parser.parse_args(argv)
    cfg, traj_cfg, hparams = step_setup(parser, args)
    if args.sweep < 0:
        parser.error(f"--sweep must be >= 0, got {args.sweep}")
    ignored = [
        f"--{name.replace('_', '-')} {getattr(args, name)}"
        for name, default in (
            ("variant", "brain"),
            ("gradient", "fused"),
        )
        if getattr(args, name) != default
    ]
    if args.sweep and ignored:  # the sweep's configs set these themselves
        parser.error(
            f"--sweep runs pi_sweep.py's configs: {', '.join(ignored)} does not apply"
        )

    import jax

    from mpjax.pi import train

    if args.sweep:
        run, hlo = sweep_runner(args)
    else:
        state = train.init_train_state(jax.random.key(0), cfg, hparams)
        chunk = train.make_train_chunk(cfg, traj_cfg, args.batch, args.chunk)
        key = jax.random.key(1)
        hlo = chunk.lower(state, key, hparams).compile().as_text() if args.hlo else ""
        carry = {"state": state}

        def run():
            carry["state"], metrics = chunk(carry["state"], key, hparams)
            return metrics

    if args.hlo:
        Path(args.hlo).write_text(hlo)
    summary, wall = profile_steps(run, args.chunks, args.chunk, args.top)
    what = f"sweep of {args.sweep} configs" if args.sweep else args.variant
    print(
        f"{jax.devices()[0].device_kind}: {what}, hidden {args.hidden}, "
        f"{args.place_cells} cells, batch {args.batch}, unroll {args.unroll}, "
        f"{args.gradient} gradient, decoder {args.decoder_dtype}; "
        f"wall {1e6 * wall:.1f} us / step (under the profiler)"
    )
    print(summary)
    if args.hlo:
        print("\nThe largest kernels in the optimised HLO:\n")
        print(annotate_kernels(hlo, ranked_kernels(summary)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
