"""Inverted dropout (``torch.nn.Dropout``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def dropout(
    key: jax.Array, x: jax.Array, rate: float | jax.Array, train: bool
) -> jax.Array:
    """Inverted dropout (``torch.nn.Dropout``): zero with prob ``rate``, scale by
    ``1 / (1 - rate)``. Identity when ``train`` is False. ``rate`` may be an array
    (sweepable); ``rate = 1`` gives zeros."""
    if not train:
        return x
    keep = 1.0 - jnp.asarray(rate, x.dtype)
    mask = jax.random.uniform(key, x.shape, x.dtype) < keep
    return jnp.where(mask, x / jnp.maximum(keep, jnp.finfo(x.dtype).tiny), 0).astype(
        x.dtype
    )
