"""Shape helpers shared by the layers: broadcasting a ``[C]`` vector over ``[..., C]``
and reading an int-or-pair argument."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require


def channels_last(vector: jax.Array, ndim: int) -> jax.Array:
    """Reshapes a ``[C]`` vector to ``[1, ..., 1, C]`` (rank ``ndim``) so it broadcasts
    against ``[..., C]`` under ``jax_numpy_rank_promotion="raise"``."""
    return jnp.reshape(vector, (1,) * (ndim - 1) + (vector.shape[-1],))


def pair(value: int | Sequence[int], name: str) -> tuple[int, int]:
    """``v -> (v, v)``; a pair passes through (``name`` labels the error)."""
    if isinstance(value, (int, np.integer)):
        return int(value), int(value)
    value = tuple(int(v) for v in value)
    require(len(value) == 2, f"{name} must be an int or a pair, got {value}")
    return value  # type: ignore[return-value]
