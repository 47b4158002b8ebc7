"""The PI training-step setup shared by ``pi_parts.py`` and ``profile_pi.py``.

Importable as ``_pi_step``: a script's own folder is on ``sys.path`` when it runs as
``python benchmarks/NAME.py``.
"""

import argparse


def add_step_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the step under test (paper sizes by default; ``--smoke`` is tiny)."""
    parser.add_argument("--smoke", action="store_true", help="tiny CPU sizes")
    parser.add_argument("--variant", default="brain")
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--place-cells", type=int, default=3600)
    parser.add_argument("--batch", type=int, default=200)
    parser.add_argument("--unroll", type=int, default=20)
    from mpjax.pi.choices import GRADIENTS, add_kernel_arguments

    parser.add_argument("--gradient", default="fused", choices=GRADIENTS)
    parser.add_argument(
        "--decoder-dtype", default="float32", choices=("float32", "bfloat16")
    )
    add_kernel_arguments(parser)


def step_setup(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """``(cfg, traj_cfg, hparams)`` of the parsed options (``--smoke``: hidden 32, 144
    cells, batch 16); a non-positive size is a parser error naming the option."""
    if args.smoke:
        args.hidden, args.place_cells, args.batch = 32, 144, 16
    for name in ("hidden", "place_cells", "batch", "unroll"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")

    from mpjax.errors import UserError
    from mpjax.motion import TrajectoryConfig
    from mpjax.pi import model
    from mpjax.pi.model import PIConfig

    cfg = PIConfig(
        n_hidden=args.hidden,
        n_place=args.place_cells,
        unroll=args.unroll,
        gradient=args.gradient,
        decoder_dtype=args.decoder_dtype,
        loss_reduction=args.loss_reduction,
        recurrence=args.recurrence,
        loss_kernel=args.loss_kernel,
        loss_fence=args.loss_fence,
        time_major=args.time_major,
    )
    try:
        model.validate_config(cfg)
        hparams = model.hparams_for_variant(args.variant, cfg)
    except UserError as err:
        parser.error(str(err))
    return cfg, TrajectoryConfig(unroll=args.unroll), hparams
