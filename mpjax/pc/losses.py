"""Training losses of the predictive-coding model (paper Methods, "Formulation of
self-motion constraints").

All functions are written for ONE sequence (vmap over the batch at the call site) and
take the model outputs that predict frames ``2..T`` (1-based), i.e. arrays whose leading
axis has length ``T - 1``: index ``i`` holds the prediction of frame ``i + 2`` made from
``z_{1:i+1}``. Frame 1 is the initialisation step and carries no loss.

* ``L_img = sum_{t=2}^T MSE(x_hat_t, x_t)``, the MSE being the mean over pixels and
  channels of one frame, in the training's pixel units (:mod:`mpjax.pc.pixels`:
  standardised per channel by default, the reference's; ``[0, 1]`` for the legacy
  recipe).
* ``L_geo`` in three formulations (``GEO_LOSSES``):

  - ``"kl"`` (the paper's primary model): ``sum_t KL(p_t || p_hat_t)``
    (``kl_direction="forward"``, default: what ``torch.nn.functional.kl_div(log p_hat,
    p)`` computes, and the cross-entropy the PI itself is trained with, up to the
    target's entropy). ``kl_direction="paper"`` gives ``KL(p_hat_t || p_t)`` as the
    paper's eq. (loss_gi) writes it. Against place codes with exact zeros (the
    oracle's clipped code, floored at ``_TARGET_FLOOR``) or near-zero PI outputs, that
    direction drives the softmax head onto a single cell, where its gradient vanishes:
    under the paper's SGD recipe the head stopped learning in epoch 1 in 20 of 24 KL
    models of the CPU reduced-size study (its validation ``L_geo`` constant to 7
    digits; every one that learned was a rate-PI or Adam-recipe model).
  - ``"mse"``: ``sum_t sum_i (p_hat_ti - p_ti)^2``, the squared error of the two
    distributions summed over the cells (at most 2 per frame). The paper does not
    give the MSE's scale; this one is OUR choice. (Multiplied by ``n_p`` per entry,
    ``n_p`` times larger, the term diverged to a non-finite loss in 5 of 6 runs
    under the paper's SGD 0.1.)
  - ``"mse-grid"``: the ``"mse"`` term plus
    ``grid_weight * sum_t mean_j (a_tj - g_tj)^2`` aligning the position
    decoder's hidden layer ``a_t`` (256-d) with the frozen PI's latent state
    ``g_t`` (``n_g = 256``).

* ``L_total = L_img + lambda * L_geo``, each term averaged over the batch.

Reductions (the paper writes sums over time and names the per-step losses without
their reduction). ``L_img`` sums over time the per-frame MSE, a MEAN over pixels and
channels, so that the image term does not grow with the resolution (a 64 x 64 frame and
a 16 x 16 one give comparable values), as ``torch.nn.functional.mse_loss`` reduces.
The place term of ``L_geo`` SUMS over the place cells (``geo_reduction="sum"``,
default): the KL is then the KL of the two distributions (what ``kl_div`` with
``reduction="batchmean"`` gives). ``geo_reduction="mean"`` divides the place term by
``n_p`` (``kl_div`` / ``mse_loss`` with ``reduction="mean"`` over the cells); with
3600 cells this weakens the constraint 3600x at the same ``lambda``, so a reader can
check that a conclusion does not hinge on the balance. The grid-alignment term is a
mean over the latent units in both.

Targets are treated as constants (``stop_gradient``): only the PC parameters learn.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

GEO_LOSSES = ("kl", "mse", "mse-grid")
KL_DIRECTIONS = ("forward", "paper")
GEO_REDUCTIONS = ("sum", "mean")

# Floor for target probabilities that may be exactly zero (the oracle's clipped
# centre-surround code); only used where a log of the target is needed.
_TARGET_FLOOR = 1e-8


class GeoTarget(NamedTuple):
    """What the self-motion source supplies for one sequence.

    Attributes:
        log_prob: ``[T-1, n_p]`` log place-cell distribution ``log p_t`` for
            ``t = 2..T``.
        latent: ``[T-1, n_g]`` PI latent state ``g_t`` for ``t = 2..T`` (zeros where
            the source has none, e.g. the oracle).
    """

    log_prob: jax.Array
    latent: jax.Array


def image_loss(predicted: jax.Array, target: jax.Array) -> jax.Array:
    """``L_img`` for one sequence.

    Args:
        predicted: ``[T-1, H, W, 3]`` predicted frames ``x_hat_2..x_hat_T``.
        target: ``[T-1, H, W, 3]`` true frames ``x_2..x_T``, in the same units.

    Returns:
        ``[]`` sum over time of the per-frame mean squared error.
    """
    per_frame = jnp.mean(jnp.square(predicted - target), axis=(1, 2, 3))  # [T-1]
    return jnp.sum(per_frame)


def per_frame_image_error(predicted: jax.Array, target: jax.Array) -> jax.Array:
    """Per-frame next-image MSE ``[T-1]`` (the evaluation's next-image error)."""
    return jnp.mean(jnp.square(predicted - target), axis=(1, 2, 3))


def kl_loss(
    logits: jax.Array, target_log_prob: jax.Array, direction: str = "forward"
) -> jax.Array:
    """``sum_t KL`` between the decoded and the target place-cell distributions.

    Args:
        logits: ``[T-1, n_p]`` position-decoder logits (``p_hat = softmax(logits)``).
        target_log_prob: ``[T-1, n_p]`` ``log p_t`` (finite; see ``_TARGET_FLOOR``).
        direction: ``"forward"``: ``KL(p || p_hat)``; ``"paper"``: ``KL(p_hat || p)``.

    Returns:
        ``[]`` KL in nats summed over time.
    """
    log_p_hat = jax.nn.log_softmax(logits, axis=-1)
    log_p = jax.lax.stop_gradient(target_log_prob)
    if direction == "paper":
        p_hat = jnp.exp(log_p_hat)
        kl = jnp.sum(p_hat * (log_p_hat - log_p), axis=-1)
    elif direction == "forward":
        p = jnp.exp(log_p)
        kl = jnp.sum(p * (log_p - log_p_hat), axis=-1)
    else:
        raise ValueError(f"unknown kl direction {direction!r}")
    return jnp.sum(kl)


def place_mse_loss(logits: jax.Array, target_log_prob: jax.Array) -> jax.Array:
    """``sum_t sum_i (p_hat_ti - p_ti)^2`` (see module docstring for the scale)."""
    p_hat = jax.nn.softmax(logits, axis=-1)
    p = jnp.exp(jax.lax.stop_gradient(target_log_prob))
    return jnp.sum(jnp.square(p_hat - p))


def grid_alignment_loss(hidden: jax.Array, pi_latent: jax.Array) -> jax.Array:
    """``sum_t mean_j (a_tj - g_tj)^2`` between decoder hidden layer and PI latent.

    Args:
        hidden: ``[T-1, n_g]`` the position decoder's hidden (FC-256) activations.
        pi_latent: ``[T-1, n_g]`` the frozen PI latent ``g_t``.
    """
    target = jax.lax.stop_gradient(pi_latent)
    return jnp.sum(jnp.mean(jnp.square(hidden - target), axis=-1))


def place_scale(reduction: str, n_place: int) -> float:
    """Factor of the place term of ``L_geo`` for ``reduction`` (``GEO_REDUCTIONS``):
    1 for the sum over the ``n_place`` cells, ``1 / n_place`` for their mean."""
    if reduction == "sum":
        return 1.0
    if reduction == "mean":
        return 1.0 / n_place
    raise ValueError(f"unknown geo reduction {reduction!r}")


def geo_loss(
    kind: str,
    logits: jax.Array,
    hidden: jax.Array,
    target: GeoTarget,
    grid_weight: jax.Array | float = 1.0,
    kl_direction: str = "forward",
    place_scale: jax.Array | float = 1.0,
) -> jax.Array:
    """``L_geo`` of formulation ``kind`` (one of ``GEO_LOSSES``) for one sequence.

    Args:
        kind: ``"kl"``, ``"mse"`` or ``"mse-grid"`` (static).
        logits: ``[T-1, n_p]`` position-decoder logits.
        hidden: ``[T-1, n_g]`` position-decoder hidden layer (used by ``mse-grid``).
        target: the self-motion source's :class:`GeoTarget`.
        grid_weight: ``[]`` weight of the grid-alignment term (``mse-grid`` only).
        kl_direction: see :func:`kl_loss`.
        place_scale: factor of the place term (:func:`place_scale`).
    """
    if kind == "kl":
        return place_scale * kl_loss(logits, target.log_prob, kl_direction)
    if kind == "mse":
        return place_scale * place_mse_loss(logits, target.log_prob)
    if kind == "mse-grid":
        return place_scale * place_mse_loss(logits, target.log_prob) + grid_weight * (
            grid_alignment_loss(hidden, target.latent)
        )
    raise ValueError(f"unknown geo loss {kind!r}")


def log_prob_from_code(code: jax.Array) -> jax.Array:
    """``log`` of a place code that may contain exact zeros (floored, renormalised).

    Args:
        code: ``[..., n_p]`` non-negative code summing to one.

    Returns:
        ``[..., n_p]`` finite log-probabilities.
    """
    floored = jnp.maximum(code, _TARGET_FLOOR)
    return jnp.log(floored) - jnp.log(jnp.sum(floored, axis=-1, keepdims=True))
