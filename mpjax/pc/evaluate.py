"""Evaluation of a trained PC run (paper Methods, "Metrics" and "Downstream tasks").

For every frame ``t >= 2`` of the held-out trajectories (non-overlapping windows), the
latent ``h_t`` (S's output that predicted frame ``t``, flattened ``h w C``) is paired
with the frame's true world position. From these:

* ``H(k)``, ``LCMC(k)`` (``mpjax.metrics.neighborhood_scores``) of latents vs positions;
* the absolute-position probe (conv-pooling block + two linear layers, as Gornet &
  Thomson) trained on training-trajectory latents, scored on the held-out ones
  (``mpjax.metrics.probe``);
* the next-image error (per-frame MSE for ``t >= 2``, eval-mode BatchNorm) and, with a
  geometric constraint, the position head's distance to its target code;
* figures: ``neighborhood.png`` (H(k), LCMC(k)), ``predictions.png`` (predicted frames
  beside the truth), ``probe.png`` (probe error over the environment) and
  ``latent_pca.png`` (first two principal components coloured by position).

Everything is written to ``RUN_DIR/eval.json`` (atomically) and ``RUN_DIR/figures/``.
"""

from __future__ import annotations

import dataclasses
import functools
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from mpjax import motion
from mpjax.errors import require
from mpjax.io import atomic_save_npz, atomic_write_bytes, atomic_write_json
from mpjax.metrics import probe as probe_lib
from mpjax.metrics.neighborhood import neighborhood_scores
from mpjax.pc import data as data_lib
from mpjax.pc import losses
from mpjax.pc import model as model_lib
from mpjax.pc import step as step_lib
from mpjax.pc import train as train_lib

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


def collect(setup, state, source, traj, windows, batch_size: int, length: int):
    """Eval-mode pass over ``windows``.

    Returns:
        dict of host arrays: ``latent [n, D]``, ``position [n, 2]`` (world m),
        ``frame_error [n]`` (next-image MSE), ``head_error [n]`` (position head vs
        target, NaN without a constraint), ``window [n]`` and ``sample`` (a few
        predicted/true frame pairs for the figure), with ``n = windows x (T - 1)``.
    """
    forward = _forward_fn(setup)
    loader = data_lib.Loader(traj, windows, length, batch_size, shuffle=False)
    latents, positions, errors, heads, sample = [], [], [], [], None
    for batch in loader.epoch(0):
        latent, err, head, predicted = jax.device_get(
            forward(state.params, state.model_state, batch, source)
        )
        latents.append(latent.reshape(-1, latent.shape[-1]))
        positions.append(batch["position"][:, 1:].reshape(-1, 2))
        errors.append(err.reshape(-1))
        heads.append(head.reshape(-1))
        if sample is None:
            sample = (predicted[0], batch["frames"][0, 1:])
    return {
        "latent": np.concatenate(latents).astype(np.float32),
        "position": np.concatenate(positions).astype(np.float64),
        "frame_error": np.concatenate(errors),
        "head_error": np.concatenate(heads),
        "sample": sample,
    }


@functools.lru_cache(maxsize=8)
def _forward_fn(setup):
    """The jitted eval-mode forward of :func:`collect` (one compile per setup, shared
    by the final state and every snapshot)."""
    cfg = setup.cfg
    length = cfg.model.seq_len

    @jax.jit
    def forward(params, model_state, batch, source):
        frames = batch["frames"].astype(jnp.float32) / 255.0
        velocity = batch["velocity"] if cfg.model.velocity_input else None
        out, _ = model_lib.apply(
            params, model_state, frames, cfg.model, False, velocity
        )
        err = jax.vmap(losses.per_frame_image_error)(out.predicted, frames[:, 1:])
        target = step_lib.geo_targets(setup, source, batch)
        if target is not None:
            centres = step_lib.place_centres(setup, source)
            head = jnp.linalg.norm(
                motion.decode(out.logits, centres)
                - motion.decode(target.log_prob, centres),
                axis=-1,
            )
        else:
            head = jnp.full(err.shape, jnp.nan)
        latent = out.latent[:, :-1].reshape(out.latent.shape[0], length - 1, -1)
        return latent, err, head, out.predicted

    return forward


def _subsample(n: int, cap: int, seed: int) -> np.ndarray:
    if n <= cap:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, cap, replace=False))


def position_probe(
    train_latent, train_pos, test_latent, test_pos, latent_shape, cfg: EvalConfig
) -> dict:
    """The paper's absolute-position probe (``mpjax.metrics.probe``) fitted on
    ``train_latent [n, D]`` / ``train_pos [n, 2]`` and scored on the test pair;
    ``latent_shape`` is ``(h, w, C)`` with ``D = h w C``. Errors in metres."""
    h, w, c = latent_shape
    result = probe_lib.evaluate_probe(
        jax.random.key(cfg.seed),
        train_latent.reshape(-1, h, w, c),
        train_pos.astype(np.float32),
        test_latent.reshape(-1, h, w, c),
        test_pos.astype(np.float32),
        steps=cfg.probe_steps,
        config=_probe_config(cfg),
    )
    return _probe_summary(result, test_pos)


