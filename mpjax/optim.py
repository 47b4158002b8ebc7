"""Optimizers and schedules as small pure functions (no optax).

An optimizer is an :class:`Optimizer` pair ``init(params) -> opt_state`` and
``update(grads, opt_state, params) -> (updates, opt_state)``; apply with
:func:`apply_updates`. The update rules follow PyTorch's published algorithms
(``torch.optim.Adam``, ``AdamW``, ``SGD`` and ``lr_scheduler.OneCycleLR``) so that
runs can be compared 1:1 with PyTorch references.

``learning_rate`` and ``momentum`` may be a Python float, a JAX array (so they can be
swept under ``vmap``: build the optimizer inside the vmapped function) or a schedule
``step -> value`` where ``step`` counts completed updates (0 for the first update, as
PyTorch's schedulers do).

``mask`` (a pytree of Python bools with the params' structure, or a callable
``params -> mask``) selects the leaves that receive weight decay; others get none.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Params = Any
Schedule = Callable[[jax.Array], jax.Array]
ScalarOrSchedule = float | jax.Array | Schedule


class Optimizer(NamedTuple):
    """An ``(init, update)`` pair over pytrees."""

    init: Callable[[Params], Any]
    update: Callable[[Params, Any, Params], tuple[Params, Any]]


class AdamState(NamedTuple):
    step: jax.Array  # [] int32, completed updates
    mu: Params  # first moment, like params
    nu: Params  # second moment, like params


class SGDState(NamedTuple):
    step: jax.Array  # [] int32
    momentum: Params  # momentum buffer, like params


def _value(x: ScalarOrSchedule, step: jax.Array) -> jax.Array:
    return x(step) if callable(x) else jnp.asarray(x)


def _decay_mask(mask, params):
    if mask is None:
        return jax.tree_util.tree_map(lambda _: True, params)
    return mask(params) if callable(mask) else mask


def apply_updates(params: Params, updates: Params) -> Params:
    """``params + updates`` leafwise, keeping each leaf's dtype."""
    return jax.tree_util.tree_map(lambda p, u: (p + u).astype(p.dtype), params, updates)


