"""Evaluation of a trained PC run (paper Methods, "Metrics" and "Downstream tasks").

Latents are collected and scored by :mod:`mpjax.pc.latents` under two protocols: the
primary ``"last-step"`` score (the last latent of every stride-1 window over the
held-out robots) and the ``"all-steps"`` score (every latent of non-overlapping
held-out windows pooled, ``eval.json["all_steps"]``). From them:

* ``H(k)``, ``LCMC(k)`` (``mpjax.metrics.neighborhood_scores``) of latents vs positions;
* the absolute-position probe (conv-pooling block + two linear layers, as Gornet &
  Thomson) fitted on training-robot latents, scored on the held-out ones
  (``mpjax.metrics.probe``), beside its trivial baseline (the mean position);
* the next-image error in ``[0, 1]`` and in standardised pixel units, and, with a
  geometric constraint, the position head's distance to its target code;
* the share of the all-steps latents' variance explained by the step index;
* baselines on the same held-out frames (``eval.json["baselines"]``): the standardised
  raw frame as the latent, and the run's model at its initialisation;
* figures (:mod:`mpjax.pc.eval_figures`).

Everything is written to ``RUN_DIR/eval.json`` (atomically) and ``RUN_DIR/figures/``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from mpjax.errors import require
from mpjax.io import atomic_save_npz, atomic_write_json
from mpjax.pc import data as data_lib
from mpjax.pc import eval_figures
from mpjax.pc import latents as latents_lib
from mpjax.pc import step as step_lib
from mpjax.pc import train as train_lib
from mpjax.pc.probes import position_probe, position_probes

DEFAULT_KS = tuple(range(5, 105, 5))


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Settings of ``mpjax pc eval``.

    Attributes:
        ks: neighbourhood sizes (those ``>= n/2`` are dropped).
        max_frames: cap on held-out frames used for H/LCMC (evenly subsampled).
        probe_frames: cap on training frames used to fit the probe.
        probe_steps: probe optimisation steps.
        probe_channels, probe_hidden: the probe's conv channels and hidden width
            (``mpjax.metrics.probe.ProbeConfig``; defaults as there).
        batch_size: windows per forward pass.
        seed: probe initialisation / subsampling seed.
        figures: write figures.
        save_latents: also write ``RUN_DIR/latents.npz`` (held-out and probe-training
            latents with their positions; used by the landmark experiment).
        map_epochs: the final epochs over which H, LCMC and the next-image error are
            averaged (paper: 10), from the run's snapshots.
        position_epochs: the final epochs over which the position errors are
            averaged (paper: 20).
        probe_batch: most states (final checkpoint and snapshots, of one or several
            runs) whose position probes are trained in one program; 1 trains one
            after another. Their latents are held at once: about ``probe_batch x
            (probe_frames + held-out frames) x h w C x 4`` bytes.
        baselines: also score the raw frames and the untrained model (final state).
    """

    ks: tuple[int, ...] = DEFAULT_KS
    max_frames: int = 20000
    probe_frames: int = 20000
    probe_steps: int = 2000
    probe_channels: int = 64
    probe_hidden: int = 256
    batch_size: int = 16
    seed: int = 0
    figures: bool = True
    save_latents: bool = False
    map_epochs: int = 10
    position_epochs: int = 20
    probe_batch: int = 16
    baselines: bool = True


def smoke_config(cfg: EvalConfig = EvalConfig()) -> EvalConfig:
    """Few frames, a short probe and two final epochs: seconds on CPU."""
    return dataclasses.replace(
        cfg,
        ks=(2, 4, 6, 8, 10),
        max_frames=2000,
        probe_frames=2000,
        probe_steps=100,
        probe_channels=16,
        probe_hidden=64,
        map_epochs=2,
        position_epochs=2,
    )


def cpu_config(cfg: EvalConfig = EvalConfig()) -> EvalConfig:
    """The CPU reduced size: fewer frames and a shorter, narrower probe."""
    return dataclasses.replace(
        cfg,
        max_frames=4000,
        probe_frames=4000,
        probe_steps=500,
        probe_channels=32,
        probe_hidden=128,
    )


