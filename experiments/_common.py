"""The experiment harness: one command line, one set of sizes per family and one
report writer for every figure script, PI (fig3, fig4, figS1, figS2, pi_study) and PC
(fig2, fig5, fig6, tableS1_S2, with the stages of :mod:`experiments._pc`).

Common flags: ``--smoke`` (tiny sizes: a pipeline check), ``--out DIR`` (work
directory: the sweep or the datasets and runs; default ``runs/<name>``, with
``--smoke`` ``runs/<name>-smoke``), ``--report DIR``. Every stage is resumable:
re-running a script with the same ``--out`` continues where it stopped.

Reports: ``--report DIR`` when given; else a smoke run's report goes to
``runs/<name>-smoke/report/`` (never over the committed reports) and a full or reduced
run's to ``experiments/reports/<name>/``. Every report opens with the command that made
it, the device, the date and its size (full, reduced or smoke).

PI scripts describe a list of sweep configurations and a report function; the sweep
runs as one compiled program (:mod:`mpjax.pi.sweep`), chunked, checkpointed and
resumable (``--steps`` may grow).
"""

from __future__ import annotations

import argparse
import datetime
import math
import platform
import shlex
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mpjax.errors import require
from mpjax.metrics.intervals import Interval, format_interval, t_interval
from mpjax.pi.sweep import spec as sweep_spec

REPO = Path(__file__).resolve().parent.parent
REPORTS = REPO / "experiments" / "reports"
RUNS = REPO / "runs"
PAPER_STEPS = 500_000
VARIANT_LABELS = {
    "rate": "rate-based",
    "spike": "spike-based",
    "spike-lt": "spike + LT",
    "spike-am": "spike + AM",
    "brain": "brain-inspired",
}
SMOKE_NOTE = (
    "> **Smoke run: tiny sizes, a pipeline check; the numbers are not results.**"
)


class _Parser(argparse.ArgumentParser):
    """Records the command it parsed (``args.command``); a bad flag is one line
    ``<name>: error: <message>`` and exit status 2."""

    def __init__(self, name: str, **kwargs):
        super().__init__(prog=f"python -m experiments.{name}", **kwargs)
        self.script = name

    def parse_args(self, args=None, namespace=None):
        argv = list(sys.argv[1:] if args is None else args)
        parsed = super().parse_args(argv, namespace)
        parsed.command = shlex.join(
            ["python", "-m", f"experiments.{self.script}", *argv]
        )
        return parsed

    def error(self, message):
        self.exit(2, f"{self.script}: error: {message}\n")


def parser(name: str, description: str, family: str = "pi") -> argparse.ArgumentParser:
    """The command line of an experiment script: the common flags and the sizes of
    its ``family`` (``"pi"``: sweep steps, seeds, chunks; ``"pc"``: datasets, epochs,
    PI pretraining; ``None``: the common flags only)."""
    require(family in ("pi", "pc", None), f"unknown experiment family {family!r}")
    p = _Parser(name, description=description)
    p.add_argument("--smoke", action="store_true", help="tiny CPU run (minutes)")
    p.add_argument(
        "--out", default=None, help="work directory (default runs/<name>[-smoke])"
    )
    p.add_argument("--report", default=None, help="report directory")
    if family == "pi":
        _pi_arguments(p)
    elif family == "pc":
        _pc_arguments(p)
    return p


def _pi_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=None, help="training steps (500k)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per configuration")
    p.add_argument("--chunk-steps", type=int, default=None, help="steps per chunk")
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
        help="stop after this many chunks and evaluate the step reached (resumable; "
        "the report says so); 0: train nothing, evaluate the sweep's last checkpoint "
        "if its step has no evaluation yet, and write the reports",
    )


def _pc_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--cpu",
        action="store_true",
        help="CPU reduced size: 32 px frames, narrowed PC model, small PIs (~2 h)",
    )
    p.add_argument("--epochs", type=int, default=None, help="PC epochs (paper 200/50)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on PC steps")
    p.add_argument("--robots", type=int, default=None, help="dataset robots (64)")
    p.add_argument("--frames", type=int, default=None, help="frames per robot (2000)")
    p.add_argument("--pi-steps", type=int, default=None, help="PI steps (500000)")
    p.add_argument("--pi-brain", default=None, help="existing brain-PI run directory")
    p.add_argument("--pi-rate", default=None, help="existing rate-PI run directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="seeds per model: --seed .. --seed + N - 1, reported as means with 95 %% "
        "t intervals (1)",
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--from",
        dest="from_study",
        default=None,
        metavar="STUDY_DIR",
        help="report from an experiments.pc_study work directory (its evaluated "
        "models, datasets and PIs; give the study's size flags) or, where the script "
        "reads them, a folder of its job records; training nothing",
    )


