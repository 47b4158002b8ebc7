"""``mpjax pi train | eval | sweep`` (``sweep``'s parser: :mod:`mpjax.pi.sweep.cli`).

Option precedence: defaults < ``--smoke`` sizes < ``--config`` TOML (tables ``[train]``,
``[model]``, ``[trajectory]``) < ``--set section.key=value`` < named options.
"""

from __future__ import annotations

import argparse

from mpjax.errors import UserError, require
from mpjax.pi.sweep.cli import register_sweep

# named option -> (section, field)
TRAIN_OPTIONS = {
    "variant": ("train", "variant"),
    "hidden": ("model", "n_hidden"),
    "place_cells": ("model", "n_place"),
    "steps": ("train", "steps"),
    "batch": ("train", "batch_size"),
    "seed": ("train", "seed"),
    "chunk_steps": ("train", "chunk_steps"),
    "checkpoint_every": ("train", "checkpoint_every"),
    "alpha": ("train", "alpha"),
    "tau_s": ("train", "tau_s"),
    "threshold_init": ("train", "threshold_init"),
    "surrogate_slope": ("train", "surrogate_slope"),
    "lr": ("train", "learning_rate"),
    "weight_decay": ("train", "weight_decay"),
    "surrogate": ("model", "surrogate"),
    "unroll": ("model", "unroll"),
    "decoder_dtype": ("model", "decoder_dtype"),
    "gradient": ("model", "gradient"),
}
SMOKE_TRAIN = {
    "train": {"steps": 200, "batch_size": 32, "chunk_steps": 50, "checkpoint_every": 1},
    "model": {"n_hidden": 32, "n_place": 144},
}


def _parse_set(items: list[str]) -> dict:
    out: dict = {}
    for item in items:
        require("=" in item, f"--set expects section.key=value, got {item!r}")
        name, value = item.split("=", 1)
        require("." in name, f"--set expects section.key=value, got {item!r}")
        section, key = name.split(".", 1)
        require(
            section in ("train", "model", "trajectory"),
            f"unknown config section {section!r} in --set {item!r} "
            "(known: train, model, trajectory)",
        )
        out.setdefault(section, {})[key] = value
    return out


def build_run_config(args: argparse.Namespace):
    """The :class:`~mpjax.pi.train.RunConfig` of parsed ``pi train`` options."""
    from mpjax.config import from_dict, read_toml
    from mpjax.pi.train import RunConfig

    layers: list[dict] = []
    if args.smoke:
        layers.append(SMOKE_TRAIN)
    if args.config:
        data = read_toml(args.config)
        unknown = set(data) - {"train", "model", "trajectory"}
        require(
            not unknown,
            f"unknown config table(s) {sorted(unknown)} in {args.config} "
            "(known: train, model, trajectory)",
        )
        layers.append(data)
    layers.append(_parse_set(args.set))
    named: dict = {}
    for option, (section, field) in TRAIN_OPTIONS.items():
        value = getattr(args, option)
        if value is not None:
            named.setdefault(section, {})[field] = value
    if args.unroll is not None:  # the recurrence and the trajectory generator alike
        named.setdefault("trajectory", {})["unroll"] = args.unroll
    layers.append(named)
    run = RunConfig()
    for layer in layers:
        run = from_dict(RunConfig, layer, base=run)
    return run


def _train(args: argparse.Namespace) -> int:
    run = build_run_config(args)
    from mpjax.pi.train import train_run, validate_run_config

    validate_run_config(run)
    matched = None
    if getattr(args, "match_motion", None):
        run, matched = _match_motion(run, args.match_motion)
        validate_run_config(run)
    _, rows = train_run(
        run, args.out, resume=args.resume, progress=not args.no_progress
    )
    if matched is not None:
        from mpjax.pi.motion_match import record_motion_match

        record_motion_match(args.out, matched)
    if rows:
        last = rows[-1]
        print(
            f"{run.train.variant}: step {last['step']}  loss {last['loss']:.4f}  "
            f"KL {last['kl']:.4f}  error {last['error_cm']:.2f} cm  "
            f"spike rate {last['spike_rate']:.3f}  -> {args.out}"
        )
    return 0