def evaluate(
    run_dir: str | Path,
    data_dir: str | Path | None = None,
    cfg: EvalConfig = EvalConfig(),
    progress: bool = True,
) -> dict:
    """Evaluate ``run_dir``; writes ``eval.json`` and figures and returns the summary.

    The final checkpoint and the final-epoch snapshots are scored together, their
    position probes trained in batched calls of up to ``cfg.probe_batch`` states.

    Args:
        run_dir: a ``mpjax pc train`` run directory.
        data_dir: dataset to evaluate on (default: the one the run trained on).
        cfg: evaluation settings.
        progress: print a line per stage.
    """
    return evaluate_runs([run_dir], [data_dir], [cfg], progress)[0]


def evaluate_runs(
    run_dirs: Sequence[str | Path],
    data_dirs: Sequence[str | Path | None] | None = None,
    cfgs: EvalConfig | Sequence[EvalConfig] = EvalConfig(),
    progress: bool = True,
) -> list[dict]:
    """Evaluate several runs; each run's files are those :func:`evaluate` writes.

    Every state (final checkpoint, final-epoch snapshots) of every run is collected
    first; the position probes of states with the same probe inputs (latent shape,
    frame counts, probe settings: e.g. the models of one dataset) are trained in
    batched calls of up to ``probe_batch`` states (:func:`position_probes`).

    Args:
        run_dirs: ``mpjax pc train`` run directories.
        data_dirs: one dataset per run (``None``: the run's own; default all ``None``).
        cfgs: one evaluation config per run, or one for all.
        progress: print a line per stage.

    Returns:
        The summaries (as in ``eval.json``), in the order of ``run_dirs``.
    """
    run_dirs = [Path(r) for r in run_dirs]
    data_dirs = [None] * len(run_dirs) if data_dirs is None else list(data_dirs)
    cfgs = [cfgs] * len(run_dirs) if isinstance(cfgs, EvalConfig) else list(cfgs)
    require(
        len(data_dirs) == len(cfgs) == len(run_dirs),
        f"{len(run_dirs)} runs but {len(data_dirs)} datasets and {len(cfgs)} configs",
    )
    for cfg in cfgs:
        require(
            cfg.probe_batch >= 1, f"probe_batch must be >= 1, got {cfg.probe_batch}"
        )
    log = print if progress else (lambda *a, **k: None)
    runs = [
        _prepare(run_dir, data_dir, cfg, log)
        for run_dir, data_dir, cfg in zip(run_dirs, data_dirs, cfgs, strict=True)
    ]
    metrics, finals, pending, epochs = {}, {}, {}, {}

    def flush(signature):
        items = pending.pop(signature)
        context = runs[items[0].run].context
        if len(items) > 1:
            log(f"pc eval: position probes of {len(items)} states in one program")
        for item, probe in zip(items, _probes(items, context), strict=True):
            metrics[item.run, item.epoch] = _state_record(item, probe)
            if item.epoch is None:
                finals[item.run] = (item.val, item.train, item.pooled, probe)

    for index, run in enumerate(runs):
        cfg = run.context.cfg
        last = max(cfg.map_epochs, cfg.position_epochs)
        snapshots = (
            train_lib.load_snapshots(run.run_dir, run.state, last) if last > 0 else []
        )
        epochs[index] = [epoch for epoch, _ in snapshots]
        for epoch, state in [(None, run.state), *snapshots]:
            if epoch is not None:
                run.context.log(f"pc eval: snapshot of epoch {epoch}")
            item = _collect_state(index, epoch, state, run.context)
            signature = _probe_signature(item, run.context)
            pending.setdefault(signature, []).append(item)
            if len(pending[signature]) >= cfg.probe_batch:
                flush(signature)
    for signature in list(pending):
        flush(signature)
    summaries = []
    for index, run in enumerate(runs):
        rows = [{"epoch": epoch, **metrics[index, epoch]} for epoch in epochs[index]]
        summaries.append(_write_run(run, metrics[index, None], rows, *finals[index]))
    return summaries


REPORTED = (
    "H",
    "LCMC",
    "H_mean",
    "LCMC_mean",
    "next_image_error",
    "next_image_error_std",
    "position_error_m",
)


