r"""The recurrent core as two persistent Pallas kernels (Triton on GPU).

:func:`mpjax.pi.fused.recurrence` runs the T time steps of the core as a
``lax.scan``: on a GPU every step is at least two kernel launches each way (the
``[B, n_h] x [n_h, n_h]`` matmul and the cell update), so the 40 sequential steps of a
T = 20 training step are bound by launch latency, not arithmetic (H100, run 7: 708 us
for the recurrence forward + backward, about half of the whole training step).

Here ONE kernel runs the whole forward and ONE the whole backward recurrence. Each
program owns a tile of ``BLOCK_ROWS`` trajectories and keeps their state (membrane and
latent forward; the membrane and latent cotangents backward) in registers across all T
steps, split into column blocks of ``cols`` units; ``W_rec`` (forward) or ``W_rec^T``
(backward) is read block by block from L2 each step. Per step and column block ``j``:

    forward   I_j     = W_in v_t [:, j] + sum_k g_k W_rec[k, j]
              V_j, s_j, g_j  <- the cell update of :mod:`mpjax.pi.cells`
    backward  (g_bar, s_bar, v_bar, I_bar)_j as in :mod:`mpjax.pi.fused`
              carry_g_j = alpha g_bar_j + sum_k I_bar_k W_rec^T[k, j]

with the threshold, ``tau_s`` and ``alpha`` gradients summed over the tile's rows in
the loop. Everything outside the two loops (the per-step local derivatives, the
``dW_rec`` matmul over ``T * B`` rows) is the XLA code of :mod:`mpjax.pi.fused`
(:func:`~mpjax.pi.fused.backward_terms`, :func:`~mpjax.pi.fused.cell_cotangent`), so
the two paths share their mathematics and differ only in how the loops run.

Shapes are padded to what Triton needs: rows to a multiple of ``BLOCK_ROWS``, units to
a power of two >= 16 (zero weights, zero mask: padded units stay exactly zero). The
matmuls use the default precision (TF32 inputs, float32 accumulation on Hopper, as
XLA's default float32 matmul there). On other backends the kernels run in Pallas'
interpreter (CPU tests check it against the scan); that is slow and for testing only.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

from mpjax.pi import fused, pallas_support
from mpjax.pi.cells import CellParams, PIState, cell_update

BLOCK_ROWS = 16  # trajectories per program (Triton's smallest matmul M)
COLUMNS = 64  # units per column block of the register-resident state

# rows of the per-unit parameter table the kernels read
_THRESHOLD, _MASK, _TAU, _ALPHA, _SPIKING, _ANALOG, _SLOPE = range(7)


def _unit_table(cell: CellParams, n_pad: int, dtype) -> jax.Array:
    """``[8, n_pad]``: threshold, mask and the scalar hparams broadcast per unit."""
    n_h = cell.w_rec.shape[0]

    def row(value):
        value = jnp.broadcast_to(jnp.asarray(value, dtype).reshape(-1), (n_h,))
        return jnp.pad(value, (0, n_pad - n_h))

    rows = [
        cell.threshold,
        cell.hidden_mask,
        cell.tau_s,
        cell.alpha,
        cell.spiking,
        cell.analog,
        cell.slope,
    ]
    table = jnp.stack([row(r) for r in rows])
    return jnp.pad(table, ((0, 8 - len(rows)), (0, 0)))


def _blocks(n_pad: int, cols: int):
    cols = min(cols, n_pad)
    return [pl.ds(j * cols, cols) for j in range(n_pad // cols)]


def _unit_rows(unit_ref, blocks, row):
    return [unit_ref[row, b][None, :] for b in blocks]


def _block_cells(unit_ref, blocks):
    """One :class:`CellParams` per column block, every field a ``[1, cols]`` row of
    the unit table (no ``w_rec``: the kernels read it block by block)."""
    fields = {
        "threshold": _THRESHOLD,
        "hidden_mask": _MASK,
        "tau_s": _TAU,
        "alpha": _ALPHA,
        "spiking": _SPIKING,
        "analog": _ANALOG,
        "slope": _SLOPE,
    }
    rows = {name: _unit_rows(unit_ref, blocks, row) for name, row in fields.items()}
    return [
        CellParams(w_rec=None, **{name: rows[name][j] for name in fields})
        for j in range(len(blocks))
    ]


def _forward_kernel(
    drive_ref,
    latent0_ref,
    w_ref,
    unit_ref,
    membrane_ref,
    spikes_ref,
    latent_ref,
    *,
    steps: int,
    cols: int,
    surrogate: str,
):
    """One tile of rows over all T steps (refs: ``drive [T, R, H]``, ``latent0 [R,
    H]``, ``w [H, H]``, ``unit [8, H]``; outputs ``[T, R, H]``). Each column block's
    update is :func:`mpjax.pi.cells.cell_update`."""
    blocks = _blocks(w_ref.shape[0], cols)
    block_cells = _block_cells(unit_ref, blocks)
    n = len(blocks)

    def step(t, carry):
        membrane, latent = carry[:n], carry[n:]
        new_membrane, new_latent = [], []
        for j, bj in enumerate(blocks):
            drive = drive_ref[t, :, bj]
            for k, bk in enumerate(blocks):
                drive += jnp.dot(latent[k], w_ref[bk, bj])
            state = PIState(membrane=membrane[j], latent=latent[j])
            _, (v, out, g) = cell_update(state, drive, block_cells[j], surrogate)
            membrane_ref[t, :, bj] = v
            spikes_ref[t, :, bj] = out
            latent_ref[t, :, bj] = g
            new_membrane.append(v)
            new_latent.append(g)
        return tuple(new_membrane) + tuple(new_latent)

    zeros = [jnp.zeros_like(latent0_ref[:, b]) for b in blocks]
    start = [latent0_ref[:, b] for b in blocks]
    jax.lax.fori_loop(0, steps, step, tuple(zeros) + tuple(start))


def _backward_kernel(
    v_bar_ref,
    s_bar_ref,
    g_bar_ref,
    dv_ref,
    dthr_ref,
    dtau_ref,
    dalpha_ref,
    w_t_ref,
    unit_ref,
    drive_bar_ref,
    latent0_bar_ref,
    sums_ref,
    *,
    steps: int,
    cols: int,
):
    """One tile of rows, T steps in reverse (inputs ``[T, R, H]``, ``w_t [H, H]`` =
    ``W_rec^T``; outputs ``drive_bar [T, R, H]``, ``latent0_bar [R, H]`` and the
    tile's threshold / tau / alpha gradient sums ``[3, H]``, the tile's column block
    of a ``[3, tiles * H]`` array)."""
    blocks = _blocks(w_t_ref.shape[0], cols)
    block_cells = _block_cells(unit_ref, blocks)
    n = len(blocks)

    def step(i, carry):
        t = steps - 1 - i
        carry_v, carry_g = carry[:n], carry[n : 2 * n]
        sums = carry[2 * n :]  # threshold, tau, alpha: n vectors each
        new_v, i_bars, g_bars, new_sums = [], [], [], list(sums)
        for j, bj in enumerate(blocks):
            cell = block_cells[j]
            g_bar, s_bar, v_bar, i_bar = fused.local_cotangents(
                v_bar_ref[t, :, bj],
                s_bar_ref[t, :, bj],
                g_bar_ref[t, :, bj],
                dv_ref[t, :, bj],
                carry_v[j],
                carry_g[j],
                cell,
            )
            drive_bar_ref[t, :, bj] = i_bar
            new_sums[j] += jnp.sum(s_bar * dthr_ref[t, :, bj], axis=0)
            new_sums[n + j] += jnp.sum(v_bar * dtau_ref[t, :, bj], axis=0)
            new_sums[2 * n + j] += jnp.sum(g_bar * dalpha_ref[t, :, bj], axis=0)
            new_v.append(cell.tau_s * v_bar)
            i_bars.append(i_bar)
            g_bars.append(g_bar)
        new_g = []
        for j, bj in enumerate(blocks):
            back = block_cells[j].alpha * g_bars[j]
            for k, bk in enumerate(blocks):
                back += jnp.dot(i_bars[k], w_t_ref[bk, bj])
            new_g.append(back)
        return tuple(new_v) + tuple(new_g) + tuple(new_sums)

    zeros = [jnp.zeros_like(v_bar_ref[0, :, b]) for b in blocks]
    vec_zeros = [jnp.zeros_like(unit_ref[0, b]) for b in blocks]
    final = jax.lax.fori_loop(0, steps, step, tuple(zeros) * 2 + tuple(vec_zeros) * 3)
    for j, bj in enumerate(blocks):
        latent0_bar_ref[:, bj] = final[n + j]
        for r in range(3):
            sums_ref[r, bj] = final[2 * n + r * n + j]


# Triton, not Mosaic GPU: the state lives in registers, no shared-memory staging.
# 8 warps: Triton keeps the loop-invariant W blocks in registers across the steps;
# with 4 warps that spilled ~900 bytes per thread each way, with 8 104 / 432 bytes
# (benchmarks/kernel_resources.py, 64-unit blocks, paper size)
_TRITON = pl_triton.CompilerParams(num_warps=8, num_stages=1)


def _rows_spec(steps: int, n_pad: int):
    return pl.BlockSpec((steps, BLOCK_ROWS, n_pad), lambda i: (0, i, 0))


def _whole(shape):
    return pl.BlockSpec(shape, lambda i: (0,) * len(shape))


def _pad_stack(x, rows, n_pad):
    """``[T, ..., n_h] -> [T, rows, n_pad]`` (batch axes flattened, zero padding)."""
    x = x.reshape(x.shape[0], -1, x.shape[-1])
    return jnp.pad(x, ((0, 0), (0, rows - x.shape[1]), (0, n_pad - x.shape[2])))


def _forward(cell: CellParams, drive_in, latent0, cols: int, surrogate: str):
    steps, n_h = drive_in.shape[0], latent0.shape[-1]
    batch_shape = latent0.shape[:-1]
    n_rows = math.prod(batch_shape)
    rows = pallas_support.round_up(n_rows, BLOCK_ROWS)
    n_pad = pallas_support.units_padded(n_h)
    dtype = drive_in.dtype
    drive = _pad_stack(drive_in, rows, n_pad)
    start = _pad_stack(latent0[None], rows, n_pad)[0]
    w = jnp.pad(cell.w_rec.astype(dtype), ((0, n_pad - n_h),) * 2)
    table = _unit_table(cell, n_pad, dtype)
    stack = jax.ShapeDtypeStruct((steps, rows, n_pad), dtype)
    outs = pl.pallas_call(
        functools.partial(_forward_kernel, steps=steps, cols=cols, surrogate=surrogate),
        grid=(rows // BLOCK_ROWS,),
        in_specs=[
            _rows_spec(steps, n_pad),
            pl.BlockSpec((BLOCK_ROWS, n_pad), lambda i: (i, 0)),
            _whole((n_pad, n_pad)),
            _whole((8, n_pad)),
        ],
        out_specs=[_rows_spec(steps, n_pad)] * 3,
        out_shape=[stack] * 3,
        interpret=pallas_support.interpret(),
        compiler_params=_TRITON,
        name="pi_recurrence_forward",
    )(drive, start, w, table)
    shape = (steps,) + batch_shape + (n_h,)
    return tuple(x[:, :n_rows, :n_h].reshape(shape) for x in outs)


def _backward(cell: CellParams, per_step, latent0, cols: int):
    steps, n_h = per_step[0].shape[0], latent0.shape[-1]
    batch_shape = latent0.shape[:-1]
    n_rows = math.prod(batch_shape)
    rows = pallas_support.round_up(n_rows, BLOCK_ROWS)
    n_pad = pallas_support.units_padded(n_h)
    dtype = per_step[0].dtype
    stacks = [_pad_stack(x, rows, n_pad) for x in per_step]
    w_t = jnp.pad(cell.w_rec.T.astype(dtype), ((0, n_pad - n_h),) * 2)
    table = _unit_table(cell, n_pad, dtype)
    tiles = rows // BLOCK_ROWS
    drive_bar, latent0_bar, sums = pl.pallas_call(
        functools.partial(_backward_kernel, steps=steps, cols=cols),
        grid=(tiles,),
        in_specs=[_rows_spec(steps, n_pad)] * 7
        + [_whole((n_pad, n_pad)), _whole((8, n_pad))],
        out_specs=[
            _rows_spec(steps, n_pad),
            pl.BlockSpec((BLOCK_ROWS, n_pad), lambda i: (i, 0)),
            pl.BlockSpec((3, n_pad), lambda i: (0, i)),
        ],
        out_shape=[
            jax.ShapeDtypeStruct((steps, rows, n_pad), dtype),
            jax.ShapeDtypeStruct((rows, n_pad), dtype),
            jax.ShapeDtypeStruct((3, tiles * n_pad), dtype),
        ],
        interpret=pallas_support.interpret(),
        compiler_params=_TRITON,
        name="pi_recurrence_backward",
    )(*stacks, w_t, table)
    drive_bar = drive_bar[:, :n_rows, :n_h].reshape((steps,) + batch_shape + (n_h,))
    latent0_bar = latent0_bar[:n_rows, :n_h].reshape(latent0.shape)
    sums = jnp.sum(sums.reshape(3, tiles, n_pad)[:, :, :n_h], axis=1)  # over tiles
    return drive_bar, latent0_bar, sums


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def recurrence(
    cell: CellParams,
    drive_in: jax.Array,
    latent0: jax.Array,
    surrogate: str,
    cols: int = COLUMNS,
):
    """:func:`mpjax.pi.fused.recurrence` as two Pallas kernels (same arguments,
    values and gradients up to matmul rounding).

    Args:
        cell: :class:`~mpjax.pi.cells.CellParams` (per-unit vectors with leading
            unit axes against ``latent0``, as ``fused.recurrence`` takes them).
        drive_in: ``[T, ..., n_h]`` input drive ``W_in v_t``, time-major.
        latent0: ``[..., n_h]`` the start latent ``g_1``.
        surrogate: surrogate shape (static).
        cols: units per register-resident column block (static; a power of two).

    Returns:
        ``(membrane, spikes, latent)``, each ``[T, ..., n_h]`` (steps 2..T+1).
    """
    return _forward(cell, drive_in, latent0, cols, surrogate)


def _recurrence_fwd(cell, drive_in, latent0, surrogate, cols):
    outs = _forward(cell, drive_in, latent0, cols, surrogate)
    return outs, (cell, drive_in, latent0) + tuple(outs)


def _recurrence_bwd(surrogate, cols, residuals, cotangents):
    cell, latent0 = residuals[0], residuals[2]
    latent_prev, per_step = fused.backward_terms(residuals, cotangents, surrogate)
    drive_bar, latent0_bar, sums = _backward(cell, per_step, latent0, cols)
    n_h = latent0.shape[-1]
    threshold_bar = sums[0].reshape((1,) * (latent0.ndim - 1) + (n_h,))
    cell_bar = fused.cell_cotangent(
        cell, latent_prev, drive_bar, threshold_bar, sums[1], sums[2]
    )
    return cell_bar, drive_bar, latent0_bar


recurrence.defvjp(_recurrence_fwd, _recurrence_bwd)
