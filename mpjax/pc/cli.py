"""``mpjax pc train`` and ``mpjax pc eval``.

Configuration precedence (later wins): defaults of :class:`mpjax.pc.config.TrainConfig`
-> ``--recipe`` -> ``--smoke`` -> ``--config FILE.toml`` (top-level keys are
``TrainConfig`` fields; tables ``[model]``, ``[model.encoder]``, ``[constraint]``) ->
explicit flags (:func:`mpjax.pc.config.build`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from mpjax.errors import require


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "pc",
        help="predictive-coding cognitive maps: train, eval",
        description="Predictive-coding cognitive maps with self-motion constraints.",
    )
    sub = parser.add_subparsers(dest="pc_command", metavar="SUBCOMMAND")
    sub.required = True

    tr = sub.add_parser("train", help="train a PC model on a dataset directory")
    tr.add_argument(
        "--data", required=True, help="dataset directory (mpjax data generate)"
    )
    tr.add_argument("--out", required=True, help="run directory to write / resume")
    tr.add_argument(
        "--constraint",
        default=None,
        help="none | velocity | rate-pi | brain-pi | oracle | oracle-absolute "
        "(default none)",
    )
    tr.add_argument("--pi", default=None, help="PI run directory (rate-pi / brain-pi)")
    tr.add_argument("--geo-loss", default=None, help="kl | mse | mse-grid (default kl)")
    tr.add_argument(
        "--lambda",
        dest="lambda_geo",
        type=float,
        default=None,
        help="constraint strength lambda (default 0.2)",
    )
    tr.add_argument("--recipe", default="simulation", help="simulation | real")
    tr.add_argument("--config", default=None, help="TOML file with further settings")
    tr.add_argument("--epochs", type=int, default=None)
    tr.add_argument("--max-steps", type=int, default=None)
    tr.add_argument("--batch-size", type=int, default=None)
    tr.add_argument("--seed", type=int, default=None)
    tr.add_argument(
        "--velocity-scale",
        type=float,
        default=None,
        help="robot metres -> PI arena units (default 1)",
    )
    tr.add_argument(
        "--smoke", action="store_true", help="tiny model, a few steps (CPU)"
    )
    tr.add_argument("--no-resume", action="store_true", help="start afresh")
    tr.add_argument("--no-progress", action="store_true")
    tr.add_argument("--eval", action="store_true", help="run `pc eval` when done")
    tr.set_defaults(func=_train)

    ev = sub.add_parser("eval", help="evaluate a run: eval.json + figures")
    ev.add_argument("run", help="run directory")
    ev.add_argument("--data", default=None, help="dataset (default: the training one)")
    ev.add_argument("--ks", default=None, help="comma-separated neighbourhood sizes")
    ev.add_argument("--max-frames", type=int, default=None)
    ev.add_argument("--smoke", action="store_true", help="few frames, short probe")
    ev.add_argument("--no-figures", action="store_true")
    ev.set_defaults(func=_eval)


def build_config(args: argparse.Namespace):
    """The :class:`~mpjax.pc.config.TrainConfig` of ``mpjax pc train`` arguments
    (:func:`mpjax.pc.config.build`, the builder the experiments use)."""
    from mpjax.pc import config

    return config.build(
        args.data,
        recipe=args.recipe,
        smoke=args.smoke,
        toml=args.config,
        constraint=args.constraint,
        pi=args.pi,
        velocity_scale=args.velocity_scale,
        geo_loss=args.geo_loss,
        lambda_geo=args.lambda_geo,
        epochs=args.epochs,
        max_steps=args.max_steps,
        batch_size=args.batch_size,
        seed=args.seed,
    )


def _train(args) -> int:
    from mpjax.pc import train as train_lib

    cfg = build_config(args)

    summary = train_lib.train(
        cfg,
        args.data,
        args.out,
        resume=not args.no_resume,
        progress=not args.no_progress,
    )
    print(json.dumps({"run": args.out, **summary}, default=float))
    if args.eval:
        from mpjax.pc import evaluate

        evaluate.evaluate(args.out, cfg=_eval_config(args.smoke, None, None, False))
    return 0


def _eval_config(smoke: bool, ks, max_frames, no_figures: bool):
    from mpjax.pc import evaluate

    cfg = evaluate.smoke_config() if smoke else evaluate.EvalConfig()
    if ks:
        try:
            values = tuple(int(k) for k in ks.split(",") if k.strip())
        except ValueError:
            require(False, f"--ks must be comma-separated integers, got {ks!r}")
        require(
            bool(values) and all(k >= 1 for k in values),
            f"--ks values must be >= 1, got {ks!r}",
        )
        cfg = dataclasses.replace(cfg, ks=values)
    if max_frames is not None:
        require(max_frames >= 4, f"--max-frames must be >= 4, got {max_frames}")
        cfg = dataclasses.replace(cfg, max_frames=max_frames)
    if no_figures:
        cfg = dataclasses.replace(cfg, figures=False)
    return cfg


def _eval(args) -> int:
    cfg = _eval_config(args.smoke, args.ks, args.max_frames, args.no_figures)
    from mpjax.pc import evaluate

    evaluate.evaluate(args.run, args.data, cfg)
    return 0
