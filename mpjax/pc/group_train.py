"""The host loop of a group of PC models trained as one program (:mod:`mpjax.pc.group`).

:func:`train_group` puts the dataset on the device, calls the compiled chunk until the
group's last step or a wall-clock deadline, and after every chunk saves the stacked
state atomically (``GROUP_DIR/state.npz``), so a killed run loses at most the chunk in
flight and a re-run resumes exactly (every batch is a function of the model's seed, the
epoch and the batch index). At each epoch end it records, per model, the epoch means of
the step metrics, including the loss balance ``img_term`` (``L_img``), ``geo_term``
(``lambda L_geo``) and their ratio, in ``GROUP_DIR/loss_balance.csv``, and keeps the
final epochs' parameters (``GROUP_DIR/snapshots/``). When the group is done it writes
one ordinary PC run directory per model (``RUNS_DIR/NAME/``: ``config.json``,
``checkpoint.npz``, ``metrics.csv``, ``snapshots/``) that ``mpjax pc eval`` and
:mod:`mpjax.pc.fit` read like a run of :func:`mpjax.pc.train.train`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from mpjax import config as config_lib
from mpjax.errors import UserError, require
from mpjax.io import atomic_write_json, load_checkpoint, save_checkpoint
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import data as data_lib
from mpjax.pc import group as group_lib
from mpjax.pc import step as step_lib
from mpjax.pc import train as train_lib

STATE = "state.npz"
EPOCH_FIELDS = ("loss", "img", "geo", "head_error", "img_term", "geo_term")


class Member(NamedTuple):
    """One model of a group: a run name and its :class:`~mpjax.pc.step.TrainConfig`."""

    name: str
    cfg: step_lib.TrainConfig


def static_part(cfg: step_lib.TrainConfig) -> step_lib.TrainConfig:
    """``cfg`` without what a group holds as data (seed, source, formulation,
    ``lambda``, optimizer values): equal for every model of one program."""
    return dataclasses.replace(
        cfg,
        seed=0,
        lambda_geo=0.0,
        geo_loss="kl",
        geo_reduction="sum",
        grid_weight=0.0,
        learning_rate=1.0,
        weight_decay=0.0,
        constraint=dataclasses.replace(
            cfg.constraint, kind="none", pi_run=None, n_place=0, n_latent=0
        ),
    )


def _first_difference(a, b, prefix: str = "") -> str:
    """The dotted name of the first setting where dicts ``a`` and ``b`` differ."""
    for key in a:
        if isinstance(a[key], dict) and isinstance(b.get(key), dict):
            inner = _first_difference(a[key], b[key], f"{prefix}{key}.")
            if inner:
                return inner
        elif a[key] != b.get(key):
            return f"{prefix}{key} ({a[key]!r} vs {b.get(key)!r})"
    return ""


class GroupPlan(NamedTuple):
    """A group ready to train (host side).

    Attributes:
        gsetup: the static :class:`~mpjax.pc.group.GroupSetup`.
        members: the models, configs adapted to their sources.
        loaders: per model, the :class:`~mpjax.pc.data.Loader` that orders its batches.
        sources, hparams: stacked per-model sources and hparams (``[N_total, ...]``).
        n_models, n_total: real and padded model counts.
        per_epoch, total_steps, chunk: batches per epoch, steps, steps per chunk.
        mesh: the 1-D model mesh.
        record: per model, the ``config.json`` of its run directory.
    """

    gsetup: group_lib.GroupSetup
    members: list
    loaders: list
    sources: Any
    hparams: Any
    n_models: int
    n_total: int
    per_epoch: int
    total_steps: int
    chunk: int
    mesh: Any
    records: list


def chunk_length(per_epoch: int, total_steps: int, cap: int) -> int:
    """The largest step count ``<= cap`` dividing both ``per_epoch`` and
    ``total_steps``, so every chunk has one length and ends on epoch boundaries."""
    g = math.gcd(per_epoch, total_steps)
    return max(k for k in range(1, min(cap, g) + 1) if g % k == 0)


def _pi_key(pi_cfg) -> Any:
    return config_lib.to_dict(pi_cfg) if dataclasses.is_dataclass(pi_cfg) else pi_cfg


def plan_group(
    members: list[Member], data_dir, chunk_steps: int = 50, n_devices=None
) -> GroupPlan:
    """Validate ``members`` (one dataset, one static architecture) and build the plan.

    Raises :class:`~mpjax.errors.UserError` naming the value for a dataset whose frames
    or velocities do not fit the model, a PI whose place cells differ from the position
    head, or models that cannot share a program.
    """
    require(members, "a group needs at least one model")
    traj = data_lib.open_trajectories(data_dir)
    adapted, sources, pi_cfgs = [], [], []
    for m in members:
        m.cfg.validate()
        size = m.cfg.model.image_size
        require(
            traj.resolution == (size, size),
            f"dataset {data_dir} has {traj.resolution[0]}x{traj.resolution[1]} frames "
            f"but model {m.name} takes {size}x{size}",
        )
        kind = m.cfg.constraint.kind
        if kind in constraint_lib.PI_CONSTRAINTS:
            _, pi_cfg, _ = constraint_lib.load_pi_source(m.cfg.constraint)
            require(
                pi_cfg.n_place == m.cfg.model.n_place,
                f"PI {m.cfg.constraint.pi_run} has {pi_cfg.n_place} place cells but "
                f"model {m.name}'s position head has {m.cfg.model.n_place}",
            )
        cfg, source, pi_cfg, place_cfg = train_lib.prepare_source(m.cfg)
        adapted.append(Member(m.name, cfg))
        sources.append((kind, source, place_cfg))
        if pi_cfg is not None:
            pi_cfgs.append(pi_cfg)
    sample = traj.read(0, 0, 2)
    require(
        sample["velocity"].shape[-1] == 3,
        f"dataset {data_dir} velocities have {sample['velocity'].shape[-1]} "
        "components, the PC model takes 3 (forward, lateral, yaw rate)",
    )
    base = static_part(adapted[0].cfg)
    for m in adapted[1:]:
        other = static_part(m.cfg)
        if other != base:
            where = _first_difference(
                config_lib.to_dict(other), config_lib.to_dict(base)
            )
            raise UserError(
                f"model {m.name} differs from {adapted[0].name} in the static "
                f"setting {where}: models of one program share the architecture, "
                "optimizer type, schedule, batch and epochs"
            )
    require(
        all(_pi_key(p) == _pi_key(pi_cfgs[0]) for p in pi_cfgs),
        "the frozen PIs of one group differ in their static config "
        "(hidden size, place cells, place coding)",
    )
    length = base.model.seq_len
    windows = data_lib.split_windows(
        traj, length, "train", base.val_fraction, base.window_stride or length
    )
    val_windows = data_lib.split_windows(traj, length, "val", base.val_fraction, length)
    loaders = [
        data_lib.Loader(traj, windows, length, base.batch_size, seed=m.cfg.seed)
        for m in adapted
    ]
    per_epoch = loaders[0].batches_per_epoch
    total = base.epochs * per_epoch
    if base.max_steps > 0:
        total = min(total, base.max_steps)

    pis = [s for k, s, _ in sources if k in constraint_lib.PI_CONSTRAINTS]
    oracles = [(s, p) for k, s, p in sources if k == "oracle"]
    has_grid = any(m.cfg.geo_loss == "mse-grid" for m in adapted if pis)
    oracle_place = oracles[0][1] if oracles else None
    setup = step_lib.Setup(base, total, pi_cfgs[0] if pis else None, oracle_place)
    gsetup = group_lib.GroupSetup(
        setup, has_pi=bool(pis), has_oracle=bool(oracles), has_grid=has_grid
    )
    mesh = group_lib.make_mesh(n_devices)
    n_total = group_lib.padded_count(len(adapted), mesh)
    stacked = group_lib.GroupSource(None, None)
    if pis:  # models without a PI hold the first one, unused (weight 0)
        rows = [
            s if k in constraint_lib.PI_CONSTRAINTS else pis[0] for k, s, _ in sources
        ]
        stacked = stacked._replace(pi=group_lib.stack_trees(rows, n_total))
    if oracles:
        rows = [s if k == "oracle" else oracles[0][0] for k, s, _ in sources]
        stacked = stacked._replace(oracle=group_lib.stack_trees(rows, n_total))
    hparams = group_lib.stack_trees(
        [group_lib.model_hparams(m.cfg) for m in adapted], n_total
    )
    records = [
        {
            "config": config_lib.to_dict(m.cfg),
            "total_steps": total,
            "batches_per_epoch": per_epoch,
            "data": str(Path(data_dir).resolve()),
            "dataset_meta": traj.meta,
            "train_windows": int(windows.robot.size),
            "val_windows": int(val_windows.robot.size),
            "pi": _pi_key(pi_cfgs[0])
            if m.cfg.constraint.kind in constraint_lib.PI_CONSTRAINTS
            else None,
        }
        for m in adapted
    ]
    return GroupPlan(
        gsetup,
        adapted,
        loaders,
        stacked,
        hparams,
        len(adapted),
        n_total,
        per_epoch,
        total,
        chunk_length(per_epoch, total, chunk_steps),
        mesh,
        records,
    )


def init_states(plan: GroupPlan):
    """Stacked initial :class:`~mpjax.pc.step.TrainState` (each model initialised as
    :func:`mpjax.pc.train.train` initialises it from its seed)."""
    cfg = plan.gsetup.setup.cfg
    init = step_lib.make_init(cfg.model, cfg.optimizer)
    states = []
    for m in plan.members:
        key = jax.random.key(m.cfg.seed, impl="rbg")
        state = init(key, step_lib.hparams_from_config(m.cfg))
        states.append(jax.device_get(state))
    return group_lib.stack_trees(states, plan.n_total)


def _spec_record(plan: GroupPlan) -> dict:
    return {
        "models": [m.name for m in plan.members],
        "configs": [r["config"] for r in plan.records],
        "total_steps": plan.total_steps,
        "batches_per_epoch": plan.per_epoch,
        "epochs": -(-plan.total_steps // plan.per_epoch),
        "chunk": plan.chunk,
    }


def _epoch_row(epoch: int, step: int, sums: np.ndarray, wall: float) -> dict:
    count = max(float(sums[-1]), 1.0)
    row = {"epoch": epoch, "step": step}
    row.update(
        {f"train_{k}": float(sums[i]) / count for i, k in enumerate(EPOCH_FIELDS)}
    )
    img, geo = row["train_img_term"], row["train_geo_term"]
    row["geo_img_ratio"] = geo / img if img > 0 else float("nan")
    row["wall_s"] = wall
    return row


def _write_csv(path: Path, rows: list[dict]) -> None:
    if rows:
        train_lib._write_metrics_csv(path, rows)


def group_status(out_dir) -> dict:
    """``{"step", "total_steps", "epochs_done", "epochs", "done"}`` of the group in
    ``out_dir`` (None for the sizes of a group that has not started)."""
    path = Path(out_dir) / "group.json"
    if not path.is_file():
        return train_lib.not_started()
    record = json.loads(path.read_text())
    step = int(record.get("step", 0))
    return {
        "step": step,
        "total_steps": int(record["total_steps"]),
        "epochs_done": step / int(record["batches_per_epoch"]),
        "epochs": int(record["epochs"]),
        "done": bool(record.get("done")),
    }


def train_group(
    members: list[Member],
    data_dir,
    out_dir,
    runs_dir,
    *,
    deadline: float | None = None,
    chunk_steps: int = 50,
    n_devices: int | None = None,
    log=print,
) -> dict:
    """Train (or resume) a group to its end or to ``deadline`` (``time.time()``).

    Args:
        members: the models (one dataset, one static architecture).
        data_dir: their dataset.
        out_dir: the group's folder (``group.json``, ``state.npz``,
            ``loss_balance.csv``, ``snapshots/``).
        runs_dir: where the finished models' run directories go (``NAME/``).
        deadline: stop before a chunk that would end after this wall-clock time
            (by the last chunk's duration; the call's first chunk always runs).
        chunk_steps: at most this many steps per compiled call.
        n_devices: devices of the model mesh (all).
        log: progress lines.

    Returns:
        ``{"step", "total_steps", "done", "models", "epochs_done"}``.
    """
    out_dir, runs_dir = Path(out_dir), Path(runs_dir)
    plan = plan_group(members, data_dir, chunk_steps, n_devices)
    spec = json.loads(json.dumps(_spec_record(plan)))  # as read back from disk
    spec_path = out_dir / "group.json"
    if spec_path.is_file():
        old = json.loads(spec_path.read_text())
        if {k: old.get(k) for k in spec} != spec:
            raise UserError(
                f"{out_dir} holds a different group (models or configs changed); "
                "use another --out"
            )
        if old.get("done"):
            return _summary(plan, plan.total_steps, True)
    n, epochs_total = plan.n_models, -(-plan.total_steps // plan.per_epoch)
    states = init_states(plan)
    sums = np.zeros((plan.n_total, len(EPOCH_FIELDS) + 1), np.float64)
    rows: list[list[dict]] = [[] for _ in range(n)]
    state_path = out_dir / STATE
    if state_path.is_file():
        states, extra = load_checkpoint(state_path, states)
        sums = np.asarray(extra["epoch_sums"], np.float64)
        rows = json.loads(str(extra["rows"]))
    else:
        atomic_write_json(spec_path, {**spec, "done": False})
    mesh = plan.mesh
    shard = group_lib.model_sharding(mesh)
    states = jax.device_put(states, shard)
    sources = jax.device_put(plan.sources, shard)
    hparams = jax.device_put(plan.hparams, shard)
    traj = data_lib.open_trajectories(data_dir)
    data = jax.device_put(group_lib.load_window_data(traj), group_lib.replicated(mesh))
    program = group_lib.make_group_chunk(plan.gsetup, mesh)
    step = int(np.asarray(jax.device_get(states.step))[0])
    chunk_s = None
    t_start = time.time()
    while step < plan.total_steps:
        # the first chunk of a call always runs (every call makes progress); a
        # later one only if it ends before the deadline
        if deadline is not None and chunk_s is not None:
            if time.time() + chunk_s > deadline:
                break
        steps = range(step, step + plan.chunk)
        idx = [group_lib.batch_indices(loader, steps) for loader in plan.loaders]
        idx += [idx[-1]] * (plan.n_total - n)
        robots = jax.device_put(np.stack([i[0] for i in idx]), shard)
        starts = jax.device_put(np.stack([i[1] for i in idx]), shard)
        t0 = time.time()
        states, metrics = program(states, robots, starts, data, sources, hparams)
        metrics = jax.device_get(metrics)
        chunk_s = time.time() - t0
        step += plan.chunk
        for i, k in enumerate(EPOCH_FIELDS):
            sums[:, i] += np.asarray(metrics[k], np.float64).sum(axis=1)
        sums[:, -1] += plan.chunk
        if step % plan.per_epoch == 0 or step == plan.total_steps:
            epoch = -(-step // plan.per_epoch)
            for j in range(n):
                rows[j].append(_epoch_row(epoch, step, sums[j], time.time() - t_start))
            sums[:] = 0
            _write_balance(out_dir / "loss_balance.csv", plan, rows)
            if epoch > epochs_total - plan.members[0].cfg.snapshot_epochs:
                host = jax.device_get(states)
                save_checkpoint(
                    out_dir / "snapshots" / f"epoch_{epoch:04d}.npz",
                    {"params": host.params, "model_state": host.model_state},
                )
        save_checkpoint(
            state_path, jax.device_get(states), epoch_sums=sums, rows=json.dumps(rows)
        )
        atomic_write_json(spec_path, {**spec, "done": False, "step": step})
        last = rows[0][-1] if rows[0] else None
        log(
            f"{out_dir.name}: {n} models x step {step}/{plan.total_steps} "
            f"(epoch {step / plan.per_epoch:.1f}/{epochs_total}), chunk {chunk_s:.1f} s"
            + (
                f", L_img {last['train_img_term']:.4g}, lambda L_geo "
                f"{last['train_geo_term']:.4g} ({plan.members[0].name})"
                if last
                else ""
            )
        )
    done = step >= plan.total_steps
    if done:
        write_runs(plan, jax.device_get(states), rows, out_dir, runs_dir)
        atomic_write_json(spec_path, {**spec, "done": True, "step": step})
    return _summary(plan, step, done)


def _summary(plan: GroupPlan, step: int, done: bool) -> dict:
    return {
        "step": step,
        "total_steps": plan.total_steps,
        "done": done,
        "models": [m.name for m in plan.members],
        "epochs_done": step // plan.per_epoch,
        "epochs": -(-plan.total_steps // plan.per_epoch),
    }


def _write_balance(path: Path, plan: GroupPlan, rows: list[list[dict]]) -> None:
    flat = [
        {"model": m.name, **r}
        for m, model_rows in zip(plan.members, rows, strict=True)
        for r in model_rows
    ]
    _write_csv(path, flat)


def write_runs(plan: GroupPlan, states, rows, out_dir: Path, runs_dir: Path) -> None:
    """One PC run directory per model (unstacked state, metrics, snapshots)."""
    snaps = sorted((out_dir / "snapshots").glob("epoch_*.npz"))
    template = {"params": states.params, "model_state": states.model_state}
    loaded = [(p.name, load_checkpoint(p, template)[0]) for p in snaps]
    for j, m in enumerate(plan.members):
        run = runs_dir / m.name
        for name, tree in loaded:
            save_checkpoint(
                run / train_lib.SNAPSHOTS / name, group_lib.unstack_tree(tree, j)
            )
        _write_csv(run / "metrics.csv", rows[j])
        save_checkpoint(
            run / train_lib.CHECKPOINT,
            group_lib.unstack_tree(states, j),
            epoch_sums=np.zeros(len(step_lib.METRIC_NAMES) + 1),
        )
        atomic_write_json(run / "config.json", plan.records[j])