def reported_metrics(summary: dict) -> dict:
    """``summary`` with the paper's reported values: where final-epoch averages exist
    (``summary["final_epochs"]``) they replace the final-checkpoint values of
    :data:`REPORTED` (kept under ``"final_checkpoint"``)."""
    final = summary.get("final_epochs")
    if not final:
        return dict(summary, averaged_over=None)
    out = dict(summary)
    out["final_checkpoint"] = {k: summary[k] for k in REPORTED}
    out.update({k: final[k] for k in REPORTED if final.get(k) is not None})
    out["averaged_over"] = {
        "map_epochs": final["map_epochs"],
        "position_epochs": final["position_epochs"],
    }
    return out


class _Context(NamedTuple):
    """What evaluating one parameter state needs besides the state."""

    setup: Any
    source: Any
    traj: Any
    pooled_w: Any  # non-overlapping held-out windows (all-steps protocol)
    last_w: Any  # stride-1 held-out windows (last-step protocol)
    probe_w: Any  # training windows for the probe (last step)
    pixel_mean: tuple  # the training split's statistics (0-255)
    pixel_std: tuple
    cfg: EvalConfig
    log: Any


class _Run(NamedTuple):
    """One run to evaluate: its directories, config, context and final state."""

    run_dir: Path
    data_dir: Path
    tcfg: Any
    context: _Context
    state: Any


class _Collected(NamedTuple):
    """One state's latents and probe-free metrics, waiting for its position probe."""

    run: int  # index of the run
    epoch: int | None  # None: the final checkpoint
    metrics: dict  # scores of both protocols, next-image and head errors
    val: dict  # collect() of the held-out last-step windows
    train: dict  # collect() of the probe-training windows
    pooled: dict  # collect() of the held-out all-steps windows


def _prepare(run_dir: Path, data_dir, cfg: EvalConfig, log) -> _Run:
    """Load ``run_dir``'s config and final state and split its dataset."""
    tcfg, state, record = train_lib.load_run(run_dir)
    data_dir = Path(data_dir) if data_dir is not None else Path(record["data"])
    traj = data_lib.open_trajectories(data_dir)
    length = tcfg.model.seq_len
    require(
        traj.resolution == (tcfg.model.image_size,) * 2,
        f"dataset frames {traj.resolution} do not match the run's image_size "
        f"{tcfg.model.image_size}",
    )
    # The model recorded in config.json is already adapted to its source.
    _, source, pi_cfg, place_cfg = train_lib.prepare_source(tcfg)
    setup = step_lib.program_setup(tcfg, int(record["total_steps"]), pi_cfg, place_cfg)
    split = "val" if traj.split_robots("val", tcfg.val_fraction)[0].size else "train"
    frac = tcfg.val_fraction
    pooled_w = data_lib.split_windows(traj, length, split, frac)
    if split == "val" and pooled_w.robot.size == 0:
        split, pooled_w = "train", data_lib.split_windows(traj, length, "train", frac)
    last_w = latents_lib.last_step_windows(traj, length, split, frac, cfg.max_frames)
    probe_w = latents_lib.last_step_windows(
        traj, length, "train", frac, cfg.probe_frames
    )
    # the standardised error's and the raw-frame baseline's units: the run's own
    # statistics, or for a [0, 1] run those of its dataset's training split
    if tcfg.model.pixels == "standardised":
        pixel_mean, pixel_std = tcfg.model.pixel_mean, tcfg.model.pixel_std
    else:
        pixel_mean, pixel_std = train_lib.dataset_pixel_stats(
            data_dir, tcfg.val_fraction
        )
    log(
        f"pc eval: {last_w.robot.size} held-out windows (stride 1), "
        f"{probe_w.robot.size} probe-training windows"
    )
    context = _Context(
        setup,
        source,
        traj,
        pooled_w,
        last_w,
        probe_w,
        pixel_mean,
        pixel_std,
        cfg,
        log,
    )
    return _Run(run_dir, data_dir, tcfg, context, state)


def _collect(context: _Context, state, windows, last_only: bool) -> dict:
    return latents_lib.collect(
        context.setup,
        state,
        context.source,
        context.traj,
        windows,
        context.cfg.batch_size,
        context.pixel_std,
        last_only,
    )