def global_norm(tree: Params) -> jax.Array:
    """Euclidean norm of all leaves together, ``sqrt(sum_i ||leaf_i||^2)``."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x.astype(jnp.float32))) for x in leaves))


def clip_by_global_norm(grads: Params, max_norm: float | jax.Array) -> Params:
    """Scale ``grads`` by ``min(1, max_norm / (global_norm + 1e-6))`` (as torch)."""
    norm = global_norm(grads)
    scale = jnp.minimum(1.0, max_norm / (norm + 1e-6))
    return jax.tree_util.tree_map(lambda g: (g * scale).astype(g.dtype), grads)


def _adam(learning_rate, b1, b2, eps, weight_decay, decoupled, mask) -> Optimizer:
    def init(params):
        zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
        return AdamState(
            jnp.zeros((), jnp.int32),
            zeros,
            jax.tree_util.tree_map(jnp.zeros_like, params),
        )

    def update(grads, state, params):
        lr = _value(learning_rate, state.step)
        decay = _decay_mask(mask, params)
        if not decoupled:  # torch Adam: L2 added to the gradient
            grads = jax.tree_util.tree_map(
                lambda g, p, m: g + weight_decay * p if m else g, grads, params, decay
            )
        t = state.step + 1
        mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1 - b1) * g, state.mu, grads)
        nu = jax.tree_util.tree_map(
            lambda v, g: b2 * v + (1 - b2) * g * g, state.nu, grads
        )

        def leaf(m, v, p, d):
            correction1 = 1 - b1 ** t.astype(m.dtype)
            correction2 = 1 - b2 ** t.astype(m.dtype)
            step = -lr * (m / correction1) / (jnp.sqrt(v / correction2) + eps)
            if decoupled and d:  # torch AdamW: p <- p (1 - lr wd) before the Adam step
                step = step - lr * weight_decay * p
            return step.astype(p.dtype)

        updates = jax.tree_util.tree_map(leaf, mu, nu, params, decay)
        return updates, AdamState(t, mu, nu)

    return Optimizer(init, update)


def adam(
    learning_rate: ScalarOrSchedule,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
    weight_decay: float | jax.Array = 0.0,
    mask=None,
) -> Optimizer:
    """Adam with coupled L2 weight decay (``torch.optim.Adam``): ``g <- g + wd * p``."""
    return _adam(learning_rate, b1, b2, eps, weight_decay, False, mask)


def adamw(
    learning_rate: ScalarOrSchedule,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
    weight_decay: float | jax.Array = 1e-2,
    mask=None,
) -> Optimizer:
    """AdamW (``torch.optim.AdamW``): ``p <- p - lr wd p - lr adam_step``."""
    return _adam(learning_rate, b1, b2, eps, weight_decay, True, mask)


def sgd(
    learning_rate: ScalarOrSchedule,
    momentum: ScalarOrSchedule = 0.0,
    nesterov: bool = False,
    weight_decay: float | jax.Array = 0.0,
    dampening: float = 0.0,
    mask=None,
) -> Optimizer:
    """SGD with momentum / Nesterov and coupled weight decay (``torch.optim.SGD``).

    ``g <- g + wd p``; ``b <- mu b + (1 - dampening) g`` (``b = g`` on the first step);
    Nesterov: ``d = g + mu b``, else ``d = b``; ``p <- p - lr d``.
    """
    if nesterov and dampening != 0.0:
        raise ValueError(
            "Nesterov momentum requires dampening = 0 (as in torch.optim.SGD)"
        )

    def init(params):
        return SGDState(
            jnp.zeros((), jnp.int32), jax.tree_util.tree_map(jnp.zeros_like, params)
        )

    def update(grads, state, params):
        lr = _value(learning_rate, state.step)
        mu = _value(momentum, state.step)
        decay = _decay_mask(mask, params)
        grads = jax.tree_util.tree_map(
            lambda g, p, m: g + weight_decay * p if m else g, grads, params, decay
        )
        first = state.step == 0
        buffers = jax.tree_util.tree_map(
            lambda b, g: jnp.where(first, g, mu * b + (1 - dampening) * g),
            state.momentum,
            grads,
        )
        if nesterov:
            directions = jax.tree_util.tree_map(lambda g, b: g + mu * b, grads, buffers)
        else:
            directions = buffers
        updates = jax.tree_util.tree_map(
            lambda d, p: (-lr * d).astype(p.dtype), directions, params
        )
        return updates, SGDState(state.step + 1, buffers)

    return Optimizer(init, update)


def _cos_anneal(start, end, fraction):
    return end + (start - end) / 2.0 * (1.0 + jnp.cos(math.pi * fraction))


def _onecycle_curve(start, peak, end, total_steps, pct_start):
    """Cosine ``start -> peak`` until step ``pct_start * total - 1``, then ``end``."""
    peak_step = float(pct_start * total_steps) - 1.0
    last_step = float(total_steps) - 1.0

    def value(step):
        step = jnp.asarray(step, jnp.result_type(float))
        up = _cos_anneal(start, peak, step / peak_step)
        down = _cos_anneal(peak, end, (step - peak_step) / (last_step - peak_step))
        return jnp.where(step <= peak_step, up, down)

    return value


def onecycle(
    max_lr: float | jax.Array,
    total_steps: int,
    pct_start: float = 0.3,
    div_factor: float = 25.0,
    final_div_factor: float = 1e4,
) -> Schedule:
    """OneCycle learning rate (``torch.optim.lr_scheduler.OneCycleLR``, cosine).

    Starts at ``max_lr / div_factor``, rises to ``max_lr`` at step
    ``pct_start * total_steps - 1`` and anneals to
    ``max_lr / (div_factor * final_div_factor)`` at step ``total_steps - 1``.
    """
    if total_steps < 2 or not 0.0 < pct_start < 1.0:
        raise ValueError(
            f"onecycle needs total_steps >= 2 and 0 < pct_start < 1, got "
            f"{total_steps}, {pct_start}"
        )
    initial = max_lr / div_factor
    return _onecycle_curve(
        initial, max_lr, initial / final_div_factor, total_steps, pct_start
    )


def onecycle_momentum(
    total_steps: int,
    pct_start: float = 0.3,
    base: float = 0.85,
    max: float = 0.95,  # noqa: A002
) -> Schedule:
    """OneCycle's momentum cycle: ``max -> base`` while lr rises, then back."""
    return _onecycle_curve(max, base, max, total_steps, pct_start)
