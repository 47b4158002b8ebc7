"""PI sweeps as one compiled program: ``jit(vmap(train_chunk))`` over configurations.

A sweep (see :mod:`mpjax.pi.sweep_spec`) is a list of PI trainings that may differ in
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
"""

from mpjax.pi.sweep.evaluation import (
    decoded_positions,
    eval_trajectories,
    make_eval_program,
    summarise_gridness,
)
from mpjax.pi.sweep.loop import newly_diverged, run_sweep
from mpjax.pi.sweep.padding import (
    FAR_CENTRE,
    cast_floats,
    pad_hparams,
    pad_tree,
    unpad_tree,
)
from mpjax.pi.sweep.plan import SweepPlan, config_sharding, make_mesh, plan_sweep
from mpjax.pi.sweep.program import (
    TRACE_COUNTS,
    SweepCarry,
    batch_groups,
    call_grouped,
    init_sweep_carry,
    make_train_program,
)
from mpjax.pi.sweep.rundir import SweepResult, config_state, write_run_dirs
from mpjax.pi.sweep_spec import SMOKE_HIDDEN, SMOKE_PLACE, smoke_spec

__all__ = [
    "FAR_CENTRE",
    "SMOKE_HIDDEN",
    "SMOKE_PLACE",
    "TRACE_COUNTS",
    "SweepCarry",
    "SweepPlan",
    "SweepResult",
    "batch_groups",
    "call_grouped",
    "cast_floats",
    "config_sharding",
    "config_state",
    "decoded_positions",
    "eval_trajectories",
    "init_sweep_carry",
    "make_eval_program",
    "make_mesh",
    "make_train_program",
    "newly_diverged",
    "pad_hparams",
    "pad_tree",
    "plan_sweep",
    "run_sweep",
    "smoke_spec",
    "summarise_gridness",
    "unpad_tree",
    "write_run_dirs",
]
