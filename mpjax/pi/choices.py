"""The discrete settings of :class:`mpjax.pi.model.PIConfig` and the PI variants
(:func:`mpjax.pi.model.hparams_for_variant`), with their allowed values.

Jax-free, so that command-line parsers can offer the same choices the config
validates without importing JAX before their own flags are set.
"""

GRADIENTS = ("fused", "autodiff")
LOSS_REDUCTIONS = ("auto", "separate", "window")
INIT_DISTRIBUTIONS = ("normal", "uniform")
# the five recurrent cells of the paper, as variant names
VARIANTS = ("rate", "spike", "spike-lt", "spike-am", "brain")
