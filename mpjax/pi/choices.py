"""The discrete settings of :class:`mpjax.pi.model.PIConfig` and their allowed values.

Jax-free, so that command-line parsers can offer the same choices the config
validates without importing JAX before their own flags are set.
"""

GRADIENTS = ("fused", "autodiff")
LOSS_REDUCTIONS = ("auto", "separate", "window")
INIT_DISTRIBUTIONS = ("normal", "uniform")
