"""BatchNorm (running statistics in a separate ``state`` tree) and LayerNorm, over the
last axis. Each runs under a ``jax.named_scope`` (``batch_norm``, ``layer_norm``), so
its ops are named in HLO metadata and profiles."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax

from mpjax.errors import require
from mpjax.nn.shapes import channels_last


def batch_norm_init(num_features: int, dtype=jnp.float32) -> tuple[dict, dict]:
    """``torch.nn.BatchNorm2d`` init.

    Returns:
        ``(params, state)``: params ``{"scale": ones [C], "bias": zeros [C]}``, state
        ``{"mean": zeros [C], "var": ones [C]}`` (running statistics, not trained).
    """
    require(num_features > 0, f"num_features must be positive, got {num_features}")
    params = {
        "scale": jnp.ones((num_features,), dtype),
        "bias": jnp.zeros((num_features,), dtype),
    }
    state = {
        "mean": jnp.zeros((num_features,), dtype),
        "var": jnp.ones((num_features,), dtype),
    }
    return params, state


@jax.named_scope("batch_norm")
def batch_norm(
    params: dict,
    state: dict,
    x: jax.Array,
    train: bool,
    momentum: float = 0.1,
    eps: float = 1e-5,
    axis_name: str | None = None,
) -> tuple[jax.Array, dict]:
    """BatchNorm over every axis but the last (``torch.nn.BatchNorm{1,2,3}d``).

    Train mode normalises with the batch mean and *biased* variance and returns the
    running statistics updated as PyTorch does:
    ``mean <- (1 - m) mean + m batch_mean``,
    ``var <- (1 - m) var + m batch_var_unbiased``
    (``unbiased = biased * n / (n - 1)``, ``n`` the number of reduced elements). Eval
    mode uses the running statistics and returns ``state`` unchanged.

    Args:
        params: ``{"scale": [C], "bias": [C]}``.
        state: ``{"mean": [C], "var": [C]}``.
        x: ``[..., C]``, e.g. ``[N, H, W, C]`` (statistics over N, H, W) or ``[N, C]``.
        train: Python bool (static): batch statistics vs running statistics.
        momentum: PyTorch's momentum (weight of the new batch statistics).
        eps: added to the variance.
        axis_name: if given (inside ``shard_map``/``pmap``/``vmap`` with that axis
            name), the batch statistics are averaged over that axis too (SyncBatchNorm).

    Returns:
        ``(y, new_state)`` with ``y`` shaped like ``x``. Statistics are computed in
        float32 (or the input dtype when wider).
    """
    reduce_axes = tuple(range(x.ndim - 1))
    stat_dtype = jnp.promote_types(x.dtype, jnp.float32)
    if train:
        x_stat = x.astype(stat_dtype)
        count = math.prod(x.shape[:-1])
        mean = jnp.mean(x_stat, axis=reduce_axes)
        if axis_name is not None:
            mean = lax.pmean(mean, axis_name)
        var = jnp.mean(
            jnp.square(x_stat - channels_last(mean, x.ndim)), axis=reduce_axes
        )
        if axis_name is not None:
            var = lax.pmean(var, axis_name)
        if axis_name is not None:
            count = count * lax.psum(1, axis_name)
        correction = count / jnp.maximum(count - 1, 1)  # unbiased running var
        new_state = {
            "mean": ((1.0 - momentum) * state["mean"] + momentum * mean).astype(
                state["mean"].dtype
            ),
            "var": (
                (1.0 - momentum) * state["var"] + momentum * var * correction
            ).astype(state["var"].dtype),
        }
    else:
        mean = state["mean"].astype(stat_dtype)
        var = state["var"].astype(stat_dtype)
        new_state = state
    inv = lax.rsqrt(var + eps) * params["scale"].astype(stat_dtype)
    shift = params["bias"].astype(stat_dtype) - mean * inv
    y = x * channels_last(inv.astype(x.dtype), x.ndim) + channels_last(
        shift.astype(x.dtype), x.ndim
    )
    return y, new_state


def layer_norm_init(dim: int, bias: bool = True, dtype=jnp.float32) -> dict:
    """``torch.nn.LayerNorm(dim)`` init: ``{"scale": ones [D], "bias": zeros [D]}``."""
    require(dim > 0, f"layer-norm dim must be positive, got {dim}")
    params = {"scale": jnp.ones((dim,), dtype)}
    if bias:
        params["bias"] = jnp.zeros((dim,), dtype)
    return params


@jax.named_scope("layer_norm")
def layer_norm(params: dict, x: jax.Array, eps: float = 1e-5) -> jax.Array:
    """LayerNorm over the last axis (biased variance, as PyTorch), per example.

    Args:
        params: ``{"scale": [D], "bias": [D] (optional)}``.
        x: ``[..., D]``; every leading index is normalised on its own (no statistics
            are shared across positions or time steps).

    Returns:
        ``[..., D]``.
    """
    stat_dtype = jnp.promote_types(x.dtype, jnp.float32)
    x_stat = x.astype(stat_dtype)
    mean = jnp.mean(x_stat, axis=-1, keepdims=True)
    var = jnp.mean(jnp.square(x_stat - mean), axis=-1, keepdims=True)
    y = (
        (x_stat - mean)
        * lax.rsqrt(var + eps)
        * channels_last(params["scale"].astype(stat_dtype), x.ndim)
    )
    if "bias" in params:
        y = y + channels_last(params["bias"].astype(stat_dtype), x.ndim)
    return y.astype(x.dtype)
