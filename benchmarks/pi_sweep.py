"""Benchmark: PI sweeps as one vmapped program vs the same configurations one by one.

For sweeps of 1, 8, 32 and 64 configurations (default 256 hidden / 3600 place cells,
batch 200, 20-step trajectories; variants cycled, so the program is the general,
variant-as-data one) on ONE device:

* vmapped: ``mpjax.pi.sweep`` program, one call per chunk for all configurations,
  sampling trajectories and place-code targets once per (seed, place-cell count) group
  (8 configurations per seed here, as in the study);
* vmapped, unshared batches: the same without that sharing (every configuration
  samples and encodes its own batch: ``vmap(train_chunk)``);
* sequential (baseline, same process): ``mpjax.pi.train.make_train_chunk`` for each
  configuration, one after another.

Reports compile time apart from steady state (median of repeats after
``block_until_ready``), configuration-steps/s, the step's FLOPs (an analytic matmul
count; XLA's cost analysis is printed as a sanity check) and the fraction of the
matmul roofline, taken as the FLOP/s of a large square float32 matmul measured in the
same run (so it reflects the card and JAX's default matmul precision). Finally it
projects the time of the whole PI study (Fig. 3, Fig. 4, Supp. Figs. 1-2: 31 distinct
configurations x 3 seeds x 500k steps) at the best measured rate.

    python benchmarks/pi_sweep.py            # full sizes (GPU)
    python benchmarks/pi_sweep.py --smoke    # tiny CPU check
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from _timing import median_time

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mpjax.pi.sweep_spec import PROGRAM_GROUPINGS  # noqa: E402  (jax-free)

STUDY_CONFIGS = 31  # fig4 24 + fig3 {spike-lt, spike-am} + figS2 alphas other than 0.5
STUDY_SEEDS = 3
STUDY_STEPS = 500_000
VARIANT_CYCLE = ("brain", "rate", "spike", "spike-lt", "spike-am")
EXTRA_ALPHAS = (0.1, 0.3, 0.7)  # brain-inspired repeats: the default alpha is 0.5


def _si(x: float, unit: str) -> str:
    """``1.23e12, "FLOP/s" -> "1.23 TFLOP/s"``."""
    for scale, prefix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.2f} {prefix}{unit}"
    return f"{x:.2f} {unit}"


def matmul_peak(n: int, repeats: int) -> float:
    """FLOP/s of an ``[n, n] @ [n, n]`` float32 matmul (JAX default precision)."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, b).block_until_ready()
    t = median_time(lambda: f(a, b).block_until_ready(), repeats)
    return 2.0 * n**3 / t


def analytic_step_flops(n_hidden: int, n_place: int, batch: int, steps: int) -> float:
    """Matmul FLOPs of one training step: forward x 3 (forward + two backward "
    "matmuls)."""
    forward = (
        2
        * batch
        * (
            n_place * n_hidden  # encoder E on the start code
            + steps * 2 * n_hidden  # W_in v_t
            + steps * n_hidden * n_hidden  # W_rec g_t
            + steps * n_hidden * n_place  # decoder D
        )
    )
    return 3.0 * forward


# what spec_for / study_spec read of their ``args``
SPEC_OPTIONS = (
    "hidden", "cells", "batch", "chunk", "decoder_dtype", "unroll", "recurrence",
    "loss_kernel", "loss_fence", "time_major", "loss_reduction", "leak_grads",
)  # fmt: skip


def spec_options(**given) -> argparse.Namespace:
    """``args`` for :func:`spec_for` from callers without this script's parser
    (``profile_pi.py --sweep``, ``gpu_hlo.py``): every name of ``SPEC_OPTIONS``,
    ``leak_grads`` defaulting to None (the training step's own choice).

    Raises:
        TypeError: a name missing or not one of ``SPEC_OPTIONS``.
    """
    given.setdefault("leak_grads", None)
    missing = sorted(set(SPEC_OPTIONS) - set(given))
    unknown = sorted(set(given) - set(SPEC_OPTIONS))
    if missing or unknown:
        raise TypeError(f"spec options missing {missing}, unknown {unknown}")
    return argparse.Namespace(**given)


