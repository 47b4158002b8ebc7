"""Benchmark: a PI sweep as one vmapped program vs the same configurations one by one.

    python -m benchmarks.pi_sweep                  # 1, 8, 32, 64 configs at 256 / 3600
    python -m benchmarks.pi_sweep --sizes 64 --decoder-dtype bfloat16 --no-sequential
    python -m benchmarks.pi_sweep --sizes none --study   # the PI study's programs
    python -m benchmarks.pi_sweep --smoke          # seconds on CPU

For each sweep size, on ONE device: the ``mpjax.pi.sweep`` program (one call per chunk
for all configurations; trajectories and place-code targets drawn once per (seed,
place-cell count) group, 8 configurations per seed as in the study), and as the
baseline of the same run ``mpjax.pi.step.make_train_chunk`` for each configuration one
after another. Compile time apart from steady state (median of ``--repeats`` chunks
after ``block_until_ready``); configuration-steps/s; the analytic matmul FLOP/s as a
fraction of a large float32 matmul measured in the same run. ``--study`` times the PI
study's programs (31 configurations x 3 seeds, one program per (hidden, cells) shape)
and projects the study's training time at 500k steps from the measured rates.
"""

from __future__ import annotations

import argparse
import math
import sys

from benchmarks._timing import compile_timed, device_line, median_time

STUDY_SEEDS = 3
STUDY_STEPS = 500_000
VARIANT_CYCLE = ("brain", "rate", "spike", "spike-lt", "spike-am")
EXTRA_ALPHAS = (0.1, 0.3, 0.7)  # brain-inspired repeats: the default alpha is 0.5


def study_configs() -> list[dict]:
    """The PI study's 31 configurations: Fig. 4's grid (rate, spike and brain at 2
    hidden sizes x 4 cell counts), Fig. 3's other two variants at 256 / 3600 and
    Supp. Fig. 2's other alphas of the brain-inspired variant."""
    grid = [
        {"variant": variant, "n_hidden": hidden, "n_place": cells}
        for hidden in (256, 128)
        for cells in (3600, 400, 900, 1600)
        for variant in ("rate", "spike", "brain")
    ]
    fig3 = [
        {"variant": variant, "n_hidden": 256, "n_place": 3600}
        for variant in ("spike-lt", "spike-am")
    ]
    alphas = [
        {"variant": "brain", "n_hidden": 256, "n_place": 3600, "alpha": alpha}
        for alpha in (0.1, 0.3, 0.7, 0.8, 0.9)
    ]
    return grid + fig3 + alphas


