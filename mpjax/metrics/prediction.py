"""Next-image prediction error over a sequence (paper, Methods: computed from t = 2 on).

Frame ``t = 1`` initialises the model, so only predictions of frames ``t >= 2`` (0-based
index ``>= 1``) are scored. Per-example functions on one sequence; batch with
``jax.vmap`` or :func:`next_image_mse_batch`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from mpjax.errors import require


@functools.partial(jax.jit, static_argnames=("start",))
def next_image_errors(predicted, target, valid=None, start: int = 1):
    """Per-frame MSE and its mean over the scored frames of one sequence.

    Args:
        predicted: ``[T, ...]`` predicted frames (e.g. ``[T, H, W, C]``), where
            ``predicted[t]`` is the model's prediction of ``target[t]``.
        target: ``[T, ...]`` true frames, same shape.
        valid: optional ``[T]`` 0/1 mask of real (non-padding) frames.
        start: first scored 0-based frame (static); 1 = the paper's ``t >= 2``.

    Returns:
        ``(per_frame [T - start], mean)``: mean squared error of each scored frame over
        its pixels and channels, and the mean over the valid scored frames (0 if none).
    """
    require(
        predicted.shape == target.shape,
        (
            f"predicted {predicted.shape} and target {target.shape} frames differ "
            "in shape"
        ),
    )
    require(
        predicted.ndim >= 1 and predicted.shape[0] > start,
        (f"need more than start={start} frames, got shape {predicted.shape}"),
    )
    dtype = jnp.result_type(float)
    diff = jnp.asarray(predicted, dtype)[start:] - jnp.asarray(target, dtype)[start:]
    per_frame = jnp.mean(diff.reshape(diff.shape[0], -1) ** 2, axis=1)  # [T - start]
    if valid is None:
        weight = jnp.ones_like(per_frame)
    else:
        weight = jnp.asarray(valid, dtype)[start:]
    mean = jnp.sum(per_frame * weight) / jnp.maximum(jnp.sum(weight), 1.0)
    return per_frame, mean


def next_image_mse_batch(predicted, target, valid=None, start: int = 1):
    """Batched :func:`next_image_errors`.

    Args:
        predicted: ``[B, T, ...]``.
        target: ``[B, T, ...]``.
        valid: optional ``[B, T]`` mask.
        start: first scored frame (static).

    Returns:
        ``(per_frame [T - start], mean)``: per-frame MSE averaged over the batch (valid
        sequences only), and the mean over all valid scored frames.
    """
    require(predicted.ndim >= 2, f"need [B, T, ...] frames, got {predicted.shape}")
    dtype = jnp.result_type(float)
    if valid is None:
        valid = jnp.ones(predicted.shape[:2], dtype)
    valid = jnp.asarray(valid, dtype)
    fn = functools.partial(next_image_errors, start=start)
    per_frame, _ = jax.vmap(fn)(predicted, target, valid)  # [B, T - start]
    weight = valid[:, start:]
    frame_mean = jnp.sum(per_frame * weight, 0) / jnp.maximum(jnp.sum(weight, 0), 1.0)
    mean = jnp.sum(per_frame * weight) / jnp.maximum(jnp.sum(weight), 1.0)
    return frame_mean, mean
