"""Shared plumbing of the PI experiment scripts (fig3, fig4, figS1, figS2, pi_study).

Each experiment is a list of sweep configurations plus a report function. The sweep runs
as ONE compiled program (:mod:`mpjax.pi.sweep`), chunked, checkpointed and resumable:
re-running a script with the same ``--out`` continues where it stopped (``--steps``
may grow). Reports go to ``experiments/reports/<name>/report.md`` with PNG figures;
``--smoke`` reports go to ``experiments/reports/<name>/smoke/`` and say so in their
first line.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import platform
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

REPO = Path(__file__).resolve().parent.parent
REPORTS = REPO / "experiments" / "reports"
PAPER_STEPS = 500_000
VARIANT_LABELS = {
    "rate": "rate-based",
    "spike": "spike-based",
    "spike-lt": "spike + LT",
    "spike-am": "spike + AM",
    "brain": "brain-inspired",
}


def parser(name: str, description: str) -> argparse.ArgumentParser:
    """Common command line: --smoke, --steps, --seeds, --out, --chunk-steps, "
    "--report."""
    from mpjax.pi.choices import add_kernel_arguments  # jax-free

    p = argparse.ArgumentParser(prog=f"experiments/{name}.py", description=description)
    p.add_argument("--smoke", action="store_true", help="tiny CPU run (~1-2 min)")
    p.add_argument("--steps", type=int, default=None, help="training steps (500k)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per configuration")
    p.add_argument("--chunk-steps", type=int, default=None, help="steps per chunk")
    p.add_argument("--out", default=None, help="sweep directory (default runs/<name>)")
    p.add_argument("--report", default=None, help="report directory")
    p.add_argument("--devices", type=int, default=None, help="devices to shard over")
    p.add_argument(
        "--config-group",
        type=int,
        default=None,
        help="configurations per program call (bounds GPU memory; same results)",
    )
    p.add_argument(
        "--unroll", type=int, default=1, help="lax.scan unroll (model, trajectories)"
    )
    p.add_argument(
        "--decoder-dtype", default="float32", choices=("float32", "bfloat16")
    )
    add_kernel_arguments(p)
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="seconds of training for this call; stops (resumable), evaluates at the "
        "step reached and writes the report for it",
    )
    p.add_argument(
        "--max-chunks",
        type=int,
        default=None,
        help="stop after this many chunks (resumable; report marks the run partial)",
    )
    return p


def sizes(smoke: bool, steps: int | None, seeds: int | None, chunk: int | None):
    """``(steps, seeds, chunk_steps, settings overrides)`` for full or smoke runs."""
    from mpjax.errors import require

    for flag, value in (
        ("--steps", steps),
        ("--seeds", seeds),
        ("--chunk-steps", chunk),
    ):
        require(value is None or value >= 1, f"{flag} must be >= 1, got {value}")
    if smoke:
        steps = steps or 60
        chunk = chunk or 20
        settings = dict(batch_size=16, eval_trajectories=40, ratemap_bins=12)
        seeds = seeds or 1
    else:
        steps = steps or PAPER_STEPS
        chunk = chunk or min(1000, steps)
        settings = dict(batch_size=200, eval_trajectories=500, ratemap_bins=32)
        seeds = seeds or 3
    require(
        steps % chunk == 0,
        f"--steps {steps} must be a multiple of --chunk-steps {chunk}",
    )
    return steps, seeds, chunk, settings


def smoke_size(config: dict) -> dict:
    """Paper sizes -> smoke sizes (hidden 256/128 -> 16/8, cells 400..3600 -> 9..36)."""
    from mpjax.pi.sweep import SMOKE_HIDDEN, SMOKE_PLACE

    c = dict(config)
    c["n_hidden"] = SMOKE_HIDDEN.get(c["n_hidden"], c["n_hidden"])
    c["n_place"] = SMOKE_PLACE.get(c["n_place"], c["n_place"])
    return c


