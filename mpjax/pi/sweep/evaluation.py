"""Evaluation of every sweep configuration on the same held-out trajectories: test
error, latent ratemaps and gridness, as one compiled, sharded program.

The test error uses ``eval_trajectories`` held-out trajectories. The ratemaps average
``ratemap_samples_per_bin`` positions a bin (500, the reference analysis's; about 10
with the 500 held-out trajectories alone): a ``lax.scan`` inside the program draws
fresh trajectories chunk by chunk (``batch_size`` each, the same for every
configuration) and accumulates per-bin sums, so the memory stays that of one chunk.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.metrics import gridness
from mpjax.metrics.ratemap import (
    BinnedSums,
    add_sums,
    binned_sums,
    coverage,
    maps_from_sums,
    trajectories_for,
)
from mpjax.motion.place_cells import decode
from mpjax.motion.trajectory import sample_trajectories
from mpjax.pi import model, step
from mpjax.pi.sweep.plan import SweepPlan, config_sharding
from mpjax.pi.sweep.program import TRACE_COUNTS

_sample = jax.jit(sample_trajectories, static_argnums=(1, 2))
RATEMAP_STREAM = 1  # ratemap trajectories: fold_in(fold_in(key(eval_seed), 1), chunk)


def eval_trajectories(settings, traj_cfg):
    """The held-out trajectories shared by every configuration (fixed ``eval_seed``;
    one compiled sampler per size, reused by every call)."""
    key = jax.random.key(settings.eval_seed)
    return _sample(key, traj_cfg, settings.eval_trajectories)


def _decode_batch(params, hparams, cfg, velocity, position):
    """``(decoded [b, T, 2], latent [b, T+1, n_h])`` of a batch of trajectories
    started at their first positions' code."""
    start = step.batch_targets(hparams, cfg, position[:, 0])
    out = jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
        params, hparams, cfg, velocity, start
    )
    return decode(out.logits, hparams.centres, cfg.decode_k), out.latent


def ratemap_sums(
    params, hparams, key, cfg, traj_cfg, n_bins: int, n_chunks: int, chunk: int
) -> BinnedSums:
    """Per-bin sums of the latent states ``g_2 .. g_{T+1}`` of ONE configuration over
    ``n_chunks x chunk`` fresh trajectories, one ``lax.scan`` step per chunk.

    Chunk ``i`` is drawn from ``fold_in(key, i)``; the trajectories do not depend on
    the configuration, so under ``vmap`` they are drawn once for all of them.

    Returns:
        :class:`~mpjax.metrics.ratemap.BinnedSums` over ``n_bins x n_bins`` bins of
        ``[-arena/2, arena/2]^2``, ``U = n_hidden``.
    """
    half = traj_cfg.arena_size / 2
    bounds = (-half, half, -half, half)

    def one_chunk(sums, i):
        traj = sample_trajectories(jax.random.fold_in(key, i), traj_cfg, chunk)
        start = step.batch_targets(hparams, cfg, traj.position[:, 0])
        latent0 = model.initial_latent(params, hparams, start)  # [b, n_h]
        _, _, latent = model.run_core(params, hparams, cfg, traj.velocity, latent0)
        new = binned_sums(  # [b, T, n_h] at positions 1..T
            traj.position[:, 1:].reshape(-1, 2),
            latent.reshape(-1, latent.shape[-1]),
            bounds,
            n_bins,
        )
        return add_sums(sums, new), None

    n_cells, dtype = n_bins * n_bins, jnp.result_type(float)
    zeros = BinnedSums(
        total=jnp.zeros((n_cells, cfg.n_hidden), dtype),
        count=jnp.zeros((n_cells, cfg.n_hidden), dtype),
        visits=jnp.zeros((n_cells,), dtype),
    )
    sums, _ = jax.lax.scan(one_chunk, zeros, jnp.arange(n_chunks))
    return sums