def _errors(collected: dict) -> dict:
    head = collected["head_error"]
    return {
        "next_image_error": float(np.mean(collected["frame_error"])),
        "next_image_error_std": float(np.mean(collected["frame_error_std"])),
        "head_error": float(np.nanmean(head)) if np.isfinite(head).any() else None,
    }


def _collect_state(run: int, epoch, state, context: _Context) -> _Collected:
    """Latents, neighbourhood scores and image errors of one parameter state."""
    cfg, log = context.cfg, context.log
    val = _collect(context, state, context.last_w, True)
    train = _collect(context, state, context.probe_w, True)
    pooled = _collect(context, state, context.pooled_w, False)
    primary = latents_lib.map_scores(
        val["position"], val["latent"], cfg.ks, cfg.max_frames, cfg.seed
    )
    require(
        bool(primary["ks"]),
        f"too few held-out frames ({primary['n_frames']}) for any k in {cfg.ks}",
    )
    log(
        f"pc eval: neighbourhood scores on {primary['n_frames']} frames, "
        f"k = {primary['ks'][0]}..{primary['ks'][-1]}"
    )
    all_steps = latents_lib.map_scores(
        pooled["position"], pooled["latent"], cfg.ks, cfg.max_frames, cfg.seed
    )
    all_steps.update(_errors(pooled))
    all_steps["step_variance_share"] = latents_lib.step_variance_share(
        pooled["latent"], pooled["step"]
    )
    metrics = {
        "scoring": "last-step",
        **primary,
        **_errors(val),
        "all_steps": all_steps,
    }
    return _Collected(run, epoch, metrics, val, train, pooled)


def _baselines(run: _Run, val: dict, train: dict) -> dict:
    """Map scores and probe of the raw frames and of the untrained model on the
    frames of the last-step protocol."""
    context, tcfg = run.context, run.tcfg
    cfg = context.cfg
    offset = tcfg.model.seq_len - 1
    mean, std = context.pixel_mean, context.pixel_std
    size = tcfg.model.image_size
    pixels = (
        latents_lib.window_frames(context.traj, context.last_w, offset, mean, std),
        latents_lib.window_frames(context.traj, context.probe_w, offset, mean, std),
        (size, size, 3),
    )
    key = jax.random.key(tcfg.seed, impl="rbg")
    init = step_lib.make_init(tcfg.model, tcfg.optimizer)(
        key, step_lib.hparams_from_config(tcfg)
    )
    untrained_val = _collect(context, init, context.last_w, True)
    untrained_train = _collect(context, init, context.probe_w, True)
    untrained = (
        untrained_val["latent"],
        untrained_train["latent"],
        tcfg.model.latent_shape,
    )
    out = {}
    for name, (test, fit, shape) in (("pixels", pixels), ("untrained", untrained)):
        context.log(f"pc eval: baseline {name}")
        scores = latents_lib.map_scores(
            val["position"], test, cfg.ks, cfg.max_frames, cfg.seed
        )
        probe = position_probe(
            fit, train["position"], test, val["position"], shape, cfg
        )
        out[name] = {**scores, "position_error_m": float(probe["mean_error_m"])}
    return out


def _probe_signature(item: _Collected, context: _Context) -> tuple:
    """States with equal signatures can share one batched probe program."""
    cfg = context.cfg
    return (
        context.setup.cfg.model.latent_shape,
        item.train["latent"].shape,
        item.val["latent"].shape,
        cfg.probe_steps,
        cfg.probe_channels,
        cfg.probe_hidden,
        cfg.seed,
        cfg.probe_batch,
    )


def _probes(items: list[_Collected], context: _Context) -> list[dict]:
    """The position probes of ``items`` (one signature): one call, batched if more
    than one."""
    latent_shape = context.setup.cfg.model.latent_shape
    context.log("pc eval: position probe")
    if len(items) == 1:
        (item,) = items
        train, val = item.train, item.val
        return [
            position_probe(
                train["latent"],
                train["position"],
                val["latent"],
                val["position"],
                latent_shape,
                context.cfg,
            )
        ]
    return position_probes(
        [item.train["latent"] for item in items],
        [item.train["position"] for item in items],
        [item.val["latent"] for item in items],
        [item.val["position"] for item in items],
        latent_shape,
        context.cfg,
    )