def study_programs(smoke: bool) -> dict[tuple[int, int], list[dict]]:
    """The study's trainings (configurations x seeds) grouped into one program per
    ``(n_hidden, n_place)`` shape. ``smoke``: hidden sizes / 8, lattice sides / 5,
    and only the two smallest programs."""
    programs: dict[tuple[int, int], list[dict]] = {}
    for config in study_configs():
        if smoke:
            side = math.isqrt(config["n_place"]) // 5
            config = dict(config, n_hidden=config["n_hidden"] // 8, n_place=side**2)
        shape = (config["n_hidden"], config["n_place"])
        for seed in range(STUDY_SEEDS):
            programs.setdefault(shape, []).append(dict(config, seed=seed))
    if smoke:
        programs = dict(sorted(programs.items())[:2])
    return programs


def matmul_peak(n: int, repeats: int) -> float:
    """FLOP/s of an ``[n, n] @ [n, n]`` float32 matmul (JAX default precision)."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, b).block_until_ready()
    return 2.0 * n**3 / median_time(lambda: f(a, b).block_until_ready(), repeats)


def step_flops(n_hidden: int, n_place: int, batch: int, steps: int) -> float:
    """Matmul FLOPs of one training step: the forward's, x 3 (two backward matmuls)."""
    forward = (
        2
        * batch
        * (
            n_place * n_hidden  # encoder on the start code
            + steps * (2 + n_hidden) * n_hidden  # input and recurrent weights
            + steps * n_hidden * n_place  # decoder
        )
    )
    return 3.0 * forward


def sweep_spec(configs: list[dict], args):
    """The sweep spec of ``configs`` with the benchmark's settings (one chunk)."""
    from mpjax.pi.sweep.spec import build_spec

    return build_spec(
        {
            "settings": {
                "steps": args.chunk,
                "chunk_steps": args.chunk,
                "batch_size": args.batch,
                "model": {"decoder_dtype": args.decoder_dtype, "unroll": args.unroll},
                "trajectory": {"unroll": args.unroll, "n_steps": args.steps},
            },
            "configs": configs,
        }
    )


def mixed_configs(n_configs: int, args) -> list[dict]:
    """``n_configs`` distinct configurations, 8 per seed as in the study: the five
    variants, then brain-inspired at three more alphas (Supp. Fig. 2)."""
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
    return configs


def bench_vmapped(spec, args) -> dict:
    import jax

    from mpjax.pi import sweep

    plan = sweep.plan_sweep(spec, n_devices=1)
    carry = sweep.init_sweep_carry(plan)
    program = sweep.make_train_program(plan)
    compiled, compile_s = compile_timed(program, carry, plan.hparams)
    state = {"carry": carry}

    def run():
        state["carry"], _ = compiled(state["carry"], plan.hparams)
        jax.block_until_ready(state["carry"])

    run()  # warm-up
    chunk_s = median_time(run, args.repeats)
    n_configs = len(spec.configs)
    return {
        "compile_s": compile_s,
        "chunk_s": chunk_s,
        "config_steps_per_s": n_configs * args.chunk / chunk_s,
    }


def bench_sequential(spec, args) -> dict:
    import jax

    from mpjax.pi import step, sweep, train

    plan = sweep.plan_sweep(spec, n_devices=1)
    chunk = step.make_train_chunk(plan.cfg, plan.traj_cfg, args.batch, args.chunk)
    states, keys = [], []
    for i, config in enumerate(plan.spec.configs):
        init_key, data_key = train.run_keys(config["seed"])
        states.append(
            step.init_train_state(init_key, plan.own_cfgs[i], plan.own_hparams[i])
        )
        keys.append(data_key)
    compiled, compile_s = compile_timed(chunk, states[0], keys[0], plan.own_hparams[0])

    def run():
        for i in range(len(states)):
            states[i], _ = compiled(states[i], keys[i], plan.own_hparams[i])
        jax.block_until_ready(states)

    run()  # warm-up
    chunk_s = median_time(run, args.repeats)
    return {
        "compile_s": compile_s,
        "chunk_s": chunk_s,
        "config_steps_per_s": len(states) * args.chunk / chunk_s,
    }


def print_sizes(args, peak: float) -> None:
    flops = step_flops(args.hidden, args.cells, args.batch, args.steps)
    print(
        "| configs | mode | compile (s) | chunk (s) | config-steps/s | speed-up "
        "| matmul TFLOP/s | of the matmul peak |"
    )
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in args.sizes:
        spec = sweep_spec(mixed_configs(n, args), args)
        rows = [("vmapped sweep", bench_vmapped(spec, args))]
        if not args.no_sequential:
            rows.append(("one after another", bench_sequential(spec, args)))
        base = rows[-1][1]["config_steps_per_s"] if len(rows) > 1 else None
        for mode, r in rows:
            rate = r["config_steps_per_s"]
            speed = f"{rate / base:.2f}x" if base else "n/a"
            print(
                f"| {n} | {mode} | {r['compile_s']:.1f} | {r['chunk_s']:.4f} "
                f"| {rate:,.0f} | {speed} | {rate * flops / 1e12:.1f} "
                f"| {rate * flops / peak:.1%} |",
                flush=True,
            )


def print_study(args) -> None:
    """Time each of the study's programs; print them and the projected study time:
    the sum over programs of trainings x 500k steps at the measured rate, plus
    compile."""
    programs = study_programs(args.smoke)
    trainings = sum(len(group) for group in programs.values())
    print(
        f"\nThe PI study's {trainings} trainings ({STUDY_SEEDS} seeds) as "
        f"{len(programs)} sweep programs, one per shape:\n"
    )
    print(
        "| hidden / cells | trainings | compile (s) | chunk (s) | config-steps/s "
        f"| hours at {STUDY_STEPS:,} steps |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    total_s = 0.0
    for (hidden, cells), group in sorted(programs.items(), reverse=True):
        r = bench_vmapped(sweep_spec(group, args), args)
        train_s = len(group) * STUDY_STEPS / r["config_steps_per_s"]
        total_s += train_s + r["compile_s"]
        print(
            f"| {hidden} / {cells} | {len(group)} | {r['compile_s']:.1f} "
            f"| {r['chunk_s']:.4f} | {r['config_steps_per_s']:,.0f} "
            f"| {train_s / 3600:.2f} |",
            flush=True,
        )
    print(
        f"\nProjected PI study training: {total_s / 3600:.2f} device-hours "
        "(+ evaluation)."
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.pi_sweep", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--smoke", action="store_true", help="tiny CPU sizes")
    p.add_argument("--sizes", default=None, help="sweep sizes (default 1,8,32,64)")
    p.add_argument("--hidden", type=int, default=None, help="default 256")
    p.add_argument("--cells", type=int, default=None, help="default 3600")
    p.add_argument("--batch", type=int, default=None, help="default 200")
    p.add_argument("--steps", type=int, default=20, help="trajectory length T")
    p.add_argument("--chunk", type=int, default=None, help="steps per call (100)")
    p.add_argument("--repeats", type=int, default=None, help="default 3")
    p.add_argument("--unroll", type=int, default=20, help="lax.scan unroll")
    p.add_argument(
        "--decoder-dtype", default="float32", choices=("float32", "bfloat16")
    )
    p.add_argument("--no-sequential", action="store_true", help="skip the baseline")
    p.add_argument(
        "--study", action="store_true", help="also time the PI study's programs"
    )
    args = p.parse_args(argv)
    full = not args.smoke
    try:
        args.sizes = [
            int(s)
            for s in (args.sizes or ("1,8,32,64" if full else "2")).split(",")
            if s not in ("", "0", "none")
        ]
    except ValueError:
        p.error(f"--sizes: expected a comma list of integers, got {args.sizes!r}")
    args.hidden = args.hidden or (256 if full else 16)
    args.cells = args.cells or (3600 if full else 36)
    args.batch = args.batch or (200 if full else 8)
    args.chunk = args.chunk or (100 if full else 4)
    args.repeats = args.repeats or (3 if full else 2)
    if args.smoke:
        args.steps, args.unroll = 5, 1
    for name in ("hidden", "batch", "steps", "chunk", "repeats", "unroll"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1")
    if any(n < 0 for n in args.sizes):
        p.error(f"--sizes must be >= 0, got {args.sizes}")
    if math.isqrt(args.cells) ** 2 != args.cells:
        p.error(f"--cells must be a perfect square, got {args.cells}")

    peak = matmul_peak(8192 if full else 256, args.repeats)
    print(
        f"PI sweep on {device_line()}: hidden {args.hidden}, cells {args.cells}, "
        f"batch {args.batch}, T {args.steps}, chunk {args.chunk} steps, unroll "
        f"{args.unroll}, float32 with decoder {args.decoder_dtype}, median of "
        f"{args.repeats}; float32 matmul peak measured {peak / 1e12:.2f} TFLOP/s"
        f"{' (smoke)' if args.smoke else ''}\n"
    )
    if args.sizes:
        print_sizes(args, peak)
    if args.study:
        print_study(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