def work_dir(name: str, args) -> Path:
    """``--out``, else ``runs/<name>`` (``runs/<name>-smoke`` with ``--smoke``); with
    ``--from STUDY_DIR``, the study's links in this script's layout
    (``STUDY_DIR/<name>/``, written by ``python -m experiments.pc_study``)."""
    study = getattr(args, "from_study", None)
    if study:
        require(
            (Path(study) / "study.json").is_file(),
            f"--from {study}: not a PC study directory (no study.json)",
        )
        folder = Path(study) / name
        require(
            folder.is_dir(),
            f"--from {study}: the study has no evaluated models of {name} yet "
            "(finish python -m experiments.pc_study first)",
        )
        return folder
    if args.out:
        return Path(args.out)
    suffix = "-smoke" if args.smoke else "-cpu" if getattr(args, "cpu", False) else ""
    return RUNS / (name + suffix)


def report_dir(name: str, args) -> Path:
    """``--report``, else ``runs/<name>-smoke/report`` for a smoke run,
    ``experiments/reports/<name>/cpu_reduced`` at the CPU size and
    ``experiments/reports/<name>`` otherwise."""
    if args.report:
        return Path(args.report)
    if args.smoke:
        return RUNS / f"{name}-smoke" / "report"
    if getattr(args, "cpu", False):
        return REPORTS / name / "cpu_reduced"
    return REPORTS / name


def provenance(name: str, args, size: str, details: list[tuple[str, str]]) -> dict:
    """The ``meta`` of a report: command, device, date, ``size`` (``"full"``,
    ``"reduced"`` or ``"smoke"``) and the family's ``details`` rows."""
    import jax

    command = getattr(args, "command", None) or shlex.join(
        ["python", "-m", f"experiments.{name}", *sys.argv[1:]]
    )
    return {
        "name": name,
        "command": command,
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "device": f"{jax.devices()[0].device_kind} x{len(jax.devices())} "
        f"({jax.default_backend()})",
        "jax": jax.__version__,
        "python": platform.python_version(),
        "size": size,
        "smoke": size == "smoke",
        "details": list(details),
    }


def header(title: str, meta: dict) -> str:
    """Report header: a smoke-run note, the title and a table of what was run
    (command, device, date, size and the family's details)."""
    size, details, note = meta["size"], list(meta.get("details", ())), None
    if "steps_planned" in meta:  # a PI sweep
        size, rows, note = _pi_details(meta)
        details = rows + details
    lines = [SMOKE_NOTE, ""] if size == "smoke" else []
    lines += [
        f"# {title}",
        "",
        "| | |",
        "| --- | --- |",
        f"| command | `{meta['command']}` |",
        f"| device | {meta['device']} |",
        f"| date | {meta['date']} |",
        f"| size | {size} |",
    ]
    lines += [f"| {k} | {v} |" for k, v in details]
    lines += [f"| jax / python | {meta['jax']} / {meta['python']} |", ""]
    if note:
        lines += [note, ""]
    return "\n".join(lines) + "\n"


def write_report(directory: Path, text: str) -> Path:
    """``directory/report.md`` (atomically)."""
    from mpjax.io import atomic_write_text

    return atomic_write_text(Path(directory) / "report.md", text)


# --------------------------------------------------------------------------------------
# PI sweeps
# --------------------------------------------------------------------------------------


def sizes(smoke: bool, steps: int | None, seeds: int | None, chunk: int | None):
    """``(steps, seeds, chunk_steps, settings overrides)`` of a PI sweep."""
    for flag, value in (
        ("--steps", steps),
        ("--seeds", seeds),
        ("--chunk-steps", chunk),
    ):
        require(value is None or value >= 1, f"{flag} must be >= 1, got {value}")
    if smoke:
        steps = steps or 60
        chunk = chunk or 20
        settings = dict(
            batch_size=16,
            eval_trajectories=40,
            ratemap_bins=12,
            ratemap_samples_per_bin=sweep_spec.SMOKE_SAMPLES_PER_BIN,
        )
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


def _speed_settings(args) -> dict:
    """``--unroll`` / ``--decoder-dtype`` as sweep settings (only if not the
    default)."""
    out, model = {}, {}
    if getattr(args, "unroll", 1) != 1:
        model["unroll"] = args.unroll
        out["trajectory"] = {"unroll": args.unroll}
    if getattr(args, "decoder_dtype", "float32") != "float32":
        model["decoder_dtype"] = args.decoder_dtype
    if model:
        out["model"] = model
    return out