def _match_motion(run, data_dirs):
    """``run`` with its trajectory matched to the datasets' motion (dt, speed_scale,
    turn_mean, turn_std) and the record of what was measured."""
    import dataclasses

    from mpjax.pi.motion_match import matched_trajectory

    trajectory, record = matched_trajectory(run.trajectory, data_dirs)
    m = record["measured"]
    print(
        f"matched motion of {', '.join(map(str, data_dirs))}: mean speed "
        f"{m['speed_mean']:.3f} m/s, turn rate median {m['turn_median']:.2f}, robust "
        f"sd {m['turn_robust_std']:.2f} rad/s, dt {m['dt']:.3f} s -> speed_scale "
        f"{trajectory.speed_scale:.4f}, turn_std {trajectory.turn_std:.3f}"
    )
    return dataclasses.replace(run, trajectory=trajectory), record


def _eval_zero_shot(args: argparse.Namespace) -> int:
    """``mpjax pi eval RUN_DIR --data DATA``: zero-shot error on a robot dataset."""
    from pathlib import Path

    from mpjax.io import atomic_write_json
    from mpjax.pi.zero_shot import ZeroShotSettings, evaluate_dataset

    settings = ZeroShotSettings(
        steps=args.window_steps,
        stride=args.stride,
        max_windows=args.windows,
        velocity_scale=args.velocity_scale,
        n_place=args.place_cells,
        seed=args.seed or 0,
    )
    settings.validate()
    result = evaluate_dataset(args.run_dir, args.data, settings)
    out = Path(args.run_dir) / f"zero_shot_{Path(args.data).resolve().name}.json"
    atomic_write_json(out, result)
    mean, zero = result["mean_cm"], result["zero_mean_cm"]
    marks = sorted({1, min(9, len(mean)), min(20, len(mean)), len(mean)})
    cells = ", ".join(f"step {t}: {mean[t - 1]:.1f} ({zero[t - 1]:.1f})" for t in marks)
    print(
        f"{result['scene'] or args.data}: zero-shot error cm (constant start) over "
        f"{result['n_windows']} windows: {cells}  -> {out}"
    )
    return 0


def _eval(args: argparse.Namespace) -> int:
    import dataclasses

    if getattr(args, "data", None) is not None:
        return _eval_zero_shot(args)

    from mpjax.pi.evaluate import EvalSettings, evaluate_run

    settings = EvalSettings()
    if args.smoke:
        settings = dataclasses.replace(
            settings,
            n_trajectories=200,
            ratemap_trajectories=1000,
            batch_size=200,
            bins=16,
        )
    changes = {
        "n_trajectories": args.trajectories,
        "ratemap_samples_per_bin": args.samples_per_bin,
        "ratemap_trajectories": (  # --samples-per-bin overrides --smoke's count
            0
            if args.samples_per_bin is not None and args.ratemap_trajectories is None
            else args.ratemap_trajectories
        ),
        "bins": args.bins,
        "seed": args.seed,
    }
    settings = dataclasses.replace(
        settings, **{k: v for k, v in changes.items() if v is not None}
    )
    settings.validate()
    result = evaluate_run(args.run_dir, settings)
    line = (
        f"{result['variant']} step {result['step']}: "
        f"test error {result['error_cm']:.2f} cm "
        f"(decoding floor {result['decoding_floor_cm']:.2f} cm)"
    )
    if "gridness_hexagonal_mean" in result:
        line += (
            f", hexagonal gridness mean {result['gridness_hexagonal_mean']:.3f} "
            f"(max {result['gridness_hexagonal_max']:.3f}), square mean "
            f"{result['gridness_square_mean']:.3f}"
        )
    if "ratemap_samples_per_bin" in result:
        line += f", {result['ratemap_samples_per_bin']:.0f} samples per ratemap bin"
    print(line + f"  -> {args.run_dir}/eval.json")
    return 0


