r"""The training fast path of the PI model: hand-written VJPs for the two hot spots.

Autodiff of the plain model (:func:`mpjax.pi.model.apply`, vmapped over examples) is
correct but slow on a GPU: the backward pass of the scan accumulates every
parameter gradient (``W_rec``, the threshold) inside the loop, so each of the T steps
pays an extra matmul and reductions, and the ``[B, T, n_p]`` place-code targets,
log-probabilities and their gradient are separate passes over memory. This module
keeps the same mathematics and changes only where the work happens:

:func:`recurrence`
    The recurrent core on a whole batch, time-major, with a ``custom_vjp``. Its
    backward scan carries only the state cotangents (one ``[B, n_h] x [n_h, n_h]``
    matmul and one elementwise pass per step, stacking only ``I_bar``); ``dW_rec =
    sum_t g_t^T dI_t`` is ONE matmul over ``B * T`` rows after the loop, and the
    threshold, ``alpha`` and ``tau_s`` gradients accumulate elementwise in the carry,
    summed once after it. The forward stacks only ``(V, s, g)``; the backward rebuilds
    the drives ``I_t`` with one batched matmul, for the ``tau_s`` gradient, which
    (with ``alpha``'s) it computes only when the leak factors are differentiated
    (not in the training step, which differentiates the params only). Each step's
    results (forward and backward) sit behind an optimization barrier
    (:func:`_fence`). With the notation of
    :mod:`mpjax.pi.cells` (mask ``m``, ``x = V_{t+1} - thr``, surrogate ``h(x)``,
    amplitude ``a(V)``), going backward from the output cotangents ``G_bar, S_bar,
    V_bar``:

        g_bar   = G_bar_{t+1} + carry_g
        s_bar   = S_bar_{t+1} + (1 - alpha) g_bar
        ds/dV   = m [spiking (h(x) a(V) + H(x) analog 1[0 < V < 1])
                   + (1 - spiking) 1[V > 0]]
        v_bar   = m (V_bar_{t+1} + carry_v + s_bar ds/dV)
        I_bar_t = (1 - tau_s) v_bar
        carry_v = tau_s v_bar,     carry_g = alpha g_bar + I_bar_t W_rec^T
        thr_bar = -sum_{t, b} s_bar m spiking h(x) a(V)
        alpha_bar = sum g_bar (g_t - s_{t+1}),   tau_bar = sum v_bar (V_t - I_t)

    The discrete flags (``spiking``, ``analog``, ``hidden_mask``) and the surrogate
    slope get zero cotangents (the slope has none by the surrogate's definition).

:func:`place_cross_entropy`
    ``mean(logsumexp(z) - sum_i y_i z_i)`` with the place-code targets ``y`` rebuilt
    elementwise from the positions and four per-row normalisers
    (:func:`mpjax.pi.loss.code_normalisers_and_dot`), never stored; its backward is
    one elementwise pass ``dz = (exp(z - lse) - y) / N``. With the "window" reduction
    the targets live on each position's window of cells
    (:func:`mpjax.pi.loss.window_code`): the forward's only pass over the
    cells is the log-sum-exp, its dot a gather of the window's logits, and the
    backward writes ``exp(z - lse) / N`` everywhere, then the window's ``(exp(z -
    lse) - y) / N`` over it (a scatter: the same values, each rounded once). Targets
    are data: positions and centres get no gradient.

``tests/pi/test_pi_fused.py`` checks values and gradients against the autodiff model
in float64 for every variant, padded configurations included.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_derivatives import CustomVJPPrimal, SymbolicZero

from mpjax.motion.place_cells import PlaceCellConfig, code_from_normalisers
from mpjax.pi.cells import CellParams, PIState, cell_update
from mpjax.pi.loss import (
    code_normalisers_and_dot,
    logsumexp_cells,
    widen,
    window_code,
    window_dot_and_lse,
)
from mpjax.pi.surrogate import surrogate_grad


def _fence(values):
    """``values`` behind ``lax.optimization_barrier``: XLA sees new values it can
    neither fuse across nor merge with equal expressions of the same inputs. Used so
    that an unrolled scan materialises one step's results instead of recomputing the
    elementwise chain of earlier steps inside later steps' kernels, and so that the
    loss backward rebuilds its code itself. (XLA:GPU removes barriers after fusion;
    XLA:CPU before it, where they change nothing.)"""
    return jax.lax.optimization_barrier(values)


def _forward(cell: CellParams, drive_in, latent0, surrogate, unroll):
    """Forward scan: ``(membrane, spikes, latent)`` each ``[T, ..., n_h]``.

    The full drive ``I_t`` is not stacked: with the cell update as its only consumer,
    XLA can fuse the matmul's epilogue (its split-K sum and ``+ W_in v_t``) into the
    cell-update kernel. The backward pass rebuilds ``I_t`` with one batched matmul
    where it needs them. Each step's state and outputs are behind :func:`_fence`.
    """
    state0 = PIState(membrane=jnp.zeros_like(latent0), latent=latent0)

    def step(state, drive_in_t):
        drive = drive_in_t + state.latent @ cell.w_rec
        return _fence(cell_update(state, drive, cell, surrogate))

    _, outs = jax.lax.scan(step, state0, drive_in, unroll=unroll)
    return outs


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def recurrence(
    cell: CellParams,
    drive_in: jax.Array,
    latent0: jax.Array,
    surrogate: str,
    unroll: int,
):
    """Run the core over a batch: the same values as scanning :func:`cell_step`.

    Args:
        cell: :class:`~mpjax.pi.cells.CellParams` (``w_rec [n_h, n_h]``, scalar
            hparams, ``threshold`` and ``hidden_mask`` ``[n_h]`` with as many leading
            unit axes as ``latent0`` has batch axes: explicit broadcasting).
        drive_in: ``[T, ..., n_h]`` input drive ``W_in v_t`` (time-major; any batch
            axes).
        latent0: ``[..., n_h]`` the start latent ``g_1``.
        surrogate: surrogate shape (static).
        unroll: scan unroll (static).

    Returns:
        ``(membrane, spikes, latent)``, each ``[T, ..., n_h]`` (steps 2..T+1).
    """
    return _forward(cell, drive_in, latent0, surrogate, unroll)


def _recurrence_fwd(cell, drive_in, latent0, surrogate, unroll):
    # symbolic zeros: each input arrives with whether it is differentiated; the
    # leak factors' gradients are computed only when one of them is (marked by an
    # empty residual, ``None`` otherwise)
    leak = () if (cell.tau_s.perturbed or cell.alpha.perturbed) else None
    cell, drive_in, latent0 = jax.tree_util.tree_map(
        lambda x: x.value, (cell, drive_in, latent0), is_leaf=_is_primal
    )
    membrane, spikes, latent = _forward(cell, drive_in, latent0, surrogate, unroll)
    residuals = (cell, drive_in, latent0, membrane, spikes, latent)
    return (membrane, spikes, latent), (residuals, leak)


def _is_primal(x):
    return isinstance(x, CustomVJPPrimal)


def _instantiate(cotangent):
    """A cotangent as an array (a symbolic zero becomes zeros)."""
    if isinstance(cotangent, SymbolicZero):
        return jnp.zeros(cotangent.aval.shape, cotangent.aval.dtype)
    return cotangent


def backward_terms(residuals, cotangents, surrogate, leak_grads=True):
    """What the backward recurrence reads, from the forward's residuals.

    Args:
        residuals: ``(cell, drive_in, latent0, membrane, spikes, latent)`` as saved
            by the forward (stacks ``[T, ..., n_h]``).
        cotangents: ``(membrane_bar, spikes_bar, latent_bar)``, each ``[T, ..., n_h]``.
        surrogate: surrogate shape (static).
        leak_grads: include the stacks for the ``tau_s`` and ``alpha`` gradients
            (static).

    Returns:
        ``(latent_prev, per_step)``: ``g_t`` for t = 1..T ``[T, ..., n_h]`` (for
        ``dW_rec``), and the seven ``[T, ..., n_h]`` stacks the backward scan reads
        per step: ``(V_bar, S_bar, G_bar, ds/dV, ds/dthr, V_t - I_t, g_t - s_{t+1})``
        (the last two: the local derivatives for ``tau_s`` and ``alpha``; without
        ``leak_grads`` only the first five).
    """
    cell, drive_in, latent0, membrane, spikes, latent = residuals
    membrane_bar, spikes_bar, latent_bar = cotangents
    latent_prev = jnp.concatenate([latent0[None], latent[:-1]], axis=0)
    mask = cell.hidden_mask[None]  # [1, ..., n_h] against the [T, ..., n_h] stacks
    x = membrane - cell.threshold[None]
    fired = (x >= 0).astype(membrane.dtype)
    amplitude = cell.analog * jnp.clip(membrane, 0.0, 1.0) + (1.0 - cell.analog)
    in_range = ((membrane > 0) & (membrane < 1)).astype(membrane.dtype)
    slope = surrogate_grad(x, cell.slope, surrogate).astype(membrane.dtype)
    ds_dthr = -mask * cell.spiking * slope * amplitude  # [T, ..., n_h]
    ds_dv = mask * (
        cell.spiking * (slope * amplitude + fired * cell.analog * in_range)
        + (1.0 - cell.spiking) * (membrane > 0).astype(membrane.dtype)
    )
    per_step = (membrane_bar, spikes_bar, latent_bar, ds_dv, ds_dthr)
    if not leak_grads:
        return latent_prev, per_step
    n_h = latent0.shape[-1]
    membrane_prev = jnp.concatenate([jnp.zeros_like(latent0)[None], membrane[:-1]])
    # I_t rebuilt for all steps at once (one [T B, n_h] x [n_h, n_h] matmul)
    drive = drive_in + (latent_prev.reshape(-1, n_h) @ cell.w_rec).reshape(
        latent_prev.shape
    )
    return latent_prev, per_step + (membrane_prev - drive, latent_prev - spikes)


def local_cotangents(v_bar_out, s_bar_out, g_bar_out, dv, carry_v, carry_g, cell):
    """One backward step's elementwise part: ``(g_bar, s_bar, v_bar, I_bar)`` from the
    step's output cotangents, ``ds/dV`` and the carried ``(carry_v, carry_g)`` (the
    equations of the module docstring; any shapes that broadcast against
    ``cell.alpha``, ``cell.tau_s`` and ``cell.hidden_mask``). The carries for the step
    before are ``tau_s v_bar`` and ``alpha g_bar + I_bar W_rec^T``."""
    g_bar = g_bar_out + carry_g
    s_bar = s_bar_out + (1.0 - cell.alpha) * g_bar
    v_bar = cell.hidden_mask * (v_bar_out + carry_v + s_bar * dv)
    return g_bar, s_bar, v_bar, (1.0 - cell.tau_s) * v_bar


def cell_cotangent(cell, latent_prev, drive_bar, threshold_bar, tau_bar, alpha_bar):
    """The :class:`CellParams` cotangent: ``dW_rec = sum_t g_t^T I_bar_t`` as ONE
    matmul over ``T * B`` rows, the given threshold (``[..., n_h]``, summed over
    batch rows here), ``tau_s`` and ``alpha`` gradients (any shape, summed here;
    ``None``: zero), zeros for the flags."""
    n_h = latent_prev.shape[-1]
    w_rec_bar = latent_prev.reshape(-1, n_h).T @ drive_bar.reshape(-1, n_h)
    return CellParams(
        w_rec=w_rec_bar,
        threshold=jnp.sum(threshold_bar.reshape(-1, n_h), axis=0).reshape(
            cell.threshold.shape
        ),
        tau_s=jnp.zeros_like(cell.tau_s) if tau_bar is None else jnp.sum(tau_bar),
        alpha=jnp.zeros_like(cell.alpha) if alpha_bar is None else jnp.sum(alpha_bar),
        spiking=jnp.zeros_like(cell.spiking),
        analog=jnp.zeros_like(cell.analog),
        slope=jnp.zeros_like(cell.slope),
        hidden_mask=jnp.zeros_like(cell.hidden_mask),
    )


def _recurrence_bwd(surrogate, unroll, saved, cotangents):
    residuals, leak = saved
    leak_grads = leak is not None
    cell, latent0 = residuals[0], residuals[2]
    cotangents = tuple(_instantiate(c) for c in cotangents)
    latent_prev, per_step = backward_terms(residuals, cotangents, surrogate, leak_grads)
    w_rec_t = cell.w_rec.T

    def step(carry, inputs):
        carry_v, carry_g, thr_acc, *leak_acc = carry
        v_bar_out, s_bar_out, g_bar_out, dv, dthr, *leak_terms = inputs
        g_bar, s_bar, v_bar, i_bar = local_cotangents(
            v_bar_out, s_bar_out, g_bar_out, dv, carry_v, carry_g, cell
        )
        # the scalar and per-unit parameter gradients accumulate elementwise in the
        # carry (fused into this step's kernel), so the scan stacks one output only;
        # summing stacked [T, ..., n_h] outputs after the unrolled scan instead
        # became one reduction kernel per time step on GPU
        new_carry = (
            cell.tau_s * v_bar,
            cell.alpha * g_bar + i_bar @ w_rec_t,
            thr_acc + s_bar * dthr,
        )
        if leak_grads:
            tau_acc, alpha_acc = leak_acc
            dtau, dalpha = leak_terms
            new_carry += (tau_acc + v_bar * dtau, alpha_acc + g_bar * dalpha)
        return _fence((new_carry, i_bar))

    zeros = jnp.zeros_like(latent0)
    n_carry = 5 if leak_grads else 3
    (_, latent0_bar, thr_acc, *leak_acc), drive_bar = jax.lax.scan(
        step, (zeros,) * n_carry, per_step, reverse=True, unroll=unroll
    )
    tau_acc, alpha_acc = leak_acc if leak_grads else (None, None)
    cell_bar = cell_cotangent(cell, latent_prev, drive_bar, thr_acc, tau_acc, alpha_acc)
    return cell_bar, drive_bar, latent0_bar


recurrence.defvjp(_recurrence_fwd, _recurrence_bwd, symbolic_zeros=True)


def _lead(x, ndim):
    return x.reshape((1,) * (ndim - x.ndim) + x.shape)


@functools.partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def place_cross_entropy(
    logits: jax.Array,
    position: jax.Array,
    centres: jax.Array,
    place_mask: jax.Array,
    cfg: PlaceCellConfig,
    reduction: str = "separate",
) -> jax.Array:
    """Mean cross-entropy of ``logits`` to the place code of ``position``.

    Equals ``cross_entropy(logits, encode(position, centres, cfg, place_mask))`` of
    :mod:`mpjax.pi.loss` without storing the ``[..., n_p]`` targets.

    Args:
        logits: ``[..., n_p]``; padded cells (``place_mask`` 0) are masked here,
            whatever their values (``-inf`` included), and get zero gradient.
        position: ``[..., 2]`` metres.
        centres: ``[n_p, 2]``.
        place_mask: ``[n_p]`` 0/1.
        cfg: place-cell config (static).
        reduction: (static) "separate" (a reduction per normaliser; the backward
            rebuilds the code from its inputs behind an optimization barrier, so XLA
            recomputes the Gaussians in each kernel instead of storing them) or
            "window" (the clipped code on each position's window of cells: one pass
            for the log-sum-exp, a scatter over the window in the backward; the
            "shift" code runs "separate").

    Returns:
        ``[]`` the mean over the leading axes.
    """
    return _cross_entropy_fwd(logits, position, centres, place_mask, cfg, reduction)[0]


def _masked_wide(logits, place_mask):
    """``(mask, wide)``: the real-cell mask against ``logits`` and the logits widened
    to float32 (bf16 logits are read as stored and widened inside the kernels) with
    ``-inf`` on padded cells, whatever they held."""
    mask = _lead(place_mask, logits.ndim) > 0
    return mask, jnp.where(mask, widen(logits), -jnp.inf)


def _cross_entropy_fwd(logits, position, centres, place_mask, cfg, reduction):
    _, wide = _masked_wide(logits, place_mask)
    if _windowed(cfg, reduction):
        window = window_code(position, centres, cfg, place_mask)
        dot, lse = window_dot_and_lse(window, wide, place_mask)
        loss = jnp.mean(lse - dot)
        return loss, (logits, lse, position, centres, place_mask, window)
    norms, dot = code_normalisers_and_dot(position, centres, wide, cfg, place_mask)
    lse = logsumexp_cells(wide)
    loss = jnp.mean(lse - dot)
    return loss, (logits, lse, position, centres, place_mask, norms)


def _windowed(cfg: PlaceCellConfig, reduction: str) -> bool:
    """Whether the loss runs on the code's window (the "window" reduction of the
    clipped code; "shift" has no window and reduces as "separate")."""
    return reduction == "window" and cfg.nonnegative == "clip"


def _window_logits_bar(logits, wide, mask, lse, window, scale):
    """The logit gradient of the window loss: ``scale exp(z - lse)`` on every real
    cell, then ``scale (exp(z - lse) - y)`` written over each position's window
    (a scatter that drops the window cells off the lattice): each value computed
    as the dense backward computes it, and rounded to the logits' dtype once."""
    dense = jnp.where(mask, scale * jnp.exp(wide - lse), 0.0).astype(logits.dtype)
    picked = jnp.take_along_axis(wide, window.index, axis=-1, mode="clip")
    over = (scale * (jnp.exp(picked - lse) - window.code)).astype(logits.dtype)
    # a bf16 scatter is native on a GPU (XLA:GPU's float support counts it as data
    # movement); XLA:CPU widens it to float32 around the scatter
    n_cells = logits.shape[-1]
    rows = dense.reshape(-1, n_cells)
    index = jnp.broadcast_to(window.index, over.shape).reshape(rows.shape[0], -1)
    row = jnp.arange(rows.shape[0])[:, None]
    rows = rows.at[row, index].set(over.reshape(index.shape), mode="drop")
    return rows.reshape(logits.shape)


