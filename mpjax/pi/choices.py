"""The discrete settings of :class:`mpjax.pi.model.PIConfig` and their allowed values.

Jax-free, so that command-line parsers (``experiments/``, ``benchmarks/``) can offer
the same choices the config validates without importing JAX before their own flags
are set.
"""

GRADIENTS = ("fused", "autodiff")
LOSS_REDUCTIONS = ("separate", "online", "lattice", "auto")
RECURRENCES = ("scan", "scan-barrier", "pallas", "auto")
LOSS_KERNELS = ("xla", "pallas")