def spec_for(n_configs: int, args):
    # 8 distinct configurations per seed, as in the study (93 configs, 12 groups of
    # (seed, place-cell count) that share their batches and targets): the five
    # variants, then brain-inspired at three more alphas (Supp. Fig. 2)
    configs = []
    for i in range(n_configs):
        slot = i % 8
        config = {"seed": i // 8, "n_hidden": args.hidden, "n_place": args.cells}
        if slot < len(VARIANT_CYCLE):
            config["variant"] = VARIANT_CYCLE[slot]
        else:
            config["variant"] = "brain"
            config["alpha"] = EXTRA_ALPHAS[slot - len(VARIANT_CYCLE)]
        configs.append(config)
    return study_spec(configs, args)


def study_spec(configs: list[dict], args):
    """The sweep spec of ``configs`` with the benchmark's settings (one chunk)."""
    from mpjax.pi.sweep_spec import build_spec

    return build_spec(
        {
            "settings": {
                "steps": args.chunk,
                "chunk_steps": args.chunk,
                "batch_size": args.batch,
                "model": {
                    "decoder_dtype": args.decoder_dtype,
                    "unroll": args.unroll,
                    "recurrence": args.recurrence,
                    "loss_kernel": args.loss_kernel,
                    "loss_fence": args.loss_fence,
                    "time_major": args.time_major,
                    "loss_reduction": args.loss_reduction,
                }
                | ({} if args.leak_grads is None else {"leak_grads": args.leak_grads}),
                "trajectory": {"unroll": args.unroll},
            },
            "configs": configs,
        }
    )


def bench_vmapped(n_configs: int, args, share: bool = True, spec=None) -> dict:
    import jax

    from mpjax.pi import sweep

    spec = spec if spec is not None else spec_for(n_configs, args)
    plan = sweep.plan_sweep(spec, n_devices=1)
    carry = sweep.init_sweep_carry(plan)
    program = sweep.make_train_program(plan, share=share)
    t0 = time.perf_counter()
    compiled = program.lower(carry, plan.hparams).compile()
    compile_s = time.perf_counter() - t0
    state = {"carry": carry}

    def run():
        state["carry"], metrics = compiled(state["carry"], plan.hparams)
        jax.block_until_ready(state["carry"])

    run()  # warm-up
    step_s = median_time(run, args.repeats)
    flops = _cost_flops(compiled)
    return {
        "compile_s": compile_s,
        "chunk_s": step_s,
        "config_steps_per_s": n_configs * args.chunk / step_s,
        # XLA's cost analysis counts a while-loop (scan) body once, not per trip, so
        # this is per configuration per *call*, roughly one step: a sanity check only
        "xla_flops_per_config_call": flops / n_configs if flops else None,
    }


# mpjax.pi.sweep_spec's groupings, with "none" kept as this benchmark's older name of
# "one" (all in one program)
STUDY_GROUPINGS = (*PROGRAM_GROUPINGS, "none")


def study_groups(by: str, smoke: bool = False) -> dict[tuple, list[dict]]:
    """The study's configurations x seeds, grouped into one sweep program per
    ``(hidden, cells)`` shape (``by="shape"``, as ``pi_study.py --buckets``), per
    place-cell count with the hidden layer padded to its largest (``"cells"``), per
    hidden size with the cells padded to their largest (``"hidden"``), in two programs
    (``"two"``: the largest cell count padded to 256 / 3600, every smaller one padded
    to 256 / its largest, 1600; run 12 measured the small shapes' programs of 9
    trainings each far from their floors, 128 / 400 at 79 us per config-step against
    200 at 256 / 3600), or all in one program padded to 256 / 3600 (``"one"`` or
    ``"none"``); see
    :func:`mpjax.pi.sweep_spec.program_groups`. ``smoke``:
    hidden sizes / 8, lattices of side / 5 (400 cells -> 16)."""
    import math

    from experiments.pi_study import union_configs
    from mpjax.pi.sweep_spec import program_groups

    configs = union_configs()
    if smoke:
        configs = [
            dict(
                c,
                n_hidden=c["n_hidden"] // 8,
                n_place=(math.isqrt(c["n_place"]) // 5) ** 2,
            )
            for c in configs
        ]
    trainings = [dict(c, seed=seed) for c in configs for seed in range(STUDY_SEEDS)]
    return program_groups(trainings, "one" if by == "none" else by)


def bench_study(by: str, args) -> None:
    """Time the whole study's programs (grouped ``by``, see :func:`study_groups`) and
    print a table per program plus the projected study time: the sum over programs of
    configs x 500k steps at that program's measured rate, plus its compile time."""
    groups = study_groups(by, args.smoke)
    print(
        f"\nThe PI study's {sum(len(g) for g in groups.values())} trainings "
        f"({STUDY_SEEDS} seeds) as {len(groups)} sweep program(s), grouped by {by}:\n"
    )
    print(
        "| program (padded hidden / cells) | trainings | compile (s) | chunk (s) "
        "| config-steps/s | projected hours at 500k steps |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    total_s = 0.0
    for (hidden, cells), group in sorted(groups.items(), reverse=True):
        # each config keeps its own shape; the program pads to the group's largest
        v = bench_vmapped(len(group), args, spec=study_spec(group, args))
        train_s = len(group) * STUDY_STEPS / v["config_steps_per_s"]
        total_s += train_s + v["compile_s"]
        print(
            f"| {hidden} / {cells} | {len(group)} | {v['compile_s']:.1f} "
            f"| {v['chunk_s']:.4f} | {v['config_steps_per_s']:,.0f} "
            f"| {train_s / 3600:.2f} |",
            flush=True,
        )
    print(
        f"\nMeasured projection of the whole PI study grouped by {by}: "
        f"{total_s / 3600:.2f} device-hours of training (+ evaluation), goal 1 GPU-hour"
    )


def bench_sequential(n_configs: int, args) -> dict:
    import jax

    from mpjax.pi import sweep, train

    plan = sweep.plan_sweep(spec_for(n_configs, args), n_devices=1)
    chunk = train.make_train_chunk(plan.cfg, plan.traj_cfg, args.batch, args.chunk)
    states, keys = [], []
    for i, config in enumerate(plan.spec.configs):
        init_key, data_key = train.run_keys(config["seed"])
        states.append(
            train.init_train_state(init_key, plan.own_cfgs[i], plan.own_hparams[i])
        )
        keys.append(data_key)
    t0 = time.perf_counter()
    compiled = chunk.lower(states[0], keys[0], plan.own_hparams[0]).compile()
    compile_s = time.perf_counter() - t0

    def run():
        for i in range(n_configs):
            states[i], _ = compiled(states[i], keys[i], plan.own_hparams[i])
        jax.block_until_ready(states)

    run()
    step_s = median_time(run, args.repeats)
    return {
        "compile_s": compile_s,
        "chunk_s": step_s,
        "config_steps_per_s": n_configs * args.chunk / step_s,
    }


def _cost_flops(compiled) -> float | None:
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend reports costs
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    if not cost:
        return None
    return float(cost.get("flops", 0.0)) or None


def _auto(flag) -> str:
    """A ``BooleanOptionalAction`` flag with default ``None`` as printed."""
    return "auto" if flag is None else str(flag)


def _resolved(loss_reduction: str) -> str:
    """`` (window here)``: what "auto" runs as on this backend."""
    if loss_reduction != "auto":
        return ""
    from mpjax.pi import model

    return f" ({model.loss_reduction(model.PIConfig())} here)"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="tiny CPU sizes")
    p.add_argument("--sizes", default=None, help="sweep sizes (default 1,8,32,64)")
    p.add_argument("--hidden", type=int, default=None)
    p.add_argument("--cells", type=int, default=None)
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--chunk", type=int, default=None, help="steps per timed chunk")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument(
        "--decoder-dtype", default="float32", choices=("float32", "bfloat16")
    )
    from mpjax.pi.choices import add_kernel_arguments

    add_kernel_arguments(p)
    p.add_argument(
        "--leak-grads",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="PIConfig.leak_grads (default auto: the training step skips the "
        "tau_s / alpha gradients; --leak-grads computes them, the step before "
        "session 11)",
    )
    p.add_argument("--no-sequential", action="store_true", help="skip the baseline")
    p.add_argument(
        "--no-unshared",
        action="store_true",
        help="skip the vmapped sweep without shared batches/targets",
    )
    p.add_argument(
        "--unroll", type=int, default=1, help="lax.scan unroll of model + trajectories"
    )
    p.add_argument(
        "--study",
        default="",
        help=f"comma list of groupings ({', '.join(STUDY_GROUPINGS)}; none = one) "
        "for which to time the real study's programs and project its time from them",
    )
    args = p.parse_args(argv)
    full = not args.smoke
    args.sizes = [
        int(s)
        for s in (args.sizes or ("1,8,32,64" if full else "1,4")).split(",")
        if s not in ("", "0", "none")
    ]
    studies = [b for b in args.study.split(",") if b]
    for by in studies:
        if by not in STUDY_GROUPINGS:
            p.error(
                f"--study: unknown grouping {by!r} "
                f"(known: {', '.join(STUDY_GROUPINGS)})"
            )
    args.hidden = args.hidden or (256 if full else 16)
    args.cells = args.cells or (3600 if full else 36)
    args.batch = args.batch or (200 if full else 16)
    args.chunk = args.chunk or (100 if full else 5)
    args.repeats = args.repeats or (5 if full else 3)

    import jax

    device = jax.devices()[0]
    peak = matmul_peak(8192 if full else 512, args.repeats)
    analytic = analytic_step_flops(args.hidden, args.cells, args.batch, 20)
    print(
        f"device: {device.device_kind} ({jax.default_backend()}), jax "
        f"{jax.__version__}; "
        f"hidden {args.hidden}, cells {args.cells}, batch {args.batch}, chunk "
        f"{args.chunk} "
        f"steps, decoder {args.decoder_dtype}, unroll {args.unroll}, recurrence "
        f"{args.recurrence}, loss reduction {args.loss_reduction}"
        f"{_resolved(args.loss_reduction)}, loss kernel "
        f"{args.loss_kernel}, loss fence {args.loss_fence}, time-major "
        f"{args.time_major}, leak grads {_auto(args.leak_grads)}; float32 matmul "
        "peak measured "
        f"{_si(peak, 'FLOP/s')}"
    )
    print()
    print(
        "| configs | mode | compile (s) | chunk (s, median) | config-steps/s | "
        "speed-up "
        "| FLOP/s (analytic) | roofline fraction |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    best = 0.0
    for n in args.sizes:
        v = bench_vmapped(n, args)
        s = None if args.no_sequential else bench_sequential(n, args)
        rate = v["config_steps_per_s"]
        best = max(best, rate)
        flops = rate * analytic
        speedup = f"{rate / s['config_steps_per_s']:.2f}x" if s else "n/a"
        print(
            f"| {n} | vmapped sweep | {v['compile_s']:.1f} | {v['chunk_s']:.4f} | "
            f"{rate:,.0f} "
            f"| {speedup} | {_si(flops, 'FLOP/s')} | {flops / peak:.1%} |"
        )
        if not args.no_unshared:
            u = bench_vmapped(n, args, share=False)
            uflops = u["config_steps_per_s"] * analytic
            uspeed = (
                f"{u['config_steps_per_s'] / s['config_steps_per_s']:.2f}x"
                if s
                else "n/a"
            )
            print(
                f"| {n} | vmapped, unshared batches | {u['compile_s']:.1f} "
                f"| {u['chunk_s']:.4f} | {u['config_steps_per_s']:,.0f} | {uspeed} "
                f"| {_si(uflops, 'FLOP/s')} | {uflops / peak:.1%} |"
            )
        if s:
            sflops = s["config_steps_per_s"] * analytic
            print(
                f"| {n} | sequential | {s['compile_s']:.1f} | {s['chunk_s']:.4f} "
                f"| {s['config_steps_per_s']:,.0f} | 1.00x | {_si(sflops, 'FLOP/s')} "
                f"| {sflops / peak:.1%} |"
            )
        if v["xla_flops_per_config_call"]:
            print(
                f"|  | (XLA cost analysis, scan bodies counted once: "
                f"{_si(v['xla_flops_per_config_call'], 'FLOP')} per config per call; "
                f"analytic matmuls {_si(analytic, 'FLOP')} per config-step) "
                "| | | | | | |"
            )
    for by in studies:
        bench_study(by, args)
    if not best:
        return 0
    total = STUDY_CONFIGS * STUDY_SEEDS * STUDY_STEPS
    print()
    print(
        f"Projected whole PI study ({STUDY_CONFIGS} configs x {STUDY_SEEDS} seeds x "
        f"{STUDY_STEPS:,} steps = {total / 1e6:.1f}M config-steps, all padded to "
        f"{args.hidden}/{args.cells}) at {best:,.0f} config-steps/s: "
        f"{total / best / 3600:.2f} device-hours (goal: 1 GPU-hour on an H100)"
    )
    if full:
        from experiments.pi_study import union_configs

        shapes = [(c["n_hidden"], c["n_place"]) for c in union_configs()]
        padded = len(shapes) * analytic_step_flops(
            args.hidden, args.cells, args.batch, 20
        )
        true = sum(analytic_step_flops(h, p, args.batch, 20) for h, p in shapes)
        print(
            f"With `experiments/pi_study.py --buckets` (one program per shape) the "
            f"analytic matmul work is {true / padded:.2f}x of the padded study: "
            f"~{total / best / 3600 * true / padded:.2f} device-hours if throughput "
            "scaled with FLOPs (an estimate, not measured; plus one compile per shape)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