class ConfigResult(NamedTuple):
    """One configuration's results, host-side.

    Attributes:
        index: position in the sweep.
        name: run-directory name.
        config: axis values (variant, seed, n_hidden, n_place, alpha, ...).
        step: ``[n_chunks]`` steps of the history rows.
        history: metric -> ``[n_chunks]`` (last step of each chunk; ``loss_mean``).
        evals: list of ``(step, dict)`` with ``error_cm``, ``error_cm_t``, ``ratemaps``,
            ``hex``, ``square`` of this configuration.
        sweep: the :class:`mpjax.pi.sweep.SweepResult` it belongs to (``index`` in it).
    """

    index: int
    name: str
    config: dict
    step: np.ndarray
    history: dict
    evals: list
    sweep: Any = None


def split_results(result) -> list[ConfigResult]:
    """Per-configuration views of a :class:`mpjax.pi.sweep.SweepResult`."""
    out = []
    for i, name in enumerate(result.names):
        history = {
            k: np.asarray(v)[:, i] for k, v in result.history.items() if k != "step"
        }
        evals = [
            (s, {k: np.asarray(v)[i] for k, v in vals.items()})
            for s, vals in result.evals
        ]
        out.append(
            ConfigResult(
                index=i,
                name=name,
                config=dict(result.plan.spec.configs[i]),
                step=np.asarray(result.history.get("step", np.zeros(0))),
                history=history,
                evals=evals,
                sweep=result,
            )
        )
    return out


def select(results: list[ConfigResult], **values) -> list[ConfigResult]:
    """Configurations whose axis values match ``values`` (None matches a missing "
    "key)."""
    return [r for r in results if all(r.config.get(k) == v for k, v in values.items())]


def final_error(r: ConfigResult) -> float:
    """Test error (cm) at the last evaluation (NaN if none)."""
    return float(r.evals[-1][1]["error_cm"]) if r.evals else math.nan


def error_at(r: ConfigResult, step: int) -> float:
    for s, values in r.evals:
        if s == step:
            return float(values["error_cm"])
    return math.nan


def mean_sd(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if np.isfinite(x)], np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def fmt(mean: float, sd: float | None = None, digits: int = 2) -> str:
    if not np.isfinite(mean):
        return "n/a"
    if sd is None or not np.isfinite(sd) or sd == 0:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {sd:.{digits}f}"


def reduction(ours: float, baseline: float) -> float:
    """Relative error reduction in percent, ``100 (1 - ours / baseline)``."""
    if not (np.isfinite(ours) and np.isfinite(baseline)) or baseline == 0:
        return math.nan
    return 100.0 * (1.0 - ours / baseline)


def _speed_settings(args) -> dict:
    """``--unroll``/``--decoder-dtype``/``--recurrence``/``--loss-kernel``/
    ``--loss-fence``/``--time-major``/``--loss-reduction`` as sweep settings (only if
    not the default)."""
    out = {}
    model = {}
    if getattr(args, "unroll", 1) != 1:
        model["unroll"] = args.unroll
        out["trajectory"] = {"unroll": args.unroll}
    if getattr(args, "decoder_dtype", "float32") != "float32":
        model["decoder_dtype"] = args.decoder_dtype
    if getattr(args, "recurrence", "auto") != "auto":
        model["recurrence"] = args.recurrence
    if not getattr(args, "loss_fence", True):
        model["loss_fence"] = False
    if getattr(args, "time_major", False):
        model["time_major"] = True
    if getattr(args, "loss_reduction", "auto") != "auto":
        model["loss_reduction"] = args.loss_reduction
    if getattr(args, "loss_kernel", "xla") != "xla":
        model["loss_kernel"] = args.loss_kernel
    if model:
        out["model"] = model
    return out


