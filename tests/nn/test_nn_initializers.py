"""PyTorch-default init bounds of dense and conv specs, drawn by one ``materialize``."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.nn import conv, dense, initializers


def _key(seed):
    """RBG keys: their RNG compiles in a fraction of threefry's time on a busy CPU."""
    return jax.random.key(seed, impl="rbg")


def test_torch_default_init_bounds():
    specs = (  # one materialize: two flat RNG draws for all four layers
        dense.dense_spec(50, 7),
        conv.conv2d_spec(8, 16, 3),
        conv.conv_transpose2d_spec(16, 8, 3),
        conv.conv2d_spec(64, 128, 3, init="kaiming_normal_fan_out"),
    )
    all_inits = jax.jit(functools.partial(initializers.materialize, tree=specs))
    dense_p, conv_p, tconv_p, normal_p = all_inits(_key(0))
    bound = 1 / np.sqrt(50)
    for leaf in (dense_p["w"], dense_p["b"]):
        assert 0.9 * bound < float(jnp.max(jnp.abs(leaf))) <= bound
    # conv: fan_in = kh * kw * in; conv-transpose: fan_in = kh * kw * out (as PyTorch).
    for leaf in (conv_p["w"], tconv_p["w"]):
        assert 0.95 / np.sqrt(72) < float(jnp.max(jnp.abs(leaf))) <= 1 / np.sqrt(72)
    assert tconv_p["w"].shape == (3, 3, 16, 8)
    np.testing.assert_allclose(np.std(normal_p["w"]), np.sqrt(2 / (9 * 128)), rtol=0.02)
    np.testing.assert_array_equal(normal_p["b"], 0.0)
