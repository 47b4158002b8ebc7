"""The pure PI training step: loss, one Adam update, scanned chunks of updates.

Loss (paper eq. loss_pi, :mod:`mpjax.pi.loss`), averaged over the batch and the T
predicted steps. Logged: KL = CE - H(p) (>= 0, 0 for a perfect prediction), the
decoded position error in cm (top-k decoding of the prediction vs the true position)
and the spike rate (fraction of units with a non-zero output per step). Every
training step samples its own trajectories on device from ``fold_in(key, step)``,
so a run is a pure function of (seed, step) and a resumed run continues
bit-for-bit.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mpjax import optim
from mpjax.motion.place_cells import decode, encode
from mpjax.motion.trajectory import Trajectory, TrajectoryConfig, sample_trajectories
from mpjax.pi import fused, model
from mpjax.pi.loss import cross_entropy, recurrent_l2, target_entropy
from mpjax.pi.model import PIConfig, PIHparams


class TrainState(NamedTuple):
    """Everything that changes during training.

    Attributes:
        params: model parameters (see :func:`mpjax.pi.model.init`).
        opt_state: Adam state.
        step: ``[]`` int32, completed training steps.
    """

    params: dict
    opt_state: Any
    step: jax.Array


def make_optimizer(hparams: PIHparams) -> optim.Optimizer:
    """Adam with the hparams' learning rate (the L2 term lives in the loss)."""
    return optim.adam(hparams.learning_rate)


def init_train_state(key: jax.Array, cfg: PIConfig, hparams: PIHparams) -> TrainState:
    """Fresh parameters, Adam state and step 0."""
    params = model.init(key, cfg, hparams)
    return TrainState(
        params, make_optimizer(hparams).init(params), jnp.zeros((), jnp.int32)
    )


def batch_targets(hparams: PIHparams, cfg: PIConfig, position: jax.Array) -> jax.Array:
    """Place codes ``[..., n_p]`` of positions ``[..., 2]`` (padded cells exactly 0)."""
    return encode(
        position, hparams.centres, cfg.place_cell_config(), hparams.place_mask
    )


def decoded_error_cm(logits, position, hparams: PIHparams, cfg: PIConfig):
    """Mean Euclidean error (cm) of top-k decoding ``logits [..., n_p]`` vs
    ``position``."""
    decoded = decode(logits, hparams.centres, cfg.decode_k)
    return 100.0 * jnp.mean(jnp.linalg.norm(decoded - position, axis=-1))


def loss_fn(params, hparams: PIHparams, cfg: PIConfig, traj: Trajectory):
    """Training loss and auxiliary values (``ce``, ``l2``, ``spike_rate``,
    ``logits [B, T, n_p]``) for one batch.

    With ``cfg.gradient == "fused"`` the targets of steps 2..T+1 are never stored: the
    cross-entropy rebuilds them inside its kernels (:mod:`mpjax.pi.fused`); its
    ``cfg.loss_reduction`` must be resolved (:func:`mpjax.pi.model.resolve`).
    """
    start_code = batch_targets(hparams, cfg, traj.position[:, 0])  # [B, n_p]
    fast = cfg.gradient == "fused"
    position = traj.position[:, 1:]
    outputs = model.apply(
        params, hparams, cfg, traj.velocity, start_code, mask_logits=not fast
    )
    spikes, logits = outputs.spikes, outputs.logits
    if fast:  # the fused loss masks padded cells inside its own kernels
        ce = fused_cross_entropy(logits, position, hparams, cfg)
        logits = model.mask_padded_cells(logits, hparams)  # metrics only
    else:
        targets = batch_targets(hparams, cfg, position)
        ce = cross_entropy(logits, targets, hparams.place_mask)
    l2 = recurrent_l2(params, hparams)
    loss = ce + hparams.weight_decay * l2
    n_real = jnp.maximum(jnp.sum(hparams.hidden_mask), 1.0)
    active = jnp.sum((spikes > 0).astype(jnp.float32), axis=-1)
    spike_rate = jnp.mean(active) / n_real
    aux = dict(ce=ce, l2=l2, spike_rate=spike_rate, logits=logits)
    return loss, aux


def fused_cross_entropy(logits, position, hparams: PIHparams, cfg: PIConfig):
    """:func:`mpjax.pi.fused.place_cross_entropy` of ``logits [..., n_p]`` against
    the codes of ``position [..., 2]`` (the same leading axes), as the fused
    training loss calls it.

    Raises:
        ValueError: ``cfg.loss_reduction`` is still "auto" (not resolved on the host).
    """
    if cfg.loss_reduction == "auto":
        raise ValueError(
            "PIConfig.loss_reduction 'auto' reached traced code: resolve the config "
            "with mpjax.pi.model.resolve(cfg, backend) when the program is built"
        )
    return fused.place_cross_entropy(
        logits,
        position,
        hparams.centres,
        hparams.place_mask,
        cfg.place_cell_config(),
        cfg.loss_reduction,
    )