def run(name: str, configs: list[dict], args, eval_steps=()) -> tuple[Any, list, dict]:
    """Run (or resume) the sweep of an experiment; returns (SweepResult, results, meta).

    The sweep directory is ``--out`` (default ``runs/<name>`` or ``runs/<name>-smoke``);
    an existing sweep there is resumed.
    """
    from mpjax.pi import sweep
    from mpjax.pi.sweep_spec import build_spec

    steps, seeds, chunk, settings = sizes(
        args.smoke, args.steps, args.seeds, args.chunk_steps
    )
    configs = [smoke_size(c) for c in configs] if args.smoke else configs
    expanded = []
    for c in configs:
        for seed in range(seeds):
            expanded.append({**c, "seed": seed})
    seen, unique = set(), []
    for c in expanded:
        key = repr(sorted(c.items()))
        if key not in seen:
            seen.add(key)
            unique.append(c)
    eval_steps = sorted({s for s in eval_steps if s <= steps and s % chunk == 0})
    spec = build_spec(
        {
            "settings": {
                "steps": steps,
                "chunk_steps": chunk,
                "eval_steps": eval_steps,
                # full: every 50 chunks (the stacked state of ~100 configs at
                # 256/3600 is ~2 GB; writing it often would cost GPU time)
                "checkpoint_every": 1 if args.smoke else 50,
                **_speed_settings(args),
                **settings,
            },
            "configs": unique,
        }
    )
    out = (
        Path(args.out)
        if args.out
        else REPO / "runs" / (name + ("-smoke" if args.smoke else ""))
    )
    resume = (out / "sweep.json").exists()
    started = datetime.datetime.now(datetime.UTC)
    result = sweep.run_sweep(
        spec,
        out,
        resume=resume,
        n_devices=args.devices,
        stop_after_chunks=args.max_chunks,
        time_budget_s=args.time_budget,
        config_group=args.config_group,
        evaluate_on_stop=not getattr(args, "train_only", False),
    )
    import jax

    meta = {
        "name": name,
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
        if sys.argv
        else name,
        "date": started.strftime("%Y-%m-%d %H:%M UTC"),
        "device": f"{jax.devices()[0].device_kind} x{len(jax.devices())} "
        f"({jax.default_backend()})",
        "jax": jax.__version__,
        "python": platform.python_version(),
        "steps_run": result.steps,
        "steps_planned": steps,
        "seeds": seeds,
        "n_configs": len(unique),
        "smoke": bool(args.smoke),
        "sweep_dir": str(out),
        "resumed": resume,
    }
    return result, split_results(result), meta


def report_dir(name: str, args) -> Path:
    if args.report:
        return Path(args.report)
    return REPORTS / name / ("smoke" if args.smoke else "")


def header(title: str, meta: dict) -> str:
    """Report header with the provenance the brief asks for (device, command, date, "
    "steps)."""
    lines = []
    if meta["smoke"]:
        lines.append(
            "> **SMOKE RUN (CPU, tiny sizes, few steps) — a pipeline check, NOT a "
            "result.** "
            "Sizes are scaled down (hidden 256/128 -> 16/8, place cells 400..3600 -> "
            "9..36)."
        )
        lines.append("")
    n_configs = meta["n_configs"]
    if isinstance(n_configs, int):
        n_configs = f"{n_configs} (one compiled sweep)"
    partial = (
        meta["steps_run"] < meta["steps_planned"] or meta["steps_planned"] < PAPER_STEPS
    )
    lines += [
        f"# {title}",
        "",
        "| | |",
        "| --- | --- |",
        f"| device | {meta['device']} |",
        f"| command | `{meta['command']}` |",
        f"| date | {meta['date']} |",
        f"| steps actually run | {meta['steps_run']:,} of {meta['steps_planned']:,} "
        "planned "
        f"(paper: {PAPER_STEPS:,}) |",
        f"| resumed an earlier sweep | {'yes' if meta.get('resumed') else 'no'} |",
        f"| seeds per configuration | {meta['seeds']} |",
        f"| configurations | {n_configs} |",
        f"| jax / python | {meta['jax']} / {meta['python']} |",
        "",
    ]
    if partial and not meta["smoke"]:
        lines += [
            f"**Partial run:** {meta['steps_run']:,} of the paper's {PAPER_STEPS:,} "
            "steps. "
            "Re-run the same command to continue (the sweep resumes).",
            "",
        ]
    return "\n".join(lines)


def write_report(directory: Path, text: str) -> Path:
    from mpjax.io import atomic_write_text

    return atomic_write_text(directory / "report.md", text)


