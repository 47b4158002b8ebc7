"""The files of a sweep directory.

Sweep directory layout::

    SWEEP_DIR/sweep.json          resolved spec (checked on --resume)
    SWEEP_DIR/state.npz           stacked, padded carry + metric history (resume)
    SWEEP_DIR/sweep.csv           one row per configuration: axis values and results
    SWEEP_DIR/summary.json        steps, configurations, devices, elapsed time
    SWEEP_DIR/runs/NAME/          per configuration, unpadded, as `mpjax pi train`
        config.json  checkpoint.npz  metrics.csv  eval.json  ratemaps_STEP.npz
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from mpjax.config import from_dict, to_dict
from mpjax.errors import UserError
from mpjax.io import (
    atomic_save_npz,
    atomic_write_csv,
    atomic_write_json,
    save_checkpoint,
)
from mpjax.pi import step, train
from mpjax.pi.sweep.evaluation import summarise_gridness
from mpjax.pi.sweep.padding import cast_floats, unpad_tree
from mpjax.pi.sweep.plan import SweepPlan
from mpjax.pi.sweep.spec import HPARAM_AXES, SweepSpec


class SweepResult(NamedTuple):
    """What a sweep returns (host numpy).

    Attributes:
        names: run-directory name of each configuration.
        steps: steps completed.
        history: metric -> ``[n_chunks, n_configs]`` per chunk; ``step`` [n_chunks].
        evals: list of ``(step, {error_cm [C], hex_* [C], ...})``.
        carry: final stacked, padded carry (device arrays, includes padding copies).
        plan: the :class:`~mpjax.pi.sweep.plan.SweepPlan`.
    """

    names: list
    steps: int
    history: dict
    evals: list
    carry: Any
    plan: SweepPlan


def spec_record(spec: SweepSpec) -> dict:
    """Spec fields that must match on --resume (``steps``/``eval_steps`` may grow)."""
    return resumable(spec.to_dict())


# Settings a resume may change: the step counts, and the ratemap samples per bin (an
# evaluation setting; every evaluation record states the samples per bin it had).
RESUMABLE = ("steps", "eval_steps", "ratemap_samples_per_bin")


def resumable(record: dict) -> dict:
    """A ``sweep.json`` record without the settings a resume may change."""
    record = json.loads(json.dumps(record))
    record["settings"] = {
        k: v for k, v in record.get("settings", {}).items() if k not in RESUMABLE
    }
    return record


def read_spec_record(path: Path) -> dict:
    """:func:`resumable` of the ``sweep.json`` at ``path``."""
    try:
        return resumable(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError) as err:
        raise UserError(f"corrupt or unreadable {path}: {err}") from None


def history_to_arrays(history: dict, evals: list) -> dict:
    """The metric history and evaluations as flat arrays for ``state.npz``."""
    flat = {f"history/{k}": np.asarray(v) for k, v in history.items()}
    for i, (at, values) in enumerate(evals):
        flat[f"evals/{i}/step"] = np.asarray(at)
        for k, v in values.items():
            flat[f"evals/{i}/{k}"] = np.asarray(v)
    return flat


def history_from_arrays(extra: dict) -> tuple[dict, list]:
    """Inverse of :func:`history_to_arrays`: ``(history, evals)``."""
    history = {
        k[len("history/") :]: list(v)
        for k, v in extra.items()
        if k.startswith("history/")
    }
    evals = {}
    for k, v in extra.items():
        if k.startswith("evals/"):
            _, i, name = k.split("/", 2)
            evals.setdefault(int(i), {})[name] = v
    ordered = []
    for i in sorted(evals):
        values = dict(evals[i])
        at = int(values.pop("step"))
        ordered.append((at, values))
    return history, ordered


def write_ratemaps(out_dir: Path, names, at: int, values: dict) -> None:
    """``runs/NAME/ratemaps_STEP.npz`` of every configuration."""
    for i, name in enumerate(names):
        atomic_save_npz(
            out_dir / "runs" / name / f"ratemaps_{at}.npz",
            ratemaps=np.asarray(values["ratemaps"][i], np.float32),
            hex=values["hex"][i],
            square=values["square"][i],
            step=np.asarray(at),
        )


def config_state(result: SweepResult, index: int):
    """Unpadded ``TrainState`` of configuration ``index`` (a slice of the carry)."""
    plan = result.plan
    state = jax.tree_util.tree_map(lambda x: x[index], result.carry.state)
    like = jax.eval_shape(
        lambda: step.init_train_state(
            jax.random.key(0), plan.own_cfgs[index], plan.own_hparams[index]
        )
    )
    return unpad_tree(state, like)


def run_record(plan: SweepPlan, index: int, steps: int) -> dict:
    """``config.json`` of configuration ``index`` in ``mpjax pi train``'s format.

    So ``mpjax.pi.load_run(SWEEP_DIR/runs/NAME)`` loads a sweep configuration like any
    single run (and ``mpjax pi train --resume`` could continue it); the sweep's own
    record is added under ``"sweep"``.
    """
    config = plan.spec.configs[index]
    settings = plan.spec.settings
    fields = {f.name for f in dataclasses.fields(train.TrainSettings)}
    values = {
        "variant": config["variant"],
        "steps": steps,
        "batch_size": settings.batch_size,
        "seed": config["seed"],
        "chunk_steps": settings.chunk_steps,
        "checkpoint_every": settings.checkpoint_every,
        **{k: config[k] for k in HPARAM_AXES if config.get(k) is not None},
    }
    run_settings = from_dict(
        train.TrainSettings, {k: v for k, v in values.items() if k in fields}
    )
    run = train.RunConfig(
        train=run_settings, model=plan.own_cfgs[index], trajectory=plan.traj_cfg
    )
    hparams = jax.device_get(cast_floats(plan.own_hparams[index], "float32"))
    record = train.config_record(run, hparams)
    record["sweep"] = {
        "config": dict(config),
        "settings": to_dict(settings),
        "index": index,
        "padded_to": {"n_hidden": plan.cfg.n_hidden, "n_place": plan.cfg.n_place},
    }
    return record


def _write_metrics(path: Path, result: SweepResult, index: int) -> None:
    """``metrics.csv`` of configuration ``index``: a row per chunk of the history."""
    keys = [k for k in result.history if k != "step"]
    rows = [
        {
            "step": int(at),
            **{k: f"{float(result.history[k][j][index]):.6g}" for k in keys},
        }
        for j, at in enumerate(result.history["step"])
    ]
    atomic_write_csv(path, ["step", *keys], rows)


def _eval_entries(result: SweepResult, index: int) -> list[dict]:
    evals = []
    for at, values in result.evals:
        entry = {
            "step": at,
            "error_cm": float(values["error_cm"][index]),
            "error_cm_t": np.asarray(values["error_cm_t"][index]).tolist(),
        }
        entry.update(summarise_gridness(values["hex"][index], values["square"][index]))
        for key in ("ratemap_samples_per_bin", "ratemap_empty_fraction"):
            if key in values:  # absent from evaluations stored before they existed
                entry[key] = float(values[key][index])
        evals.append(entry)
    return evals


def write_run_dirs(
    out_dir: str | Path, result: SweepResult, elapsed_s: float = math.nan
):
    """One run directory per configuration plus ``sweep.csv`` (all atomic)."""
    out_dir = Path(out_dir)
    plan = result.plan
    keys = [k for k in result.history if k != "step"]
    rows = []
    for i, name in enumerate(result.names):
        run = out_dir / "runs" / name
        config = plan.spec.configs[i]
        atomic_write_json(run / "config.json", run_record(plan, i, result.steps))
        save_checkpoint(run / "checkpoint.npz", jax.device_get(config_state(result, i)))
        _write_metrics(run / "metrics.csv", result, i)
        evals = _eval_entries(result, i)
        atomic_write_json(run / "eval.json", {"evals": evals})
        row = {
            "name": name,
            **{k: config.get(k) for k in sorted(config)},
            "steps": result.steps,
        }
        for k in keys:
            row[f"final_{k}"] = float(result.history[k][-1][i])
        if evals:
            row.update(
                {k: v for k, v in evals[-1].items() if k not in ("step", "error_cm_t")}
            )
        rows.append(row)
    fields = list(dict.fromkeys(k for r in rows for k in r))
    atomic_write_csv(
        out_dir / "sweep.csv",
        fields,
        [
            {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()}
            for r in rows
        ],
    )
    atomic_write_json(
        out_dir / "summary.json",
        {
            "steps": result.steps,
            "n_configs": plan.n_configs,
            "n_devices": int(plan.mesh.devices.size),
            "device": str(jax.devices()[0].device_kind),
            "elapsed_s": elapsed_s,
        },
    )
