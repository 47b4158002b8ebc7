"""PyTorch-default initialisers and deferred :class:`Init` leaves.

A model's ``*_spec`` tree of :class:`Init` leaves is sampled by :func:`materialize` with
one flat RNG draw per distribution (compiles in seconds, where one draw per weight shape
costs a compile each).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax

from mpjax.errors import require


def uniform(key: jax.Array, shape: Sequence[int], bound: float, dtype=jnp.float32):
    """Samples ``U(-bound, bound)`` of the given shape."""
    return jax.random.uniform(key, tuple(shape), dtype, minval=-bound, maxval=bound)


def torch_default_bound(fan_in: int) -> float:
    """Bound of PyTorch's default ``kaiming_uniform_(a=sqrt(5))``: ``1 / sqrt(fan_in)``.

    ``gain = sqrt(2 / (1 + a^2)) = sqrt(1/3)`` and ``bound = gain * sqrt(3 / fan_in)``.
    The default bias init of ``nn.Linear``/``nn.Conv2d`` uses the same bound.
    """
    return 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0


def kaiming_normal_fan_out(key: jax.Array, shape: Sequence[int], dtype=jnp.float32):
    """``kaiming_normal_(w, mode="fan_out", nonlinearity="relu")`` for an HWIO kernel.

    This is torchvision's ResNet convolution init: ``N(0, 2 / fan_out)`` with
    ``fan_out = kh * kw * out``.
    """
    kh, kw, _, out = shape
    std = math.sqrt(2.0 / (kh * kw * out))
    return std * jax.random.normal(key, tuple(shape), dtype)


def xavier_uniform(
    key: jax.Array, shape: Sequence[int], fan_in: int, fan_out: int, dtype=jnp.float32
):
    """``torch.nn.init.xavier_uniform_``: ``U(±sqrt(6 / (fan_in + fan_out)))``."""
    return uniform(key, shape, math.sqrt(6.0 / (fan_in + fan_out)), dtype)


@dataclasses.dataclass(frozen=True)
class Init:
    """A deferred random leaf of a parameter tree: ``scale * N(0, 1)``
    (``kind="normal"``) or ``U(-scale, scale)`` (``kind="uniform"``) of ``shape``.

    Model inits build trees of these (``*_spec`` functions) and :func:`materialize`
    samples them all at once.
    """

    shape: tuple[int, ...]
    kind: str
    scale: float
    dtype: Any = jnp.float32


def _is_init(leaf) -> bool:
    return isinstance(leaf, Init)


def materialize(key: jax.Array, tree: Any) -> Any:
    """Samples every :class:`Init` leaf of ``tree``; other leaves pass through.

    All normal leaves come from ONE flat ``jax.random.normal`` draw and all uniform
    leaves from ONE flat ``jax.random.uniform`` draw, sliced and reshaped in tree order.
    Drawing per leaf costs one RNG compile per distinct shape (threefry: ~40 s for a
    tiny ResNet on a busy CPU); two flat draws compile in a few seconds.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree, is_leaf=_is_init)
    specs = [leaf for leaf in leaves if _is_init(leaf)]
    for spec in specs:
        require(
            spec.kind in ("normal", "uniform"),
            f"Init kind must be 'normal' or 'uniform', got {spec.kind!r}",
        )
    key_normal, key_uniform = jax.random.split(key)
    flat = {}
    for kind, kind_key in (("normal", key_normal), ("uniform", key_uniform)):
        total = sum(math.prod(s.shape) for s in specs if s.kind == kind)
        if total:
            if kind == "normal":
                flat[kind] = jax.random.normal(kind_key, (total,), jnp.float32)
            else:
                flat[kind] = jax.random.uniform(
                    kind_key, (total,), jnp.float32, minval=-1.0, maxval=1.0
                )
    offsets = {"normal": 0, "uniform": 0}
    out = []
    for leaf in leaves:
        if not _is_init(leaf):
            out.append(leaf)
            continue
        size = math.prod(leaf.shape)
        start = offsets[leaf.kind]
        offsets[leaf.kind] = start + size
        values = lax.slice(flat[leaf.kind], (start,), (start + size,))
        out.append((leaf.scale * values).reshape(leaf.shape).astype(leaf.dtype))
    return jax.tree_util.tree_unflatten(treedef, out)
