"""Zero-shot path integration: a frozen PI decoded at every step of displacement
streams it was not trained on, its error against the true path, and the error's mean
with a 95 % percentile-bootstrap interval per step since the start.

One window of ``L`` steps (written per window, vmapped at the call site):

* ``displacement [L, 2]``: the per-step displacements fed to the PI (its units),
* ``target [L, 2]``: the true position after each step in the same frame, the start
  included (``origin + true displacement``),
* ``start_code [n_p]``: the place code of ``origin``, the PI's ``pos_1``.

The PI's estimate after step ``t`` is the top-k decoding (``PIConfig.decode_k``) of its
place code ``p_{t+1}``. The reference estimate is the constant start: its error is the
distance travelled from the origin, ``|target_t - origin|``. Errors are in the PI's
units (metres for ``velocity_scale = 1``).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mpjax.motion.place_cells import decode
from mpjax.pi import model
from mpjax.pi.model import PIConfig, PIHparams


class PathErrors(NamedTuple):
    """Zero-shot errors of one window (or a batch, with leading axes).

    Attributes:
        decoded: ``[L, 2]`` decoded positions after steps 1..L.
        error: ``[L]`` distance of ``decoded`` from the target.
        zero_error: ``[L]`` distance of the constant start estimate from the target.
    """

    decoded: jax.Array
    error: jax.Array
    zero_error: jax.Array


class ErrorCurve(NamedTuple):
    """Mean error per step since the start and its 95 % bootstrap interval.

    Attributes:
        mean: ``[L]`` mean over windows.
        low, high: ``[L]`` 2.5 and 97.5 percentiles of bootstrap means.
    """

    mean: jax.Array
    low: jax.Array
    high: jax.Array


def decode_path(
    params: dict,
    hparams: PIHparams,
    cfg: PIConfig,
    displacement: jax.Array,
    start_code: jax.Array,
) -> jax.Array:
    """Decoded positions ``[L, 2]`` of the PI run over ``displacement [L, 2]`` from the
    place code ``start_code [n_p]``."""
    out = model.apply(params, hparams, cfg, displacement, start_code)
    return decode(out.logits, hparams.centres, cfg.decode_k)


def path_errors(
    params: dict,
    hparams: PIHparams,
    cfg: PIConfig,
    displacement: jax.Array,
    target: jax.Array,
    start_code: jax.Array,
    origin: jax.Array,
) -> PathErrors:
    """:class:`PathErrors` of one window (see the module docstring for the inputs;
    ``origin [2]``)."""
    decoded = decode_path(params, hparams, cfg, displacement, start_code)
    error = jnp.linalg.norm(decoded - target, axis=-1)
    zero_error = jnp.linalg.norm(target - origin[None, :], axis=-1)
    return PathErrors(decoded, error, zero_error)


@partial(jax.jit, static_argnames=("cfg",))
def batch_path_errors(
    params, hparams, cfg: PIConfig, displacement, target, start_code, origin
) -> PathErrors:
    """:func:`path_errors` over windows ``displacement, target [N, L, 2]`` (jitted;
    params, codes and origin shared)."""
    return jax.vmap(path_errors, in_axes=(None, None, None, 0, 0, None, None))(
        params, hparams, cfg, displacement, target, start_code, origin
    )


def bootstrap_step(errors, n_real, key):
    """One bootstrap mean ``[L]``: ``N`` draws among the first ``n_real`` windows of
    ``errors [N, L]``, the draws past ``n_real`` weighted 0 (fixed shapes)."""
    n = errors.shape[0]
    draws = jax.random.uniform(key, (n,))
    index = jnp.minimum((draws * n_real).astype(jnp.int32), n - 1)
    weight = (jnp.arange(n) < n_real).astype(errors.dtype)
    return jnp.einsum("n,nl->l", weight, errors[index]) / n_real


@partial(jax.jit, static_argnames=("n_resamples",))
def error_curve(
    key: jax.Array, errors: jax.Array, n_real: jax.Array, n_resamples: int = 1000
) -> ErrorCurve:
    """Mean of ``errors [N, L]`` over the first ``n_real`` windows (the rest is
    padding) and its 95 % percentile-bootstrap interval (``n_resamples`` resamples of
    the windows with replacement)."""
    n_real = jnp.asarray(n_real, errors.dtype)
    weight = (jnp.arange(errors.shape[0]) < n_real).astype(errors.dtype)
    mean = jnp.einsum("n,nl->l", weight, errors) / n_real
    keys = jax.random.split(key, n_resamples)
    means = jax.lax.map(partial(bootstrap_step, errors, n_real), keys)  # [B, L]
    low, high = jnp.quantile(means, jnp.asarray([0.025, 0.975]), axis=0)
    return ErrorCurve(mean, low, high)