def position_probes(
    train_latents, train_pos, test_latents, test_pos, latent_shape, cfg
):
    """:func:`position_probe` for ``S`` states, the probes trained in one program
    (``mpjax.metrics.probe.evaluate_probes``, each with the key of ``cfg.seed``).

    Args:
        train_latents: ``[S, n, D]``; train_pos: ``[S, n, 2]``.
        test_latents: ``[S, m, D]``; test_pos: ``[S, m, 2]``.
        latent_shape: ``(h, w, C)`` with ``D = h w C``.
        cfg: evaluation settings.

    Returns:
        ``S`` dicts, each as :func:`position_probe` returns.
    """
    h, w, c = latent_shape
    n_states = len(train_latents)
    results = probe_lib.evaluate_probes(
        _repeated_key(cfg.seed, n_states),
        np.stack(train_latents).reshape(n_states, -1, h, w, c),
        np.stack(train_pos).astype(np.float32),
        np.stack(test_latents).reshape(n_states, -1, h, w, c),
        np.stack(test_pos).astype(np.float32),
        steps=cfg.probe_steps,
        config=_probe_config(cfg),
    )
    return [
        _probe_summary(result, pos)
        for result, pos in zip(results, test_pos, strict=True)
    ]


def _repeated_key(seed: int, n: int):
    """``[n]`` copies of ``jax.random.key(seed)`` (wrapped from its raw data: stacked
    typed keys count as consumed for the key-reuse checker)."""
    key = jax.random.key(seed)
    data = np.asarray(jax.random.key_data(key))
    return jax.random.wrap_key_data(
        np.repeat(data[None], n, axis=0), impl=jax.random.key_impl(key)
    )


def _probe_config(cfg: EvalConfig) -> probe_lib.ProbeConfig:
    return probe_lib.ProbeConfig(
        conv_channels=cfg.probe_channels, hidden=cfg.probe_hidden
    )


def _probe_summary(result: dict, test_pos) -> dict:
    """A probe result as host values: arrays as NumPy, scalars as floats."""
    out = {"kind": "conv-pool + 2 linear (mpjax.metrics.probe)"}
    for k, v in dict(result).items():
        out[k] = np.asarray(v) if np.ndim(v) else float(v)
    if "errors" not in out and "predicted" in out:
        out["errors"] = np.linalg.norm(out["predicted"] - test_pos, axis=-1)
    if "mean_error_m" not in out and "errors" in out:
        out["mean_error_m"] = float(np.mean(out["errors"]))
    return out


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
                finals[item.run] = (item.val, item.train, probe)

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