def _cross_entropy_bwd(cfg, reduction, residuals, loss_bar):
    # the code's normalisers, or (the "window" reduction) its window of cells
    logits, lse, position, centres, place_mask, norms = residuals
    scale = loss_bar / (logits.size // logits.shape[-1])
    if _windowed(cfg, reduction):
        window = norms
        mask, wide = _masked_wide(logits, place_mask)
        logits_bar = _window_logits_bar(logits, wide, mask, lse, window, scale)
        return _no_target_cotangents(logits_bar, position, centres, place_mask)
    # fenced: the code's inputs are new values to XLA, so no common subexpression
    # with the forward's pass over the cells (the barrier itself is an identity)
    position, norms = _fence((position, norms))
    targets = code_from_normalisers(position, centres, norms, cfg, place_mask)
    mask, wide = _masked_wide(logits, place_mask)
    logits_bar = scale * (jnp.exp(wide - lse) - targets)
    logits_bar = jnp.where(mask, logits_bar, 0.0).astype(logits.dtype)
    return _no_target_cotangents(logits_bar, position, centres, place_mask)


def _no_target_cotangents(logits_bar, position, centres, place_mask):
    """The cotangents: the logits' and zeros for the targets' inputs (data)."""
    return (
        logits_bar,
        jnp.zeros_like(position),
        jnp.zeros_like(centres),
        jnp.zeros_like(place_mask),
    )


place_cross_entropy.defvjp(_cross_entropy_fwd, _cross_entropy_bwd)