def run(name: str, configs: list[dict], args, eval_steps=()) -> tuple[Any, list, dict]:
    """Run (or resume) the sweep of an experiment; returns (SweepResult, results, meta).

    The sweep directory is :func:`work_dir`; an existing sweep there is resumed.
    """
    from mpjax.pi import sweep
    from mpjax.pi.sweep.spec import build_spec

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
    out = work_dir(name, args)
    resume = (out / "sweep.json").exists()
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
    meta = pi_meta(name, args, result.steps, steps, seeds, len(unique))
    last_eval = result.evals[-1][0] if result.evals else 0
    meta.update(sweep_dir=str(out), resumed=resume, steps_evaluated=last_eval)
    return result, split_results(result), meta


def pi_meta(
    name: str, args, steps_run: int, steps_planned: int, seeds: int, n_configs
) -> dict:
    """Report ``meta`` of a PI sweep: :func:`provenance` plus ``steps_run``,
    ``steps_planned``, ``seeds`` and ``n_configs`` (an int or a description), which
    :func:`header` reads when it writes the report (with ``steps_evaluated``, the
    step of the last test evaluation, where :func:`run` sets it)."""
    meta = provenance(name, args, "smoke" if args.smoke else "full", [])
    meta.update(
        steps_run=steps_run,
        steps_planned=steps_planned,
        seeds=seeds,
        n_configs=n_configs,
    )
    return meta


def _pi_details(meta: dict) -> tuple[str, list[tuple[str, str]], str | None]:
    """``(size, detail rows, note)`` of a PI sweep's ``meta``."""
    run, planned, n = meta["steps_run"], meta["steps_planned"], meta["n_configs"]
    size = meta["size"]
    if size != "smoke" and (run < PAPER_STEPS or meta["seeds"] < 3):
        size = "reduced"
    rows = [
        ("steps run", f"{run:,} of {planned:,} planned (paper: {PAPER_STEPS:,})"),
        ("seeds per configuration", str(meta["seeds"])),
        ("configurations", f"{n} (one compiled sweep)" if isinstance(n, int) else n),
    ]
    notes = []
    if size != "smoke" and run < planned:
        notes.append(
            f"Stopped at {run:,} of {planned:,} planned steps; the same command "
            "continues the sweep."
        )
    evaluated = meta.get("steps_evaluated")
    if evaluated is not None:
        rows.insert(1, ("test evaluation", f"at {evaluated:,} steps"))
        if evaluated < run:
            notes.append(
                f"The test errors, gridness scores and ratemaps are those of the "
                f"evaluation at {evaluated:,} steps; the training curves go on to "
                f"{run:,}."
            )
    return size, rows, " ".join(notes) or None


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
    """Configurations whose axis values match ``values`` (None matches a missing
    key)."""
    return [r for r in results if all(r.config.get(k) == v for k, v in values.items())]


def final_error(r: ConfigResult) -> float:
    """Test error (cm) at the last evaluation (NaN if none)."""
    return float(r.evals[-1][1]["error_cm"]) if r.evals else math.nan


def error_at(r: ConfigResult, step: int) -> float:
    for s, values in r.evals:
        if s == step:
            return float(values["error_cm"])
    return math.nan


def seed_interval(values) -> Interval:
    """Mean over seeds of the finite ``values`` with its 95 % Student-t interval
    (``mpjax.metrics.intervals.t_interval``; ``[0]`` is the mean)."""
    return t_interval(values)


def half_width(iv: Interval) -> float:
    """The 95 % t interval's half-width, for an error bar (0 for one seed)."""
    return (iv.high - iv.low) / 2 if math.isfinite(iv.low) else 0.0


def fmt_interval(iv: Interval, digits: int = 2) -> str:
    """``"1.23 [1.01, 1.45]"``; the mean alone for one seed; ``"n/a"`` for none."""
    return format_interval(iv, digits)


