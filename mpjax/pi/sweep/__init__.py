"""PI sweeps as one compiled program: ``jit(vmap(train_chunk))`` over configurations.

A sweep (see :mod:`~mpjax.pi.sweep.spec`) is a list of PI trainings that may differ in
variant, seed, α, τ_s, threshold init, surrogate slope, learning rate, λ_PI, hidden size
and place-cell count. All of them run as **one** jitted, vmapped program:

* **Variants are data.** ``mpjax.pi.model.PIHparams`` holds the variant flags as 0/1
  arrays, so a variant is one more row of the stacked hyperparameters.
* **Shapes are padded** (:mod:`~mpjax.pi.sweep.padding`): every configuration is
  initialised at its own size, then zero-padded to the sweep's largest; masks switch
  the padding off.
* **One compile, sharded** (:mod:`~mpjax.pi.sweep.plan`,
  :mod:`~mpjax.pi.sweep.program`): every chunk has the same length, and the
  configuration axis is split over a 1-D mesh of the visible devices.
* **Host loop** (:mod:`~mpjax.pi.sweep.loop`): a tqdm bar, metric history,
  evaluations at ``eval_steps`` (:mod:`~mpjax.pi.sweep.evaluation`), an atomic
  checkpoint that ``--resume`` continues bit-exactly, and at the end one run
  directory per configuration (:mod:`~mpjax.pi.sweep.rundir`).

The spec (:mod:`~mpjax.pi.sweep.spec`) and the ``mpjax pi sweep`` parser
(:mod:`~mpjax.pi.sweep.cli`) import no module of the compiled program, so the command
line is built before the program's modules load: the names below are imported from
their modules when first used.
"""

import importlib

# public name -> the module of this package that defines it
_HOMES = {
    "decoded_positions": "evaluation",
    "eval_trajectories": "evaluation",
    "make_eval_program": "evaluation",
    "summarise_gridness": "evaluation",
    "newly_diverged": "loop",
    "run_sweep": "loop",
    "FAR_CENTRE": "padding",
    "cast_floats": "padding",
    "pad_hparams": "padding",
    "pad_tree": "padding",
    "unpad_tree": "padding",
    "SweepPlan": "plan",
    "config_sharding": "plan",
    "make_mesh": "plan",
    "plan_sweep": "plan",
    "TRACE_COUNTS": "program",
    "SweepCarry": "program",
    "batch_groups": "program",
    "call_grouped": "program",
    "init_sweep_carry": "program",
    "make_train_program": "program",
    "SweepResult": "rundir",
    "config_state": "rundir",
    "write_run_dirs": "rundir",
    "SMOKE_HIDDEN": "spec",
    "SMOKE_PLACE": "spec",
    "smoke_spec": "spec",
}


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)


def __dir__():
    return sorted({*globals(), *_HOMES})


__all__ = sorted(_HOMES)
