"""Inverted dropout: keep rate, scaling and eval identity."""

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.nn import dropout


def _key(seed):
    """RBG keys: their RNG compiles in a fraction of threefry's time on a busy CPU."""
    return jax.random.key(seed, impl="rbg")


def test_dropout_scaling_and_eval_identity():
    x = jnp.ones((20000,))
    y = dropout.dropout(_key(0), x, 0.25, train=True)
    kept = np.asarray(y) > 0
    assert abs(kept.mean() - 0.75) < 0.02
    np.testing.assert_allclose(np.asarray(y)[kept], 1 / 0.75, rtol=1e-6)
    assert dropout.dropout(_key(1), x, 0.25, train=False) is x