def evaluate_config(
    params,
    hparams,
    velocity,
    position,
    cfg,
    n_bins: int,
    arena_size: float,
    batch: int = 100,
    traj_cfg=None,
    ratemap_key=None,
    ratemap_chunks: int = 0,
    ratemap_chunk: int = 0,
):
    """Test error, latent ratemaps and gridness of ONE configuration (vmap over them).

    Args:
        params: padded PI params of the configuration.
        hparams: its padded ``PIHparams``.
        velocity: ``[N, T, 2]`` held-out per-step displacements (m).
        position: ``[N, T+1, 2]`` held-out positions (m).
        cfg: padded ``PIConfig`` (static).
        n_bins: ratemap bins per side over ``[-arena/2, arena/2]^2``.
        arena_size: arena side (m).
        batch: trajectories per evaluation batch (bounds the logits' memory).
        traj_cfg: trajectory config of the ratemap trajectories (static).
        ratemap_key: key of the ratemap trajectories.
        ratemap_chunks: chunks of fresh trajectories binned into the ratemaps (static;
            0: bin the held-out trajectories themselves).
        ratemap_chunk: trajectories per chunk (static).

    Returns:
        dict: ``error_cm`` [] mean top-k decoded error over all predicted steps (the
        training metric ``error_cm`` on held-out data), ``error_cm_t`` [T] per step,
        ``ratemaps`` [n_hidden, n_bins, n_bins] of the latent states ``g_2 ..
        g_{T+1}`` (after each velocity step; the start state is the start code's),
        ``hex``/``square`` [n_hidden] gridness (NaN for padded units),
        ``ratemap_samples_per_bin`` [] the mean positions a bin averages and
        ``ratemap_empty_fraction`` [] the fraction of bins without one. All NaN when
        the parameters are not finite (a diverged configuration), whose decoding
        would otherwise report an arbitrary cell's error.
    """
    n, steps = velocity.shape[0], velocity.shape[1]
    n_batches = -(-n // batch)
    pad = n_batches * batch - n
    vel = jnp.pad(velocity, ((0, pad), (0, 0), (0, 0)))
    pos = jnp.pad(position, ((0, pad), (0, 0), (0, 0)))
    vel = vel.reshape(n_batches, batch, steps, 2)
    pos = pos.reshape(n_batches, batch, steps + 1, 2)

    def one_batch(inputs):
        v, p = inputs
        decoded, latent = _decode_batch(params, hparams, cfg, v, p)
        err = jnp.linalg.norm(decoded - p[:, 1:], axis=-1)  # [b, T] metres
        return err, latent

    err, latent = jax.lax.map(one_batch, (vel, pos))
    err = err.reshape(-1, steps)[:n]
    latent = latent.reshape(n_batches * batch, steps + 1, -1)[:n]
    result = {
        "error_cm": 100.0 * jnp.mean(err),
        "error_cm_t": 100.0 * jnp.mean(err, axis=0),
    }
    half = arena_size / 2
    if ratemap_chunks:
        sums = ratemap_sums(
            params,
            hparams,
            ratemap_key,
            cfg,
            traj_cfg,
            n_bins,
            ratemap_chunks,
            ratemap_chunk,
        )
    else:
        sums = binned_sums(  # the states after each velocity step, g_2 .. g_{T+1}
            position[:, 1:].reshape(-1, 2),
            latent[:, 1:].reshape(-1, latent.shape[-1]),
            (-half, half, -half, half),
            n_bins,
        )
    maps = maps_from_sums(sums, n_bins)
    hexs, squares = jax.vmap(gridness.gridness)(maps)
    real = hparams.hidden_mask > 0
    result["ratemaps"] = maps
    samples, empty = coverage(sums.visits)
    result["ratemap_samples_per_bin"] = samples
    result["ratemap_empty_fraction"] = empty
    result["hex"] = jnp.where(real, hexs, jnp.nan)
    result["square"] = jnp.where(real, squares, jnp.nan)
    finite = jnp.all(
        jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(params)])
    )
    return jax.tree.map(lambda x: jnp.where(finite, x, jnp.nan), result)


