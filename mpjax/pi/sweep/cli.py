"""``mpjax pi sweep``: the command line of :func:`mpjax.pi.sweep.run_sweep`."""

from __future__ import annotations

from mpjax.errors import require
from mpjax.pi.sweep.spec import load_spec, parse_axis_arg, parse_set_arg, smoke_spec


def register_sweep(pi_subparsers) -> None:
    """Add ``mpjax pi sweep`` to the ``mpjax pi`` sub-parsers (from mpjax.pi.cli)."""
    parser = pi_subparsers.add_parser(
        "sweep",
        help="train a grid of PI configurations as one compiled, sharded program",
        description=(
            "Train every configuration of a sweep spec (TOML and/or --axis) as one "
            "jitted, vmapped program sharded over all visible devices. Writes "
            "SWEEP_DIR/runs/NAME/ per configuration and SWEEP_DIR/sweep.csv."
        ),
    )
    parser.add_argument(
        "spec", nargs="?", default=None, help="sweep spec TOML (optional)"
    )
    parser.add_argument("--out", required=True, help="sweep directory")
    parser.add_argument(
        "--axis",
        action="append",
        default=[],
        metavar="NAME=V1,V2",
        help="add/replace a sweep axis (variant, seed, alpha, tau_s, threshold_init, "
        "surrogate_slope, learning_rate, weight_decay|lambda_pi, n_hidden, n_place)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a setting (steps, batch_size, chunk_steps, ...) or a base "
        "axis value",
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="training steps per config"
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue a stopped sweep"
    )
    parser.add_argument(
        "--devices", type=int, default=None, help="devices to shard over"
    )
    parser.add_argument(
        "--config-group",
        type=int,
        default=None,
        metavar="N",
        help="run the program on N configurations at a time (bounds device memory)",
    )
    parser.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop before exceeding this training time (resumable with --resume)",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="CPU check: hidden 256/128 -> 16/8, cells 400..3600 -> 9..36, 40 steps "
        "in chunks of 20, batch 16",
    )
    parser.set_defaults(func=_sweep_command)


def _sweep_command(args) -> int:
    axes = [parse_axis_arg(a) for a in args.axis]
    sets = [parse_set_arg(s) for s in args.set]
    if args.steps is not None:
        require(args.steps >= 1, f"--steps must be >= 1, got {args.steps}")
        sets.append(("steps", str(args.steps)))
    spec = load_spec(args.spec, axes=axes, sets=sets)
    if args.smoke:
        spec = smoke_spec(spec)
    if args.time_budget is not None:
        require(
            args.time_budget >= 0,
            f"--time-budget must be >= 0 seconds, got {args.time_budget}",
        )
    from mpjax.pi.sweep import run_sweep  # JAX only once the command runs

    result = run_sweep(
        spec,
        args.out,
        resume=args.resume,
        n_devices=args.devices,
        time_budget_s=args.time_budget,
        config_group=args.config_group,
    )
    print(
        f"sweep: {result.plan.n_configs} configurations, {result.steps} steps "
        f"-> {args.out}"
    )
    if result.evals:
        at, values = result.evals[-1]
        print(f"| config | test error (cm) @ {at} |")
        print("| --- | --- |")
        for i, name in enumerate(result.names):
            print(f"| {name} | {float(values['error_cm'][i]):.2f} |")
    return 0