def kl_and_error(aux, hparams: PIHparams, cfg: PIConfig, traj: Trajectory) -> dict:
    """KL (CE minus the targets' entropy) and decoded error (cm) from
    :func:`loss_fn`'s aux."""
    position = traj.position[:, 1:]
    targets = batch_targets(hparams, cfg, position)
    return dict(
        kl=aux["ce"] - target_entropy(targets, hparams.place_mask),
        error_cm=decoded_error_cm(aux["logits"], position, hparams, cfg),
    )


def update_on_batch(state: TrainState, hparams: PIHparams, cfg: PIConfig, traj):
    """One Adam step on the given batch: ``(new_state, loss, aux)`` (``aux`` as
    :func:`loss_fn`'s). Shared by :func:`train_chunk` and the sweeps, which sample
    batches once for all configurations that share a seed."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params, hparams, cfg, traj
    )
    updates, opt_state = make_optimizer(hparams).update(
        grads, state.opt_state, state.params
    )
    params = optim.apply_updates(state.params, updates)
    return TrainState(params, opt_state, state.step + 1), loss, aux


def batch_metrics(params, hparams: PIHparams, cfg: PIConfig, traj: Trajectory) -> dict:
    """Loss terms, KL, decoded error (cm) and spike rate of ``params`` on a batch."""
    loss, aux = loss_fn(params, hparams, cfg, traj)
    return dict(
        loss=loss,
        ce=aux["ce"],
        l2=aux["l2"],
        spike_rate=aux["spike_rate"],
        **kl_and_error(aux, hparams, cfg, traj),
    )


SAMPLE_BLOCK = 50  # training steps whose batches are drawn by one sampler call


def scan_steps(update, state, sample, n_steps: int, step_of, block=SAMPLE_BLOCK):
    """``n_steps`` updates as scans, the batches of ``block`` consecutive steps drawn
    by ONE vmapped sampler call.

    The trajectory sampler is a sequential loop over the T time steps of tiny
    ``[B, 2]`` operations; called once per training step, each of its T iterations
    costs a GPU kernel launch or more per step. Sampling ``block`` steps' batches at
    once pays that loop once per block, on ``block`` times wider arrays. The batches
    are the same as sampling each step alone (step ``s`` still uses its own key).

    Args:
        update: ``(state, batch) -> (state, loss)``, one training step.
        state: the training state (a pytree).
        sample: ``step -> batch`` for a traced int32 global step.
        n_steps: number of updates (static).
        step_of: ``state -> []`` the global step of the next update.
        block: steps per sampler call (static; at most ``n_steps``).

    Returns:
        ``(state, losses [n_steps, ...])``.
    """
    block = max(1, min(block, n_steps))

    def run_block(state, length):
        first = step_of(state)
        batches = jax.vmap(sample)(first + jnp.arange(length, dtype=first.dtype))
        return jax.lax.scan(update, state, batches)

    n_blocks, tail = divmod(n_steps, block)
    state, losses = jax.lax.scan(
        lambda st, _: run_block(st, block), state, None, length=n_blocks
    )
    losses = losses.reshape((n_blocks * block,) + losses.shape[2:])
    if tail:
        state, tail_losses = run_block(state, tail)
        losses = jnp.concatenate([losses, tail_losses])
    return state, losses


def train_chunk(
    state: TrainState,
    key: jax.Array,
    hparams: PIHparams,
    cfg: PIConfig,
    traj_cfg: TrajectoryConfig,
    batch_size: int,
    n_steps: int,
):
    """``n_steps`` training steps as one ``lax.scan`` (jit with
    :func:`make_train_chunk`).

    Step ``s`` (global count) trains on the batch sampled from ``fold_in(key, s)``
    (drawn in blocks, :func:`scan_steps`). After the scan, the full metrics are
    computed once (forward only) for the updated parameters on the chunk's last
    training batch, so the top-k decoding is not paid every step. ``cfg`` is
    resolved (:func:`mpjax.pi.model.resolve`) for ``traj_cfg``'s arena.

    Returns:
        ``(state, metrics)``: :func:`batch_metrics` after the chunk, plus ``loss_mean``
        (mean training loss over the chunk's steps).
    """

    def sample(step):
        return sample_trajectories(jax.random.fold_in(key, step), traj_cfg, batch_size)

    def update(carry, traj):
        carry, loss, _ = update_on_batch(carry, hparams, cfg, traj)
        return carry, loss

    state, losses = scan_steps(update, state, sample, n_steps, lambda s: s.step)
    metrics = batch_metrics(state.params, hparams, cfg, sample(state.step - 1))
    metrics["loss_mean"] = jnp.mean(losses)
    return state, metrics


@functools.lru_cache(maxsize=32)
def make_train_chunk(
    cfg: PIConfig, traj_cfg: TrajectoryConfig, batch_size: int, n_steps: int
):
    """Jitted :func:`train_chunk` with the state donated: ``(state, key, hparams) ->
    ...``.

    Cached per (configs, batch size, chunk length), so runs in one process share the
    compiled program. ``cfg`` is resolved here, on the host, for the default backend
    and ``traj_cfg``'s arena.
    """
    cfg = model.resolve(cfg, jax.default_backend(), traj_cfg.arena_size)
    return jax.jit(
        functools.partial(
            train_chunk,
            cfg=cfg,
            traj_cfg=traj_cfg,
            batch_size=batch_size,
            n_steps=n_steps,
        ),
        donate_argnums=(0,),
    )
