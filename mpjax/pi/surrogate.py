"""Spikes with surrogate gradients (``jax.custom_jvp``; the slope is an array,
sweepable).

Forward: the exact Heaviside step ``spike(x) = 1[x >= 0]`` (``x = V - V_thr``).
Backward: the derivative of a smooth stand-in, with slope ``beta`` (array-valued):

- ``"fast_sigmoid"`` (default): ``1 / (1 + beta |x|)^2`` — the SuperSpike surrogate of
  Zenke & Ganguli (2018), "SuperSpike: Supervised learning in multilayer spiking neural
  networks", Neural Computation 30(6). Peak 1 at threshold.
- ``"triangle"``: ``max(0, 1 - beta |x|)`` (Esser et al. 2016; Bellec et al. 2018 use
  0.3 times this).
- ``"arctan"``: ``1 / (1 + (pi beta x / 2)^2)`` (Fang et al. 2021, SpikingJelly's ATan,
  there scaled by ``beta / 2``; here normalised to peak 1 like the others).

The shape is a static choice (a string in :class:`mpjax.pi.model.PIConfig`); the slope
is data. All three have peak 1 at ``x = 0`` so the slope alone sets the width.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

SURROGATES = ("fast_sigmoid", "triangle", "arctan")


def surrogate_grad(
    x: jax.Array, slope: jax.Array, shape: str = "fast_sigmoid"
) -> jax.Array:
    """The surrogate derivative d spike / d x (elementwise, same shape as ``x``)."""
    if shape == "fast_sigmoid":
        return 1.0 / jnp.square(1.0 + slope * jnp.abs(x))
    if shape == "triangle":
        return jnp.maximum(0.0, 1.0 - slope * jnp.abs(x))
    if shape == "arctan":
        return 1.0 / (1.0 + jnp.square(0.5 * jnp.pi * slope * x))
    raise ValueError(
        f"unknown surrogate shape {shape!r} (known: {', '.join(SURROGATES)})"
    )


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def spike(x: jax.Array, slope: jax.Array, shape: str = "fast_sigmoid") -> jax.Array:
    """Heaviside spike ``1[x >= 0]`` (in ``x.dtype``) with a surrogate derivative.

    Args:
        x: membrane minus threshold, any shape.
        slope: surrogate slope ``beta`` (broadcastable to ``x``); receives no gradient.
        shape: surrogate shape, one of :data:`SURROGATES` (static).

    Returns:
        0/1 array like ``x``.
    """
    return (x >= 0).astype(x.dtype)


@spike.defjvp
def _spike_jvp(shape, primals, tangents):
    x, slope = primals
    x_dot, _ = tangents
    out = spike(x, slope, shape)
    return out, surrogate_grad(x, slope, shape).astype(x.dtype) * x_dot