def ratemap_chunks(settings, traj_cfg) -> int:
    """Chunks of ``batch_size`` fresh trajectories that give at least
    ``ratemap_samples_per_bin`` positions a bin on average (0 when it is 0)."""
    if not settings.ratemap_samples_per_bin:
        return 0
    needed = trajectories_for(
        settings.ratemap_samples_per_bin, settings.ratemap_bins, traj_cfg.n_steps
    )
    return math.ceil(needed / settings.batch_size)


@functools.lru_cache(maxsize=8)
def _eval_program(
    cfg, traj_cfg, n_trajectories, eval_seed, n_bins, mesh, n_chunks=0, chunk=0
):
    trajs = _sample(jax.random.key(eval_seed), traj_cfg, n_trajectories)
    ev = functools.partial(
        evaluate_config,
        velocity=trajs.velocity,
        position=trajs.position,
        cfg=cfg,
        n_bins=n_bins,
        arena_size=traj_cfg.arena_size,
        batch=min(100, n_trajectories),
        traj_cfg=traj_cfg,
        ratemap_chunks=n_chunks,
        ratemap_chunk=chunk,
    )

    def program(params, hparams):
        TRACE_COUNTS["eval"] += 1
        key = jax.random.fold_in(jax.random.key(eval_seed), RATEMAP_STREAM)
        return jax.vmap(functools.partial(ev, ratemap_key=key))(params, hparams)

    sharding = config_sharding(mesh)
    return jax.jit(program, in_shardings=sharding, out_shardings=sharding)


def make_eval_program(plan: SweepPlan):
    """Compiled evaluation of every configuration: ``(params[C], hparams[C]) -> dict``.

    All configurations see the same ``eval_trajectories`` held-out trajectories
    (``eval_seed``), so their errors are directly comparable, and their ratemaps bin
    the same :func:`ratemap_chunks` chunks of fresh trajectories.
    """
    s = plan.spec.settings
    return _eval_program(
        plan.cfg,
        plan.traj_cfg,
        s.eval_trajectories,
        s.eval_seed,
        s.ratemap_bins,
        plan.mesh,
        ratemap_chunks(s, plan.traj_cfg),
        s.batch_size,
    )


@functools.lru_cache(maxsize=8)
def _decode_program(cfg):
    def program(params, hparams, velocity, position):
        return _decode_batch(params, hparams, cfg, velocity, position)[0]

    return jax.jit(program)


def decoded_positions(result, index: int, n_trajectories: int = 1):
    """``(true [n, T+1, 2], decoded [n, T, 2])`` host arrays (metres): configuration
    ``index`` of a finished ``SweepResult`` on ``n`` held-out trajectories, decoded
    with its padded parameters by one jitted program that every configuration of the
    sweep shares (the padding leaves the decoding unchanged)."""
    plan = result.plan
    params = jax.tree_util.tree_map(lambda x: x[index], result.carry.state.params)
    hparams = jax.tree_util.tree_map(lambda x: x[index], plan.hparams)
    settings = dataclasses.replace(plan.spec.settings, eval_trajectories=n_trajectories)
    trajs = eval_trajectories(settings, plan.traj_cfg)
    decoded = _decode_program(plan.cfg)(params, hparams, trajs.velocity, trajs.position)
    return np.asarray(trajs.position), np.asarray(decoded)


def summarise_gridness(hex_scores, square_scores, threshold: float = 0.3) -> dict:
    """Per-configuration gridness summary over real units (NaN-aware numpy).

    Returns:
        ``hex_mean``, ``hex_max``, ``hex_frac`` (fraction of units with hex score above
        ``threshold``), and the same for ``square``.
    """
    out = {}
    for name, scores in (("hex", hex_scores), ("square", square_scores)):
        scores = np.asarray(scores, np.float64)
        real = scores[np.isfinite(scores)]
        for stat in ("mean", "max", "frac"):
            out[f"{name}_{stat}"] = math.nan
        if real.size:
            out[f"{name}_mean"] = float(real.mean())
            out[f"{name}_max"] = float(real.max())
            out[f"{name}_frac"] = float((real > threshold).mean())
    return out
