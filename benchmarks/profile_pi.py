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
import sys
from pathlib import Path

from _pi_step import add_step_arguments, step_setup
from _profile import annotate_kernels, profile_steps, ranked_kernels

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_step_arguments(parser)
    parser.add_argument("--chunk", type=int, default=20)
    parser.add_argument("--chunks", type=int, default=3)
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--hlo", help="also write the optimised HLO text to this file")
    args = parser.parse_args(argv)
    cfg, traj_cfg, hparams = step_setup(parser, args)

    import jax

    from mpjax.pi import train

    state = train.init_train_state(jax.random.key(0), cfg, hparams)
    chunk = train.make_train_chunk(cfg, traj_cfg, args.batch, args.chunk)
    key = jax.random.key(1)
    if args.hlo:
        hlo = chunk.lower(state, key, hparams).compile().as_text()
        Path(args.hlo).write_text(hlo)
    carry = {"state": state}

    def run():
        carry["state"], metrics = chunk(carry["state"], key, hparams)
        return metrics

    summary, wall = profile_steps(run, args.chunks, args.chunk, args.top)
    print(
        f"{jax.devices()[0].device_kind}: {args.variant}, hidden {args.hidden}, "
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