def register(subparsers) -> None:
    """Add ``mpjax pi`` with ``train``, ``eval`` and ``sweep``."""
    pi = subparsers.add_parser("pi", help="path-integration pretraining and evaluation")
    pi_sub = pi.add_subparsers(dest="pi_command", metavar="PI_COMMAND")
    pi_sub.required = True

    train = pi_sub.add_parser(
        "train",
        help="pretrain one PI model on simulated rodent trajectories",
        description="Pretrain a PI variant (paper Methods, Supp. Table 4). Writes "
        "RUN_DIR/config.json, metrics.csv and checkpoint.npz; --resume continues "
        "bit-for-bit.",
    )
    train.add_argument("--out", required=True, help="run directory RUN_DIR")
    train.add_argument("--config", help="TOML file with [train], [model], [trajectory]")
    train.add_argument(
        "--variant", help="rate | spike | spike-lt | spike-am | brain (default brain)"
    )
    train.add_argument("--hidden", type=int, help="hidden units n_g (default 256)")
    train.add_argument(
        "--place-cells",
        type=int,
        help="place cells n_p, a perfect square on the lattice layout (default 3600)",
    )
    train.add_argument("--steps", type=int, help="training steps (default 500000)")
    train.add_argument("--batch", type=int, help="trajectories per step (default 200)")
    train.add_argument("--seed", type=int, help="run seed (default 0)")
    train.add_argument("--chunk-steps", type=int, help="steps per jitted chunk (500)")
    train.add_argument(
        "--checkpoint-every", type=int, help="chunks between checkpoints"
    )
    train.add_argument("--alpha", type=float, help="latent integration factor")
    train.add_argument("--tau-s", type=float, help="somatic decay factor")
    train.add_argument("--threshold-init", type=float, help="initial spike threshold")
    train.add_argument("--surrogate-slope", type=float, help="surrogate slope beta")
    train.add_argument("--lr", type=float, help="Adam learning rate")
    train.add_argument("--weight-decay", type=float, help="lambda_PI on ||W_rec||^2")
    train.add_argument("--surrogate", help="fast_sigmoid | triangle | arctan")
    train.add_argument(
        "--unroll", type=int, help="scan unroll of recurrence + trajectories (GPU: 20)"
    )
    train.add_argument("--decoder-dtype", help="float32 | bfloat16")
    train.add_argument(
        "--gradient", help="fused (hand-written VJPs, default) | autodiff (reference)"
    )
    train.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="any config field, e.g. trajectory.border=0.05 or model.sigma1=0.05",
    )
    train.add_argument(
        "--match-motion",
        nargs="+",
        metavar="DATASET",
        help="set trajectory dt, speed_scale, turn_mean and turn_std from the pooled "
        "motion of these robot datasets (recorded in config.json as motion_match)",
    )
    train.add_argument("--resume", action="store_true", help="continue RUN_DIR")
    train.add_argument(
        "--smoke",
        action="store_true",
        help="tiny sizes (hidden 32, 144 cells, 200 steps)",
    )
    train.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    train.set_defaults(func=_train)

    ev = pi_sub.add_parser(
        "eval",
        help="test error, ratemaps, gridness and figures of a trained run",
        description="Evaluate RUN_DIR: writes eval.json, ratemaps.png, "
        "trajectories.png, "
        "training.png and ratemaps.npz into it.",
    )
    ev.add_argument("run_dir", help="run directory written by `mpjax pi train`")
    ev.add_argument("--trajectories", type=int, help="test trajectories (2000)")
    ev.add_argument(
        "--samples-per-bin",
        type=int,
        help="mean positions each ratemap bin averages (500, the reference "
        "analysis's); sets the ratemap trajectories",
    )
    ev.add_argument(
        "--ratemap-trajectories",
        type=int,
        help="a fixed number of ratemap trajectories instead",
    )
    ev.add_argument("--bins", type=int, help="ratemap bins per side (32)")
    ev.add_argument("--seed", type=int, help="test seed (12345)")
    ev.add_argument("--smoke", action="store_true", help="small evaluation")
    ev.add_argument(
        "--data",
        metavar="DATASET",
        help="instead: zero-shot error on a robot dataset's velocity windows, fed as "
        "the PC constraint feeds them (writes RUN_DIR/zero_shot_<DATASET>.json)",
    )
    ev.add_argument(
        "--window-steps", type=int, default=40, help="steps per window (--data; 40)"
    )
    ev.add_argument("--windows", type=int, help="at most this many windows (--data)")
    ev.add_argument(
        "--stride", type=int, help="frames between windows (--data; steps + 1)"
    )
    ev.add_argument(
        "--velocity-scale",
        type=float,
        default=1.0,
        help="robot metres -> PI units, as the constraint's (--data; 1)",
    )
    ev.add_argument(
        "--place-cells", type=int, help="place cells the run must have (--data)"
    )
    ev.set_defaults(func=_eval)

    register_sweep(pi_sub)


__all__ = ["register", "build_run_config", "UserError"]
