"""The discrete settings of :class:`mpjax.pi.model.PIConfig` and their allowed values.

Jax-free, so that command-line parsers (``experiments/``, ``benchmarks/``) can offer
the same choices the config validates without importing JAX before their own flags
are set.
"""

import argparse

GRADIENTS = ("fused", "autodiff")
LOSS_REDUCTIONS = ("separate", "online", "lattice", "window", "window-two-pass", "auto")
RECURRENCES = ("scan", "scan-barrier", "pallas", "auto")
LOSS_KERNELS = ("xla", "pallas")


def add_kernel_arguments(parser) -> None:
    """``--recurrence``, ``--loss-reduction``, ``--loss-kernel``, ``--loss-fence`` and
    ``--time-major`` (the kernel choices of :class:`mpjax.pi.model.PIConfig`, with
    its defaults) on an ``argparse`` parser: the one definition the experiment and
    benchmark command lines share."""
    parser.add_argument(
        "--recurrence",
        default="auto",
        choices=RECURRENCES,
        help="PIConfig.recurrence (auto: scan-barrier on a GPU, measured fastest, "
        "else scan; pallas: persistent recurrence kernels)",
    )
    parser.add_argument(
        "--loss-reduction",
        default="auto",
        choices=LOSS_REDUCTIONS,
        help="PIConfig.loss_reduction (auto: window on a GPU, measured fastest "
        "there, lattice over an arena under 1.2 m; else separate; lattice: "
        "closed-form normalisers, one pass; window: the code on each position's "
        "window of cells, one pass for the log-sum-exp; window-two-pass: the same "
        "with the log-sum-exp as a maximum then a sum of exp)",
    )
    parser.add_argument(
        "--loss-kernel",
        default="xla",
        choices=LOSS_KERNELS,
        help="PIConfig.loss_kernel (pallas: decoder + loss kernels, no stored logits)",
    )
    parser.add_argument(
        "--loss-fence",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="PIConfig.loss_fence (default on: the loss backward rebuilds the place "
        "code behind a barrier instead of sharing the forward's)",
    )
    parser.add_argument(
        "--time-major",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="PIConfig.time_major (default off: on, the training loss decodes the "
        "recurrence's time-major states, no transposes)",
    )