def _state_record(item: _Collected, probe: dict) -> dict:
    """The metrics of one state (``eval.json``'s keys, in its order)."""
    metrics = dict(item.metrics)
    head_error = metrics.pop("head_error")
    return {
        **metrics,
        "position_error_m": float(probe["mean_error_m"]),
        "position_probe": probe["kind"],
        "position_baseline_m": float(probe["baseline_mean_error_m"])
        if "baseline_mean_error_m" in probe
        else None,
        "head_error": head_error,
    }


def _write_run(run: _Run, final: dict, rows: list, val, train, pooled, probe) -> dict:
    """Write ``run``'s ``epoch_metrics.json`` (``rows``: one per snapshot), figures,
    latents and ``eval.json`` (``final``: the final checkpoint's metrics, ``val`` /
    ``train`` / ``pooled`` / ``probe`` its collected windows and probe); returns the
    summary."""
    run_dir, tcfg, cfg, log = run.run_dir, run.tcfg, run.context.cfg, run.context.log
    summary = {
        "run": str(run_dir),
        "data": str(run.data_dir),
        "constraint": tcfg.constraint.kind,
        "geo_loss": tcfg.geo_loss,
        "lambda": tcfg.lambda_geo,
        **final,
    }
    if rows:
        summary["final_epochs"] = _final_epochs(rows, cfg, run_dir)
    if cfg.baselines:
        summary["baselines"] = _baselines(run, val, train)
    if cfg.figures:
        eval_figures.write_figures(run_dir / "figures", summary, val, pooled, probe)
    if cfg.save_latents:
        atomic_save_npz(
            run_dir / "latents.npz",
            val_latent=val["latent"],
            val_position=val["position"],
            train_latent=train["latent"],
            train_position=train["position"],
        )
    atomic_write_json(run_dir / "eval.json", summary)
    log(
        f"pc eval: H mean {summary['H_mean']:.4f}, "
        f"LCMC mean {summary['LCMC_mean']:.4f}, "
        f"position error {summary['position_error_m']:.4f} m, next-image error "
        f"{summary['next_image_error']:.5f} ([0, 1]), "
        f"{summary['next_image_error_std']:.4f} (standardised)"
    )
    final_epochs = summary.get("final_epochs")
    if final_epochs and final_epochs["H_mean"] is not None:
        log(
            f"pc eval: over the final {len(final_epochs['map_epochs'])} epochs H mean "
            f"{final_epochs['H_mean']:.4f}, LCMC mean {final_epochs['LCMC_mean']:.4f}, "
            f"next-image error {final_epochs['next_image_error']:.5f}; position error "
            f"over the final {len(final_epochs['position_epochs'])}: "
            f"{final_epochs['position_error_m']:.4f} m"
        )
    return summary


def _final_epochs(rows: list, cfg: EvalConfig, run_dir: Path) -> dict:
    """Write the snapshots' metrics ``rows`` (``RUN_DIR/epoch_metrics.json``) and
    return their means over the final ``map_epochs`` / ``position_epochs`` epochs
    (paper's reporting)."""
    atomic_write_json(run_dir / "epoch_metrics.json", rows)
    map_rows = rows[-cfg.map_epochs :] if cfg.map_epochs else []
    pos_rows = rows[-cfg.position_epochs :] if cfg.position_epochs else []

    def mean(rows, key):  # a float, or a list for the H(k) / LCMC(k) curves
        values = [r[key] for r in rows if r.get(key) is not None]
        return np.mean(values, axis=0).tolist() if values else None

    return {
        "map_epochs": [r["epoch"] for r in map_rows],
        "position_epochs": [r["epoch"] for r in pos_rows],
        "H_mean": mean(map_rows, "H_mean"),
        "LCMC_mean": mean(map_rows, "LCMC_mean"),
        "H": mean(map_rows, "H"),
        "LCMC": mean(map_rows, "LCMC"),
        "next_image_error": mean(map_rows, "next_image_error"),
        "next_image_error_std": mean(map_rows, "next_image_error_std"),
        "position_error_m": mean(pos_rows, "position_error_m"),
        "head_error": mean(pos_rows, "head_error"),
    }