def fmt(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if np.isfinite(value) else "n/a"


def reduction(ours: float, baseline: float) -> float:
    """Relative error reduction in percent, ``100 (1 - ours / baseline)``."""
    if not (np.isfinite(ours) and np.isfinite(baseline)) or baseline == 0:
        return math.nan
    return 100.0 * (1.0 - ours / baseline)


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


def save_figure(fig, path: Path) -> str:
    """Save a figure atomically as PNG in the report style (:mod:`experiments._style`)
    and close it if pyplot made it; returns the file name for markdown."""
    from experiments import _style

    name = _style.save(fig, path)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return name


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FIGURE_DATA = "figure_data.npz"


def store_figure_data(
    out_dir: Path,
    results: list[ConfigResult],
    ratemap_units: int = 0,
    trajectories: bool = False,
) -> Path:
    """``out_dir/figure_data.npz``: what a report's figures are drawn from, so that
    :func:`load_figure_data` can redraw them without training: per configuration its
    config, training history (``error_cm``, ``loss_mean``) and, per evaluation, the
    test error and every unit's hex / square gridness; with ``ratemap_units``, the
    ratemaps of seed 0's most hexagonal units; with ``trajectories``, seed 0's
    decoded held-out trajectory (:func:`reconstruct`) and the arena size."""
    import json

    from mpjax.io import atomic_save_npz

    arrays, index = {}, []
    for i, r in enumerate(results):
        index.append({"name": r.name, "config": r.config})
        arrays[f"{i}/step"] = np.asarray(r.step)
        for key in ("error_cm", "loss_mean"):
            if key in r.history:
                arrays[f"{i}/history/{key}"] = np.asarray(r.history[key], np.float32)
        arrays[f"{i}/eval_steps"] = np.asarray([s for s, _ in r.evals], np.int64)
        for s, values in r.evals:
            for key in ("error_cm", "hex", "square"):
                arrays[f"{i}/eval/{s}/{key}"] = np.asarray(values[key], np.float32)
            if ratemap_units and r.config.get("seed", 0) == 0:
                units = top_units(values, ratemap_units)
                arrays[f"{i}/eval/{s}/ratemap_units"] = units
                arrays[f"{i}/eval/{s}/ratemaps"] = np.asarray(
                    values["ratemaps"], np.float32
                )[units]
                arrays[f"{i}/eval/{s}/ratemap_shape"] = np.asarray(
                    np.shape(values["ratemaps"])
                )
        last = r.evals[-1][1] if r.evals else {}
        if not (trajectories and r.config.get("seed", 0) == 0):
            continue
        if "trajectory_true" in last:  # kept by an earlier store
            true, decoded = last["trajectory_true"], last["trajectory_decoded"]
            arena = last["arena_size"]
        elif r.sweep is not None:
            true, decoded = reconstruct(r, 1)
            arena = r.sweep.plan.traj_cfg.arena_size
        else:
            continue
        arrays[f"{i}/trajectory_true"] = np.asarray(true, np.float32)
        arrays[f"{i}/trajectory_decoded"] = np.asarray(decoded, np.float32)
        arrays[f"{i}/arena_size"] = np.asarray(arena, np.float64)
    arrays["index"] = np.asarray(json.dumps(index, default=lambda v: v.item()))
    return atomic_save_npz(Path(out_dir) / FIGURE_DATA, **arrays)


def has_figure_data(out_dir: Path) -> bool:
    """Whether the report in ``out_dir`` keeps its figure data (:data:`FIGURE_DATA`)."""
    return (Path(out_dir) / FIGURE_DATA).is_file()


def report_table(out_dir: Path, heading: str) -> list[dict[str, str]]:
    """The rows (``{column header: cell}``) of the first markdown table under the
    ``## heading...`` section of ``out_dir/report.md``: what a report without figure
    data keeps to redraw its table's figure from."""
    from mpjax.errors import UserError

    lines = (Path(out_dir) / "report.md").read_text().splitlines()
    start = next(
        (i for i, line in enumerate(lines) if line.startswith(f"## {heading}")), None
    )
    if start is None:
        raise UserError(f"{out_dir}/report.md: no section '## {heading}'")
    table = []
    for line in lines[start + 1 :]:
        if line.startswith("|"):
            table.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif table or line.startswith("#"):
            break
    header, rows = table[0], table[2:]
    return [dict(zip(header, row, strict=True)) for row in rows]


def report_seeds(out_dir: Path) -> int:
    """The report's "seeds per configuration" (its header table)."""
    for line in (Path(out_dir) / "report.md").read_text().splitlines():
        if line.startswith("| seeds per configuration |"):
            return int(line.split("|")[2])
    return 1


def parse_interval(cell: str, n: int) -> Interval:
    """:func:`fmt_interval`'s ``"1.23 [1.01, 1.45]"`` (or ``"1.23"``, ``"n/a"``) back
    as an :class:`Interval` of ``n`` seeds."""
    head, _, rest = cell.partition("[")
    if head.strip() in ("", "n/a"):
        return Interval(math.nan, math.nan, math.nan, 0)
    if not rest:
        return Interval(float(head), math.nan, math.nan, 1)
    low, high = (float(x) for x in rest.rstrip("]").split(","))
    return Interval(float(head), low, high, n)


def load_figure_data(out_dir: Path) -> list[ConfigResult]:
    """The :class:`ConfigResult` s that :func:`store_figure_data` kept (no sweep):
    the evaluations' ``ratemaps`` are NaN but for the stored units, and a stored
    trajectory is in the last evaluation's values (``trajectory_true``,
    ``trajectory_decoded``, ``arena_size``)."""
    import json

    from mpjax.errors import UserError
    from mpjax.io import load_npz

    path = Path(out_dir) / FIGURE_DATA
    if not path.is_file():
        raise UserError(
            f"{out_dir}: no {FIGURE_DATA} (the report keeps no results to redraw from)"
        )
    data = load_npz(path)
    out = []
    for i, entry in enumerate(json.loads(str(data["index"]))):
        history = {
            k.rsplit("/", 1)[1]: v
            for k, v in data.items()
            if k.startswith(f"{i}/history/")
        }
        evals = []
        for s in data[f"{i}/eval_steps"].tolist():
            prefix = f"{i}/eval/{s}/"
            values = {k: data[prefix + k] for k in ("error_cm", "hex", "square")}
            if prefix + "ratemaps" in data:
                maps = np.full(tuple(data[prefix + "ratemap_shape"]), np.nan)
                maps[data[prefix + "ratemap_units"]] = data[prefix + "ratemaps"]
                values["ratemaps"] = maps
            evals.append((s, values))
        if f"{i}/trajectory_true" in data and evals:
            evals[-1][1].update(
                trajectory_true=data[f"{i}/trajectory_true"],
                trajectory_decoded=data[f"{i}/trajectory_decoded"],
                arena_size=float(data[f"{i}/arena_size"]),
            )
        out.append(
            ConfigResult(
                index=i,
                name=entry["name"],
                config=entry["config"],
                step=data[f"{i}/step"],
                history=history,
                evals=evals,
            )
        )
    return out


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
        for spine in ax.spines.values():
            spine.set_visible(False)
        if j >= len(units):
            ax.axis("off")
            continue
        u = units[j]
        ax.imshow(maps[u].T, origin="lower", cmap="jet", interpolation="nearest")
        h = values["hex"][u]
        ax.set_title(f"{h:.2f}" if np.isfinite(h) else "", fontsize=6, pad=1)
    if title is not None:
        np.ravel(ax_grid)[0].set_ylabel(
            title, fontsize=7, rotation=0, ha="right", va="center"
        )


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
    """Decoded positions of configuration ``r`` on held-out trajectories (one
    compiled program for every configuration of its sweep).

    Returns:
        ``(true [n, T+1, 2], decoded [n, T, 2])`` in metres.
    """
    from mpjax.pi import sweep

    return sweep.decoded_positions(r.sweep, r.index, n_trajectories)


def main(
    name: str, doc: str, configs, report, argv=None, eval_steps=None, redraw=None
) -> int:
    """The command line of a PI experiment script: parse, run (or resume) its sweep,
    write its report and print the report's text above the figures.

    Args:
        name, doc: the script's ``NAME`` and docstring (first line = description).
        configs: ``() -> list[dict]`` of the experiment's configurations.
        report: ``(results, meta, out_dir) -> str`` writing the report.
        eval_steps: optional ``steps -> list[int]`` of evaluation steps (rounded up to
            whole chunks).
        redraw: optional ``(report_dir) -> list[str]``: ``--redraw REPORT_DIR``
            redraws that report's figures from its stored figure data, training
            nothing.
    """
    p = parser(name, doc.splitlines()[0])
    if redraw is not None:
        p.add_argument(
            "--redraw",
            default=None,
            metavar="REPORT_DIR",
            help="redraw the figures of REPORT_DIR from its figure_data.npz (no "
            "training)",
        )
    args = p.parse_args(argv)
    if getattr(args, "redraw", None):
        for figure_name in redraw(Path(args.redraw)):
            print(Path(args.redraw) / figure_name)
        return 0
    wanted = ()
    if eval_steps is not None:
        steps, _, chunk, _ = sizes(args.smoke, args.steps, args.seeds, args.chunk_steps)
        wanted = [-(-s // chunk) * chunk for s in eval_steps(steps)]
    result, results, meta = run(name, configs(), args, eval_steps=wanted)
    text = report(results, meta, report_dir(name, args))
    print(text.split("## Figures")[0])
    return 0
