"""Evaluation of a trained PI run: test error, ratemaps, gridness, figures,
``eval.json``.

* Test error: mean Euclidean distance (cm) between the top-k decoded prediction and the
  true position over fresh trajectories (a seed different from training), overall and
  per step.
* Ratemaps: mean latent activity ``g`` of every hidden unit in ``bins x bins`` spatial
  bins, accumulated batch by batch over enough fresh trajectories for
  ``ratemap_samples_per_bin`` positions a bin (500 by default, the reference analysis's;
  jitted, fixed-shape ``segment_sum``); ``eval.json`` states the mean samples per bin
  and the fraction of empty bins.
* Gridness: hexagonal (60/120 vs 30/90/150 degrees) and square (90 vs 45/135) scores
  from :mod:`mpjax.metrics.gridness` (standard autocorrelogram + ring mask + rotation
  method).
* Figures: ratemap mosaic sorted by hexagonal gridness, true vs decoded trajectories,
  training curves.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from mpjax.errors import require
from mpjax.io import atomic_save_npz, atomic_write_figure, atomic_write_json
from mpjax.metrics import gridness
from mpjax.metrics.ratemap import REFERENCE_SAMPLES_PER_BIN, trajectories_for
from mpjax.motion.place_cells import decode, decoding_floor
from mpjax.motion.trajectory import TrajectoryConfig, sample_trajectories
from mpjax.pi import model
from mpjax.pi.model import PIConfig, PIHparams
from mpjax.pi.step import batch_targets
from mpjax.pi.train import load_run_full, read_metrics


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """Settings of ``mpjax pi eval``.

    Attributes:
        n_trajectories: test trajectories for the error (per batch of ``batch_size``).
        ratemap_samples_per_bin: mean positions each ratemap bin averages (500: the
            reference analysis's, Sorscher et al. 2019); sets the number of ratemap
            trajectories unless ``ratemap_trajectories`` is given.
        ratemap_trajectories: a fixed number of trajectories accumulated into the
            ratemaps instead (0: as many as ``ratemap_samples_per_bin`` needs).
        batch_size: trajectories per jitted batch.
        bins: ratemap bins per side.
        seed: seed of the test trajectories (different from any training seed stream).
        mosaic_units: units shown in the ratemap mosaic.
        n_plot_trajectories: trajectories drawn in the trajectory figure.
    """

    n_trajectories: int = 2000
    ratemap_samples_per_bin: int = REFERENCE_SAMPLES_PER_BIN
    ratemap_trajectories: int = 0
    batch_size: int = 500
    bins: int = 32
    seed: int = 12345
    mosaic_units: int = 64
    n_plot_trajectories: int = 4

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "ratemap_trajectories":
                require(value >= 0, f"{f.name} must be >= 0, got {value}")
            elif f.name != "seed":
                require(value > 0, f"{f.name} must be positive, got {value}")

    def resolved(self, steps: int) -> EvalSettings:
        """These settings with ``ratemap_trajectories`` set: the given number, or the
        trajectories of ``steps`` binned positions that ``ratemap_samples_per_bin``
        needs over ``bins x bins`` bins."""
        if self.ratemap_trajectories:
            return self
        n = trajectories_for(self.ratemap_samples_per_bin, self.bins, steps)
        return dataclasses.replace(self, ratemap_trajectories=n)


def _predict(params, hparams, cfg: PIConfig, traj):
    start = batch_targets(hparams, cfg, traj.position[:, 0])
    return jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
        params, hparams, cfg, traj.velocity, start
    )


@partial(jax.jit, static_argnames=("cfg", "traj_cfg", "batch_size"))
def error_batch(key, params, hparams, cfg, traj_cfg, batch_size):
    """Per-step decoded error (metres) ``[B, T]`` and the decoded positions ``[B, T,
    2]``."""
    traj = sample_trajectories(key, traj_cfg, batch_size)
    out = _predict(params, hparams, cfg, traj)
    decoded = decode(out.logits, hparams.centres, cfg.decode_k)
    error = jnp.linalg.norm(decoded - traj.position[:, 1:], axis=-1)
    return error, decoded, traj.position


@partial(jax.jit, static_argnames=("cfg", "traj_cfg", "batch_size", "bins"))
def ratemap_batch(key, params, hparams, cfg, traj_cfg, batch_size, bins):
    """Sums of latent activity ``[bins*bins, n_h]`` and visit counts ``[bins*bins]``
    over the states after each velocity step, ``g_2 .. g_{T+1}`` at positions 1..T."""
    traj = sample_trajectories(key, traj_cfg, batch_size)
    out = _predict(params, hparams, cfg, traj)
    return ratemap_sums(
        traj.position[:, 1:], out.latent[:, 1:], traj_cfg.arena_size, bins
    )


def ratemap_sums(position, activity, arena_size: float, bins: int):
    """Binned sums of ``activity [..., n]`` at ``position [..., 2]`` and visit
    counts."""
    n = activity.shape[-1]
    half = arena_size / 2
    cell = jnp.clip(
        ((position + half) / arena_size * bins).astype(jnp.int32), 0, bins - 1
    )
    index = (cell[..., 1] * bins + cell[..., 0]).reshape(-1)  # row = y, column = x
    sums = jax.ops.segment_sum(activity.reshape(-1, n), index, num_segments=bins * bins)
    counts = jax.ops.segment_sum(
        jnp.ones(index.shape, jnp.float32), index, num_segments=bins * bins
    )
    return sums, counts


def compute_ratemaps(key, params, hparams, cfg, traj_cfg, settings: EvalSettings):
    """Ratemaps ``[n_h, bins(y), bins(x)]`` (mean latent per bin; unvisited bins NaN).

    Same binning as :func:`mpjax.metrics.gridness.ratemaps` (which returns the
    transpose, ``[unit, x, y]``; grid scores are invariant to it), accumulated batch by
    batch so the memory stays fixed: ``ratemap_trajectories`` of the
    :meth:`EvalSettings.resolved` settings, in batches of ``batch_size``. The visit
    counts are ``[bins(y), bins(x)]``.
    """
    settings = settings.resolved(traj_cfg.n_steps)
    n_batches = max(1, math.ceil(settings.ratemap_trajectories / settings.batch_size))
    sums, counts = 0.0, 0.0
    for k in jax.random.split(key, n_batches):
        s, c = ratemap_batch(
            k, params, hparams, cfg, traj_cfg, settings.batch_size, settings.bins
        )
        sums, counts = (
            sums + np.asarray(s, np.float64),
            counts + np.asarray(c, np.float64),
        )
    maps = np.where(counts[:, None] > 0, sums / np.maximum(counts[:, None], 1), np.nan)
    return maps.T.reshape(-1, settings.bins, settings.bins), counts.reshape(
        settings.bins, settings.bins
    )


RATEMAP_STATES = "after_each_step"  # g_2 .. g_{T+1}, recorded in eval.json


def ratemap_coverage(counts: np.ndarray) -> dict:
    """The ``eval.json`` entries of the ratemaps' visit ``counts``: the mean positions
    a bin averages and the fraction of bins without any."""
    counts = np.asarray(counts, np.float64)
    return dict(
        ratemap_samples_per_bin=float(counts.mean()),
        ratemap_empty_fraction=float(np.mean(counts == 0)),
    )


def gridness_scores(ratemaps: np.ndarray):
    """``(hexagonal [n], square [n])`` scores via
    :func:`mpjax.metrics.gridness.grid_scores`.

    ``ratemaps`` is ``[n, bins, bins]`` with NaN for unvisited bins.
    """
    hexa, square = gridness.grid_scores(jnp.asarray(ratemaps, jnp.float32))
    return np.asarray(hexa, np.float64), np.asarray(square, np.float64)


def gridness_summary(ratemaps: np.ndarray) -> dict:
    """The ``eval.json`` gridness entries of ``ratemaps [n, bins, bins]``: per-unit
    scores, means, maxima, fractions above 0.3 and the scorer's ``grid_support``."""
    hexa, square = gridness_scores(ratemaps)
    return dict(
        gridness_hexagonal_mean=float(np.nanmean(hexa)),
        gridness_hexagonal_max=float(np.nanmax(hexa)),
        gridness_square_mean=float(np.nanmean(square)),
        gridness_square_max=float(np.nanmax(square)),
        frac_hexagonal_gt_0_3=float(np.mean(hexa > 0.3)),
        frac_square_gt_0_3=float(np.mean(square > 0.3)),
        gridness_hexagonal=hexa.tolist(),
        gridness_square=square.tolist(),
        grid_support=gridness.GridScoreConfig().support,
    )


def plot_ratemaps(
    ratemaps, order, scores, path: Path, n_units: int, title: str
) -> None:
    """Mosaic of the ratemaps of ``order[:n_units]`` with their scores."""
    units = list(order[:n_units])
    cols = int(math.ceil(math.sqrt(len(units))))
    rows = int(math.ceil(len(units) / cols))
    fig = Figure(figsize=(1.3 * cols, 1.4 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, unit in zip(axes.ravel(), units, strict=False):
        ax.imshow(
            np.nan_to_num(ratemaps[unit]),
            origin="lower",
            cmap="jet",
            interpolation="gaussian",
        )
        label = f"{unit}" if scores is None else f"{unit}: {scores[unit]:.2f}"
        ax.set_title(label, fontsize=6)
    fig.suptitle(title, fontsize=9)
    atomic_write_figure(path, fig)


def plot_trajectories(true_pos, decoded, arena_size: float, path: Path) -> None:
    """True (black) vs decoded (red) trajectories, start marked."""
    n = true_pos.shape[0]
    fig = Figure(figsize=(3 * n, 3))
    axes = fig.subplots(1, n, squeeze=False)
    half = arena_size / 2
    for i, ax in enumerate(axes[0]):
        ax.plot(true_pos[i, :, 0], true_pos[i, :, 1], "k.-", lw=1, ms=3, label="true")
        ax.plot(decoded[i, :, 0], decoded[i, :, 1], "r.-", lw=1, ms=3, label="decoded")
        ax.plot(true_pos[i, 0, 0], true_pos[i, 0, 1], "go", ms=5)
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].legend(fontsize=7, loc="upper left")
    atomic_write_figure(path, fig)


def plot_training(rows: list[dict], path: Path, title: str = "") -> None:
    """Loss, KL and decoded error (cm) vs training step from metrics rows."""
    steps = [r["step"] for r in rows]
    fig = Figure(figsize=(11, 3))
    axes = fig.subplots(1, 3)
    for ax, key, label in zip(
        axes,
        ("loss_mean", "kl", "error_cm"),
        ("loss (chunk mean)", "KL (nats)", "error (cm)"),
        strict=True,
    ):
        ax.plot(steps, [r[key] for r in rows])
        ax.set_xlabel("step")
        ax.set_ylabel(label)
        if key == "error_cm":
            ax.set_yscale("log")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_write_figure(path, fig)


def evaluate_params(
    params: dict,
    hparams: PIHparams,
    cfg: PIConfig,
    traj_cfg: TrajectoryConfig,
    settings: EvalSettings = EvalSettings(),
    out_dir: str | Path | None = None,
    rows: list[dict] | None = None,
    title: str = "",
) -> dict:
    """Evaluate parameters; write figures into ``out_dir`` if given.

    Returns:
        A JSON-ready dict: ``error_cm``, ``error_cm_per_step``, ``decoding_floor_cm``,
        gridness summaries, the ratemaps' mean samples per bin and fraction of empty
        bins (``ratemap_samples_per_bin``, ``ratemap_empty_fraction``) and the
        settings (``ratemap_trajectories`` as used).
    """
    settings.validate()
    settings = settings.resolved(traj_cfg.n_steps)
    key = jax.random.key(settings.seed)
    k_err, k_map, k_floor = jax.random.split(key, 3)
    n_batches = max(1, math.ceil(settings.n_trajectories / settings.batch_size))
    errors = []
    first = None
    for k in jax.random.split(k_err, n_batches):
        error, decoded, position = error_batch(
            k, params, hparams, cfg, traj_cfg, settings.batch_size
        )
        errors.append(np.asarray(error, np.float64))
        if first is None:
            first = (np.asarray(position), np.asarray(decoded))
    errors = np.concatenate(errors)
    real = np.asarray(hparams.place_mask) > 0
    floor = decoding_floor(
        k_floor,
        jnp.asarray(np.asarray(hparams.centres)[real]),
        cfg.place_cell_config(traj_cfg.arena_size),
    )
    result = {
        "error_cm": float(100 * errors.mean()),
        "error_cm_per_step": (100 * errors.mean(0)).tolist(),
        "decoding_floor_cm": float(100 * floor),
        "n_test_trajectories": int(errors.shape[0]),
    }
    ratemaps, counts = compute_ratemaps(k_map, params, hparams, cfg, traj_cfg, settings)
    real_units = np.flatnonzero(np.asarray(hparams.hidden_mask) > 0)
    ratemaps = ratemaps[real_units]
    result.update(gridness_summary(ratemaps), ratemap_states=RATEMAP_STATES)
    result.update(ratemap_coverage(counts))
    hexa = np.asarray(result["gridness_hexagonal"])
    order = np.argsort(-np.nan_to_num(hexa, nan=-9.0))
    result["settings"] = dataclasses.asdict(settings)
    if out_dir is not None:
        out_dir = Path(out_dir)
        plot_ratemaps(
            ratemaps,
            order,
            hexa,
            out_dir / "ratemaps.png",
            settings.mosaic_units,
            f"{title} ratemaps (sorted by hexagonal gridness)".strip(),
        )
        n = settings.n_plot_trajectories
        position, decoded = first
        plot_trajectories(
            position[:n],
            np.concatenate([position[:n, :1], decoded[:n]], axis=1),
            traj_cfg.arena_size,
            out_dir / "trajectories.png",
        )
        if rows:
            plot_training(rows, out_dir / "training.png", title)
        atomic_save_npz(out_dir / "ratemaps.npz", ratemaps=ratemaps, counts=counts)
    return result


def evaluate_run(run_dir: str | Path, settings: EvalSettings = EvalSettings()) -> dict:
    """Evaluate ``RUN_DIR`` and write ``eval.json`` and the figures there."""
    settings.validate()
    run_dir = Path(run_dir)
    cfg, hparams, state, run = load_run_full(run_dir)
    rows = read_metrics(run_dir / "metrics.csv")
    result = evaluate_params(
        state.params,
        hparams,
        cfg,
        run.trajectory,
        settings,
        out_dir=run_dir,
        rows=rows,
        title=f"{run.train.variant} (n_h={cfg.n_hidden}, n_p={cfg.n_place})",
    )
    result = {"variant": run.train.variant, "step": int(state.step), **result}
    atomic_write_json(run_dir / "eval.json", result)
    return result
