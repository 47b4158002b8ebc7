"""Evaluation of every sweep configuration on the same held-out trajectories: test
error, latent ratemaps and gridness, as one compiled, sharded program."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.metrics import gridness
from mpjax.motion.place_cells import decode
from mpjax.motion.trajectory import sample_trajectories
from mpjax.pi import model, step
from mpjax.pi.sweep.plan import SweepPlan, config_sharding
from mpjax.pi.sweep.program import TRACE_COUNTS

_sample = jax.jit(sample_trajectories, static_argnums=(1, 2))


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


def evaluate_config(
    params,
    hparams,
    velocity,
    position,
    cfg,
    n_bins: int,
    arena_size: float,
    batch: int = 100,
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

    Returns:
        dict: ``error_cm`` [] mean top-k decoded error over all predicted steps (the
        training metric ``error_cm`` on held-out data), ``error_cm_t`` [T] per step,
        ``ratemaps`` [n_hidden, n_bins, n_bins] of the latent states ``g_2 ..
        g_{T+1}`` (after each velocity step; the start state is the start code's),
        ``hex``/``square`` [n_hidden] gridness (NaN for padded units). All NaN when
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
    maps = gridness.ratemaps(  # the states after each velocity step, g_2 .. g_{T+1}
        position[:, 1:].reshape(-1, 2),
        latent[:, 1:].reshape(-1, latent.shape[-1]),
        bounds=(-half, half, -half, half),
        n_bins=n_bins,
    )
    hexs, squares = jax.vmap(gridness.gridness)(maps)
    real = hparams.hidden_mask > 0
    result["ratemaps"] = maps
    result["hex"] = jnp.where(real, hexs, jnp.nan)
    result["square"] = jnp.where(real, squares, jnp.nan)
    finite = jnp.all(
        jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(params)])
    )
    return jax.tree.map(lambda x: jnp.where(finite, x, jnp.nan), result)


@functools.lru_cache(maxsize=8)
def _eval_program(cfg, traj_cfg, n_trajectories, eval_seed, n_bins, mesh):
    trajs = _sample(jax.random.key(eval_seed), traj_cfg, n_trajectories)
    ev = functools.partial(
        evaluate_config,
        velocity=trajs.velocity,
        position=trajs.position,
        cfg=cfg,
        n_bins=n_bins,
        arena_size=traj_cfg.arena_size,
        batch=min(100, n_trajectories),
    )

    def program(params, hparams):
        TRACE_COUNTS["eval"] += 1
        return jax.vmap(ev)(params, hparams)

    sharding = config_sharding(mesh)
    return jax.jit(program, in_shardings=sharding, out_shardings=sharding)


def make_eval_program(plan: SweepPlan):
    """Compiled evaluation of every configuration: ``(params[C], hparams[C]) -> dict``.

    All configurations see the same ``eval_trajectories`` held-out trajectories
    (``eval_seed``), so their errors are directly comparable.
    """
    s = plan.spec.settings
    return _eval_program(
        plan.cfg,
        plan.traj_cfg,
        s.eval_trajectories,
        s.eval_seed,
        s.ratemap_bins,
        plan.mesh,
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
