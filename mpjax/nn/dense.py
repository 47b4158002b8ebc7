"""Dense layer (``torch.nn.Linear``): ``x @ w + b``, ``w: [in, out]``, ``b: [out]``."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mpjax.errors import require
from mpjax.nn.initializers import Init, materialize, torch_default_bound
from mpjax.nn.shapes import channels_last


def dense_spec(
    in_features: int, out_features: int, bias: bool = True, dtype=jnp.float32
) -> dict:
    """:func:`dense_init` as a tree of deferred :class:`Init` leaves."""
    require(
        in_features > 0 and out_features > 0,
        f"dense sizes must be positive, got in={in_features}, out={out_features}",
    )
    bound = torch_default_bound(in_features)
    params = {"w": Init((in_features, out_features), "uniform", bound, dtype)}
    if bias:
        params["b"] = Init((out_features,), "uniform", bound, dtype)
    return params


def dense_init(
    key: jax.Array,
    in_features: int,
    out_features: int,
    bias: bool = True,
    dtype=jnp.float32,
) -> dict:
    """``torch.nn.Linear`` default init: ``U(±1/sqrt(in))`` for weight and bias.

    Returns:
        ``{"w": [in, out]}`` plus ``"b": [out]`` when ``bias``.
    """
    return materialize(key, dense_spec(in_features, out_features, bias, dtype))


def dense(params: dict, x: jax.Array) -> jax.Array:
    """Affine map on the last axis: ``x @ w + b``.

    Args:
        params: ``{"w": [in, out], "b": [out] (optional)}``.
        x: ``[..., in]``.

    Returns:
        ``[..., out]``.
    """
    y = jnp.matmul(x, params["w"].astype(x.dtype))
    if "b" in params:
        y = y + channels_last(params["b"].astype(x.dtype), y.ndim)
    return y