def save_figure(fig, path: Path) -> str:
    """Save a matplotlib figure atomically as PNG; returns the file name for "
    "markdown."""
    import io as _io

    from mpjax.io import atomic_write_bytes

    buffer = _io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def top_units(values: dict, k: int = 16) -> np.ndarray:
    """Indices of the ``k`` real units with the highest hexagonal score (NaN last)."""
    hexs = np.asarray(values["hex"], np.float64)
    real = np.where(np.isfinite(hexs))[0]
    if real.size == 0:
        real = np.arange(min(k, values["ratemaps"].shape[0]))
        return real
    order = real[np.argsort(-hexs[real])]
    return order[:k]


def plot_ratemaps(ax_grid, values: dict, k: int, title: str | None = None):
    """Draw the ``k`` most hexagonal units' ratemaps into an array of axes."""
    units = top_units(values, k)
    maps = np.asarray(values["ratemaps"], np.float64)
    for j, ax in enumerate(np.ravel(ax_grid)):
        ax.set_xticks([])
        ax.set_yticks([])
        if j >= len(units):
            ax.axis("off")
            continue
        u = units[j]
        ax.imshow(maps[u].T, origin="lower", cmap="jet", interpolation="nearest")
        h = values["hex"][u]
        ax.set_title(f"{h:.2f}" if np.isfinite(h) else "", fontsize=6, pad=1)
    if title is not None:
        np.ravel(ax_grid)[0].set_ylabel(title, fontsize=7)


def gridness_summary(values: dict) -> dict:
    from mpjax.pi.sweep import summarise_gridness

    return summarise_gridness(values["hex"], values["square"])


def place_field_fraction(values: dict) -> float:
    """Mean fraction of the arena where a unit's ratemap exceeds half its maximum.

    Small = localised, place-like fields; large = periodic/broad fields (figS2).
    """
    maps = np.asarray(values["ratemaps"], np.float64)
    hexs = np.asarray(values["hex"], np.float64)
    fractions = []
    for u in range(maps.shape[0]):
        if not np.isfinite(hexs[u]) and np.isfinite(hexs).any():
            continue  # padded unit
        m = maps[u][np.isfinite(maps[u])]
        if m.size == 0 or np.nanmax(m) <= np.nanmin(m):
            continue
        lo, hi = m.min(), m.max()
        fractions.append(float(np.mean(m - lo > 0.5 * (hi - lo))))
    return float(np.mean(fractions)) if fractions else math.nan


def reconstruct(r: ConfigResult, n_trajectories: int = 1):
    """Decoded positions of configuration ``r`` on held-out trajectories.

    Returns:
        ``(true [n, T+1, 2], decoded [n, T, 2])`` in metres.
    """
    import jax

    from mpjax import motion
    from mpjax.pi import model, sweep, train

    result, index = r.sweep, r.index
    plan = result.plan
    cfg, hparams = plan.own_cfgs[index], plan.own_hparams[index]
    state = sweep.config_state(result, index)
    trajs = sweep.eval_trajectories(
        dataclasses.replace(plan.spec.settings, eval_trajectories=n_trajectories),
        plan.traj_cfg,
    )
    start = train.batch_targets(hparams, cfg, trajs.position[:, 0])
    out = jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
        state.params, hparams, cfg, trajs.velocity, start
    )
    decoded = motion.decode(out.logits, hparams.centres, cfg.decode_k)
    return np.asarray(trajs.position), np.asarray(decoded)


def main(name: str, doc: str, configs, report, argv=None, eval_steps=None) -> int:
    """The command line of an experiment script: parse, run (or resume) its sweep,
    write its report and print the report's text above the figures.

    Args:
        name, doc: the script's ``NAME`` and docstring (first line = description).
        configs: ``() -> list[dict]`` of the experiment's configurations.
        report: ``(results, meta, out_dir) -> str`` writing the report.
        eval_steps: optional ``steps -> list[int]`` of evaluation steps (rounded up to
            whole chunks).
    """
    args = parser(name, doc.splitlines()[0]).parse_args(argv)
    wanted = ()
    if eval_steps is not None:
        steps, _, chunk, _ = sizes(args.smoke, args.steps, args.seeds, args.chunk_steps)
        wanted = [-(-s // chunk) * chunk for s in eval_steps(steps)]
    result, results, meta = run(name, configs(), args, eval_steps=wanted)
    text = report(results, meta, report_dir(name, args))
    print(text.split("## Figures")[0])
    return 0
