"""Padding of one sweep configuration to the sweep's largest shape (and back).

Each configuration is initialised at its own size, then zero-padded to the largest
hidden size and place-cell count of the sweep; ``hidden_mask``/``place_mask`` switch
the padding off, and padded centres sit :data:`FAR_CENTRE` metres away, so even an
unmasked Gaussian gives them exactly 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mpjax.errors import UserError, require
from mpjax.pi.model import PIHparams

# Padded place-cell centres are placed this far (metres) from the arena, so that a
# Gaussian place code gives them exactly zero activity even without a mask.
FAR_CENTRE = 1.0e3


def pad_hparams(hparams: PIHparams, n_hidden: int, n_place: int) -> PIHparams:
    """Pad one configuration's ``PIHparams`` to ``n_hidden`` units / ``n_place`` cells.

    Masks are padded with 0, centres with :data:`FAR_CENTRE`; scalars are unchanged.
    """
    fields = {}
    for name, value in hparams._asdict().items():
        value = jnp.asarray(value)
        if name == "hidden_mask":
            value = jnp.pad(value, (0, n_hidden - value.shape[0]))
        elif name == "place_mask":
            value = jnp.pad(value, (0, n_place - value.shape[0]))
        elif name == "centres":
            value = jnp.pad(
                value,
                ((0, n_place - value.shape[0]), (0, 0)),
                constant_values=FAR_CENTRE,
            )
        elif value.ndim != 0:
            raise UserError(
                f"cannot pad hyperparameter '{name}' of shape {value.shape}: the sweep "
                "pads only scalars, hidden_mask, place_mask and centres"
            )
        fields[name] = value
    return type(hparams)(**fields)


def pad_tree(tree, like):
    """Zero-pad every leaf of ``tree`` at the end of each axis to the shape in ``like``.

    ``like`` is a pytree of the same structure with the target shapes (arrays or
    ``jax.ShapeDtypeStruct``); typed PRNG keys are passed through.
    """

    def pad(x, target):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) or x.ndim == 0:
            return x
        widths = [(0, t - s) for s, t in zip(x.shape, target.shape, strict=True)]
        require(
            all(w >= 0 for _, w in widths), f"cannot pad {x.shape} to {target.shape}"
        )
        return jnp.pad(x, widths)

    return jax.tree_util.tree_map(pad, tree, like)


def unpad_tree(tree, like):
    """Slice every leaf of ``tree`` down to the shape in ``like`` (undoes pad_tree)."""

    def cut(x, target):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return x
        return x[tuple(slice(0, t) for t in target.shape)]

    return jax.tree_util.tree_map(cut, tree, like)


def cast_floats(tree, dtype):
    """Cast the floating leaves of ``tree`` to ``dtype`` (None: unchanged)."""
    if dtype is None:
        return tree

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)