REPORTED = ("H", "LCMC", "H_mean", "LCMC_mean", "next_image_error", "position_error_m")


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
    val_w: Any
    probe_w: Any
    length: int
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
    metrics: dict  # n_frames, ks, H, LCMC, T, C, next-image and head errors
    val: dict  # collect() of the held-out windows
    train: dict  # collect() of the probe-training windows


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
    val_w = data_lib.split_windows(traj, length, "val", tcfg.val_fraction)
    train_w = data_lib.split_windows(traj, length, "train", tcfg.val_fraction)
    if val_w.robot.size == 0:
        val_w = train_w
    log(f"pc eval: {val_w.robot.size} held-out windows, {train_w.robot.size} training")
    keep = _subsample(
        train_w.robot.size, max(1, cfg.probe_frames // (length - 1)), cfg.seed
    )
    probe_w = data_lib.Windows(train_w.robot[keep], train_w.start[keep])
    context = _Context(setup, source, traj, val_w, probe_w, length, cfg, log)
    return _Run(run_dir, data_dir, tcfg, context, state)


def _collect_state(run: int, epoch, state, context: _Context) -> _Collected:
    """Latents, neighbourhood scores and image errors of one parameter state."""
    setup, source, traj, val_w, probe_w, length, cfg, log = context
    val = collect(setup, state, source, traj, val_w, cfg.batch_size, length)
    train = collect(setup, state, source, traj, probe_w, cfg.batch_size, length)
    n = val["latent"].shape[0]
    idx = _subsample(n, cfg.max_frames, cfg.seed)
    ks = tuple(k for k in cfg.ks if 1 <= k < len(idx) / 2)
    require(bool(ks), f"too few held-out frames ({len(idx)}) for any k in {cfg.ks}")
    log(f"pc eval: neighbourhood scores on {len(idx)} frames, k = {ks[0]}..{ks[-1]}")
    scores = neighborhood_scores(val["position"][idx], val["latent"][idx], ks)
    scores = {k: np.asarray(v, np.float64) for k, v in scores.items()}
    metrics = {
        "n_frames": int(n),
        "n_frames_neighborhood": int(len(idx)),
        "ks": list(ks),
        **{name: scores[name].tolist() for name in ("H", "LCMC", "T", "C")},
        "H_mean": float(np.mean(scores["H"])),
        "LCMC_mean": float(np.mean(scores["LCMC"])),
        "next_image_error": float(np.mean(val["frame_error"])),
        "head_error": float(np.nanmean(val["head_error"]))
        if np.isfinite(val["head_error"]).any()
        else None,
    }
    return _Collected(run, epoch, metrics, val, train)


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


def _write_run(run: _Run, final: dict, rows: list, val, train, probe) -> dict:
    """Write ``run``'s ``epoch_metrics.json`` (``rows``: one per snapshot), figures,
    latents and ``eval.json`` (``final``: the final checkpoint's metrics, ``val`` /
    ``train`` / ``probe`` its collected windows and probe); returns the summary."""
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
    if cfg.figures:
        _figures(run_dir / "figures", summary, val, probe)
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
        f"{summary['next_image_error']:.5f}"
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
        values = [r[key] for r in rows if r[key] is not None]
        return np.mean(values, axis=0).tolist() if values else None

    return {
        "map_epochs": [r["epoch"] for r in map_rows],
        "position_epochs": [r["epoch"] for r in pos_rows],
        "H_mean": mean(map_rows, "H_mean"),
        "LCMC_mean": mean(map_rows, "LCMC_mean"),
        "H": mean(map_rows, "H"),
        "LCMC": mean(map_rows, "LCMC"),
        "next_image_error": mean(map_rows, "next_image_error"),
        "position_error_m": mean(pos_rows, "position_error_m"),
        "head_error": mean(pos_rows, "head_error"),
    }


def _figures(folder: Path, summary: dict, val: dict, probe: dict) -> None:
    """``neighborhood.png``, ``predictions.png``, ``probe.png`` and
    ``latent_pca.png`` in ``folder``."""

    def save(fig, name):
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
        atomic_write_bytes(folder / name, buffer.getvalue())

    def subplots(rows, cols, figsize, **kw):
        fig = Figure(figsize=figsize)
        return fig, fig.subplots(rows, cols, **kw)

    fig, axes = subplots(1, 2, (9, 3.4))
    axes[0].plot(summary["ks"], summary["H"], marker="o")
    axes[0].set(xlabel="k", ylabel="H(k)", title="trustworthiness/continuity")
    axes[1].plot(summary["ks"], summary["LCMC"], marker="o")
    axes[1].set(xlabel="k", ylabel="LCMC(k)", title="local continuity")
    save(fig, "neighborhood.png")

    predicted, truth = val["sample"]
    steps = predicted.shape[0]
    fig, axes = subplots(2, steps, (1.3 * steps, 2.8), squeeze=False)
    for t in range(steps):
        axes[0, t].imshow(np.clip(truth[t], 0, 255).astype(np.uint8))
        axes[1, t].imshow(np.clip(predicted[t], 0, 1))
        axes[0, t].set_title(f"t={t + 2}", fontsize=7)
        for a in axes[:, t]:
            a.axis("off")
    axes[0, 0].text(-0.2, 0.5, "true", transform=axes[0, 0].transAxes, ha="right")
    axes[1, 0].text(-0.2, 0.5, "pred", transform=axes[1, 0].transAxes, ha="right")
    save(fig, "predictions.png")

    pos = val["position"]
    fig, ax = subplots(1, 1, (4.2, 3.6))
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=probe["errors"], s=4, cmap="magma")
    fig.colorbar(sc, ax=ax, label="probe error (m)")
    ax.set(
        xlabel="x (m)", ylabel="y (m)", title="absolute-position probe", aspect="equal"
    )
    save(fig, "probe.png")

    lat = val["latent"][: min(len(pos), 5000)].astype(np.float64)
    lat = lat - lat.mean(0)
    _, _, vt = np.linalg.svd(lat, full_matrices=False)
    pcs = lat @ vt[:2].T
    fig, axes = subplots(1, 2, (8, 3.6))
    for i, a in enumerate(axes):
        sc = a.scatter(pcs[:, 0], pcs[:, 1], c=pos[: len(pcs), i], s=3, cmap="viridis")
        fig.colorbar(sc, ax=a, label=f"{'xy'[i]} (m)")
        a.set(xlabel="PC 1", ylabel="PC 2", title=f"latent PCA coloured by {'xy'[i]}")
    save(fig, "latent_pca.png")
