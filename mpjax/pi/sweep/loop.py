"""The host loop of a sweep: one compiled call per chunk, with a metric history,
evaluations at ``eval_steps``, divergence notices, a time budget and an atomic
checkpoint (``state.npz``) that ``--resume`` continues from bit-exactly; at the end
one run directory per configuration (:mod:`mpjax.pi.sweep.rundir`)."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm import tqdm

from mpjax.errors import UserError, require
from mpjax.io import atomic_write_json, load_checkpoint, save_checkpoint
from mpjax.pi.sweep import rundir
from mpjax.pi.sweep.evaluation import make_eval_program
from mpjax.pi.sweep.plan import config_sharding, plan_sweep
from mpjax.pi.sweep.program import call_grouped, init_sweep_carry, make_train_program
from mpjax.pi.sweep.rundir import SweepResult
from mpjax.pi.sweep.spec import SweepSpec


def newly_diverged(loss, seen: set[int]) -> list[int]:
    """The configurations whose training loss ``loss [n_configs]`` is not finite and
    that ``seen`` did not hold yet (added to it): the sweep names each once and
    trains the others on (vmapped, a diverged configuration cannot disturb them)."""
    new = [int(i) for i in np.flatnonzero(~np.isfinite(loss)) if int(i) not in seen]
    seen.update(new)
    return new


def _check_sweep_dir(spec: SweepSpec, out_dir: Path, resume: bool) -> None:
    """Refuse to overwrite a sweep, or to resume a different one."""
    spec_path = out_dir / "sweep.json"
    if spec_path.exists() and not resume:
        raise UserError(
            f"{out_dir} already holds a sweep; pass --resume to continue it or choose "
            "another --out"
        )
    if resume and spec_path.exists():
        if rundir.read_spec_record(spec_path) != rundir.spec_record(spec):
            raise UserError(
                f"{out_dir} holds a different sweep than the one given (only steps and "
                "eval_steps may change on --resume)"
            )


def _report_losses(bar, loss, names, diverged: set[int], at: int) -> None:
    """Name newly diverged configurations once; the mean finite loss on the bar."""
    for i in newly_diverged(loss, diverged):
        tqdm.write(
            f"sweep: configuration {names[i]} diverged by step {at} (loss "
            f"{loss[i]}); the other configurations go on",
            file=sys.stderr,
        )
    finite = loss[np.isfinite(loss)]
    mean = f"{float(np.mean(finite)):.4f}" if finite.size else "nan"
    bar.set_postfix(loss=mean, **({"diverged": len(diverged)} if diverged else {}))


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    resume: bool = False,
    n_devices: int | None = None,
    stop_after_chunks: int | None = None,
    progress: bool = True,
    write_runs: bool = True,
    dtype: Any = None,
    evaluate: bool = True,
    time_budget_s: float | None = None,
    config_group: int | None = None,
    evaluate_on_stop: bool = True,
) -> SweepResult:
    """Train every configuration of ``spec`` as one sharded program into ``out_dir``.

    Args:
        spec: the sweep.
        out_dir: sweep directory (layout in :mod:`mpjax.pi.sweep.rundir`).
        resume: continue from ``out_dir/state.npz`` (the spec must match, except that
            ``steps``/``eval_steps`` may grow).
        n_devices: devices of the configuration mesh (default: all visible).
        stop_after_chunks: stop after this many chunks of THIS call; the checkpoint
            is written so ``resume=True`` continues.
        progress: show a tqdm bar over chunks.
        write_runs: write per-configuration run directories and ``sweep.csv``.
        dtype: float dtype of the training state (see :func:`plan_sweep`).
        evaluate: run the evaluations at ``eval_steps`` (off: training only).
        time_budget_s: stop before a chunk that would end after this many seconds of
            this call (judged by the mean time of this call's chunks after its first,
            which holds the compilation); the sweep is then evaluated at the step
            reached and checkpointed, so a later call resumes.
        config_group: configurations per program call (see :func:`plan_sweep`); the
            results do not depend on it.
        evaluate_on_stop: a stop before ``steps`` (``time_budget_s`` or
            ``stop_after_chunks``, 0 included) evaluates at the step reached unless
            that step already has an evaluation, and checkpoints it; off: the stop only
            checkpoints (the scheduled ``eval_steps`` are still evaluated as they are
            reached), for a call whose successor resumes the training.

    Returns:
        :class:`~mpjax.pi.sweep.rundir.SweepResult`.
    """
    require(
        stop_after_chunks is None or stop_after_chunks >= 0,
        f"the chunks to run (--max-chunks) must be >= 0, got {stop_after_chunks}",
    )
    require(
        time_budget_s is None or time_budget_s >= 0,
        f"the time budget (--time-budget) must be >= 0 seconds, got {time_budget_s}",
    )
    out_dir = Path(out_dir)
    settings = spec.settings
    state_path = out_dir / "state.npz"
    _check_sweep_dir(spec, out_dir, resume)
    plan = plan_sweep(spec, n_devices=n_devices, dtype=dtype, config_group=config_group)
    names = spec.names()
    carry = init_sweep_carry(plan)
    history: dict[str, list] = {}
    evals: list = []
    if resume and state_path.exists():
        carry, extra = load_checkpoint(state_path, carry)
        carry = jax.device_put(carry, config_sharding(plan.mesh))
        history, evals = rundir.history_from_arrays(extra)
    atomic_write_json(out_dir / "sweep.json", spec.to_dict())

    done = int(history["step"][-1]) if history.get("step") else 0
    require(
        done <= settings.steps,
        f"{out_dir} has already run {done} steps, more than steps={settings.steps}",
    )
    total_chunks = settings.steps // settings.chunk_steps
    chunk0 = done // settings.chunk_steps
    eval_at = set(settings.all_eval_steps())
    train_program = make_train_program(plan)
    eval_program = None
    bar = tqdm(
        total=total_chunks,
        initial=chunk0,
        disable=not progress,
        unit="chunk",
        desc=f"sweep x{plan.n_configs}",
    )

    def save():
        save_checkpoint(state_path, carry, **rundir.history_to_arrays(history, evals))

    def evaluate_now(at):
        nonlocal eval_program
        eval_program = eval_program or make_eval_program(plan)
        out = jax.device_get(
            call_grouped(plan, eval_program, carry.state.params, plan.hparams)
        )
        values = {k: np.asarray(v)[: plan.n_configs] for k, v in out.items()}
        evals.append((at, values))
        if write_runs:
            rundir.write_ratemaps(out_dir, names, at, values)

    t_start = time.perf_counter()
    stopped = False  # by the time budget or the chunk count, before the last step
    diverged: set[int] = set()  # configurations whose loss is no longer finite
    chunks_run, t_chunks = 0, 0.0  # t_chunks: the chunks after the first (compiles)
    for chunk in range(chunk0, total_chunks):
        if stop_after_chunks is not None and chunks_run >= stop_after_chunks:
            stopped = True
            break
        if time_budget_s is not None and chunks_run:
            per_chunk = t_chunks / (chunks_run - 1) if chunks_run > 1 else 0.0
            if time.perf_counter() - t_start + per_chunk > time_budget_s:
                stopped = True
                break
        t_chunk = time.perf_counter()
        carry, metrics = call_grouped(plan, train_program, carry, plan.hparams)
        metrics = jax.device_get(metrics)
        at = (chunk + 1) * settings.chunk_steps
        history.setdefault("step", []).append(np.asarray(at))
        for k, v in metrics.items():
            history.setdefault(k, []).append(np.asarray(v)[: plan.n_configs])
        if chunks_run:
            t_chunks += time.perf_counter() - t_chunk
        if evaluate and at in eval_at and not any(s == at for s, _ in evals):
            evaluate_now(at)
        chunks_run += 1
        bar.update(1)
        if "loss" in metrics:
            loss = np.asarray(metrics["loss"])[: plan.n_configs]
            _report_losses(bar, loss, names, diverged, at)
        if chunks_run % settings.checkpoint_every == 0 or chunk + 1 == total_chunks:
            save()
    bar.close()
    evaluated_stop = False
    if stopped and evaluate and evaluate_on_stop and history.get("step"):
        last = int(history["step"][-1])
        if not any(s == last for s, _ in evals):
            evaluate_now(last)
            evaluated_stop = True
    if (stopped and chunks_run) or evaluated_stop:
        save()
    steps_done = int(history["step"][-1]) if history.get("step") else 0
    result = SweepResult(
        names=names,
        steps=steps_done,
        history={k: np.stack(v) for k, v in history.items()},
        evals=evals,
        carry=carry,
        plan=plan,
    )
    if write_runs and steps_done == settings.steps:
        rundir.write_run_dirs(out_dir, result, time.perf_counter() - t_start)
    return result
