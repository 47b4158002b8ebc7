r"""The five recurrent path-integration cores, as ONE cell whose variant is data.

Notation (one example; ``n_h`` hidden units): velocity input ``v_t`` (2, metres per
step), latent state ``g_t`` (``n_h``), membrane ``V_t`` (``n_h``, ``V_1 = 0``), drive
``I_t = W_in v_t + W_rec g_t`` (no biases), per-neuron threshold ``V_thr`` (``n_h``),
Heaviside ``H`` with a surrogate gradient (:mod:`mpjax.pi.surrogate`), and the hparam
flags ``spiking``, ``learnable_threshold``, ``analog`` in {0, 1}. Every variant uses:

    V_{t+1} = tau_s V_t + (1 - tau_s) I_t                              (membrane)
    g_{t+1} = alpha g_t + (1 - alpha) s_{t+1}                          (latent)

and differs only in the cell output ``s_{t+1}``:

1. ``rate`` (spiking=0; paper-default hparams tau_s = 0, alpha = 0, OUR reading of
   "continuous recurrent integration" as the conventional ReLU RNN of Sorscher et al.
   2019):
       s_{t+1} = ReLU(V_{t+1})          so  g_{t+1} = ReLU(W_in v_t + W_rec g_t)
2. ``spike`` (spiking=1, fixed threshold, binary spikes):
       s_{t+1} = H(V_{t+1} - V_thr)                    V_thr frozen at threshold_init
3. ``spike-lt`` (+ learnable per-neuron threshold):
       s_{t+1} = H(V_{t+1} - V_thr^theta)              V_thr^theta trained
4. ``spike-am`` (+ analog modulation, fixed threshold):
       s_{t+1} = H(V_{t+1} - V_thr) clip(V_{t+1}, 0, 1)
5. ``brain`` (both; paper Methods eqs. amrsnn1-4):
       s_{t+1} = H(V_{t+1} - V_thr^theta) clip(V_{t+1}, 0, 1)

Written arithmetically so a sweep can vmap over variants:

    thr  = stop_grad(V_thr) + learnable_threshold (V_thr - stop_grad(V_thr))
    amp  = analog clip(V, 0, 1) + (1 - analog)
    s    = hidden_mask [spiking H(V - thr) amp + (1 - spiking) ReLU(V)]

A fixed threshold therefore gets exactly zero gradient (Adam leaves it unchanged). There
is no reset after a spike (the paper's equations have none). ``hidden_mask`` zeroes
padded units (membrane, output and latent), so they receive zero gradient.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mpjax.pi.surrogate import spike


class PIState(NamedTuple):
    """Recurrent state of one example.

    Attributes:
        membrane: ``[n_h]`` membrane potential ``V_t``.
        latent: ``[n_h]`` latent position state ``g_t``.
    """

    membrane: jax.Array
    latent: jax.Array


class CellParams(NamedTuple):
    """Per-step constants of the cell, hoisted out of the scan.

    Attributes:
        w_rec: ``[n_h, n_h]`` recurrent weights (row = presynaptic ``g`` unit).
        threshold: ``[n_h]`` effective threshold (gradient gated by the flag).
        tau_s, alpha, spiking, analog, slope: ``[]`` hparams.
        hidden_mask: ``[n_h]`` 0/1.
    """

    w_rec: jax.Array
    threshold: jax.Array
    tau_s: jax.Array
    alpha: jax.Array
    spiking: jax.Array
    analog: jax.Array
    slope: jax.Array
    hidden_mask: jax.Array


def effective_threshold(threshold: jax.Array, learnable: jax.Array) -> jax.Array:
    """``threshold`` in the forward pass; gradient multiplied by ``learnable`` (0/1)."""
    frozen = jax.lax.stop_gradient(threshold)
    return frozen + learnable * (threshold - frozen)


def cell_output(membrane, cell: CellParams, surrogate: str = "fast_sigmoid"):
    """``s_{t+1}`` from ``V_{t+1}`` (``[n_h]``) for every variant (see module
    docstring)."""
    fired = spike(membrane - cell.threshold, cell.slope, surrogate)
    amplitude = cell.analog * jnp.clip(membrane, 0.0, 1.0) + (1.0 - cell.analog)
    rate = jax.nn.relu(membrane)
    out = cell.spiking * fired * amplitude + (1.0 - cell.spiking) * rate
    return out * cell.hidden_mask


def cell_step(state: PIState, drive_in: jax.Array, cell: CellParams, surrogate: str):
    """One recurrent step ``(state, W_in v_t) -> (state, (V_{t+1}, s_{t+1}, g_{t+1}))``.

    Args:
        state: :class:`PIState` at time t.
        drive_in: ``[n_h]`` input drive ``W_in v_t``.
        cell: :class:`CellParams`.
        surrogate: surrogate shape (static).

    Returns:
        ``(new_state, (membrane, spikes, latent))``, each ``[n_h]``.
    """
    drive = drive_in + state.latent @ cell.w_rec
    return cell_update(state, drive, cell, surrogate)


def cell_update(state: PIState, drive: jax.Array, cell: CellParams, surrogate: str):
    """:func:`cell_step` given the full drive ``I_t = W_in v_t + W_rec g_t``
    (``[n_h]``)."""
    membrane = cell.tau_s * state.membrane + (1.0 - cell.tau_s) * drive
    membrane = membrane * cell.hidden_mask
    out = cell_output(membrane, cell, surrogate)
    latent = cell.alpha * state.latent + (1.0 - cell.alpha) * out
    return PIState(membrane, latent), (membrane, out, latent)
