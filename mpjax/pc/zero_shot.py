"""A frozen PI on a dataset's windows exactly as the PC constraint feeds it.

Each window of ``L + 1`` frames of one robot gives the ``L`` displacements of
:func:`mpjax.pc.constraint.ego_displacements` (body-frame velocities, midpoint rule,
egocentric frame of the window's first frame, times ``velocity_scale``) and the true
positions of :func:`mpjax.pc.constraint.true_displacements` plus ``origin``; the PI
starts from the place code of ``origin`` (``load_pi_source``, the constraint's own
loader) and is decoded after every step (:mod:`mpjax.pi.zero_shot`). Windows are
non-overlapping by default (``stride = L + 1``) and taken from all robots: the PI never
saw any of them. Errors are reported in robot centimetres (PI units divided by
``velocity_scale``).
"""

from __future__ import annotations

import dataclasses
import json
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import UserError, require
from mpjax.io import atomic_write_json
from mpjax.motion import match
from mpjax.motion.place_cells import place_cell_centres
from mpjax.motion.trajectory import TrajectoryConfig
from mpjax.pc.constraint import (
    ConstraintConfig,
    ego_displacements,
    load_pi_source,
    true_displacements,
)
from mpjax.pi import zero_shot
from mpjax.pi.train import run_config_from_record
from mpjax.sim.dataset import open_dataset, read_meta

MOTION_FIELDS = ("velocity", "time", "position", "heading")


def read_motion(path) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, meta)``: the dataset's ``velocity [R, S, 3]``, ``time [R, S]``,
    ``position [R, S, 2]`` and ``heading [R, S]`` (float32, all shards), without its
    frames. A dataset without (finite) velocities is a :class:`UserError`."""
    path = Path(path)
    meta = read_meta(path)
    shards = meta.get("shards") or []
    require(bool(shards), f"dataset {path} has no shards yet")
    for entry in shards:
        file = path / str(entry.get("name")) / "velocity.npy"
        require(
            file.is_file(),
            f"dataset {path} has no velocities ({file} is missing): zero-shot path "
            "integration needs the robot's ego-motion stream",
        )
    dataset = open_dataset(path)
    arrays = {name: dataset.array(name).astype(np.float32) for name in MOTION_FIELDS}
    require(
        bool(np.all(np.isfinite(arrays["velocity"]))),
        f"dataset {path} has non-finite velocities",
    )
    return arrays, dataset.meta


def window_index(
    n_robots: int,
    n_frames: int,
    steps: int,
    stride: int | None = None,
    max_windows: int | None = None,
    seed: int = 0,
) -> np.ndarray:
    """``[N, 2]`` (robot, first frame) of the windows of ``steps + 1`` frames,
    ``stride`` frames apart (default ``steps + 1``: non-overlapping), at most
    ``max_windows`` of them (a seeded subset, in order)."""
    require(steps >= 1, f"window must have >= 1 step, got {steps}")
    require(
        steps + 1 <= n_frames,
        f"a window of {steps} steps needs {steps + 1} frames, the dataset has "
        f"{n_frames} per robot",
    )
    stride = steps + 1 if stride is None else stride
    require(stride >= 1, f"window stride must be >= 1, got {stride}")
    starts = np.arange(0, n_frames - steps, stride, dtype=np.int64)
    robots = np.arange(n_robots, dtype=np.int64)
    index = np.stack(np.meshgrid(robots, starts, indexing="ij"), -1).reshape(-1, 2)
    if max_windows is not None and len(index) > max_windows:
        keep = np.random.default_rng(seed).choice(len(index), max_windows, False)
        index = index[np.sort(keep)]
    return index


def gather_windows(motion: dict, index: np.ndarray, steps: int) -> dict:
    """:data:`MOTION_FIELDS` of windows ``index [N, 2]``: ``[N, steps + 1, ...]``."""
    frames = index[:, 1:2] + np.arange(steps + 1)[None, :]  # [N, L+1]
    robots = index[:, 0:1]
    return {name: motion[name][robots, frames] for name in MOTION_FIELDS}


@partial(jax.jit, static_argnames=("cfg",))
def constraint_windows(velocity, time, position, heading, cfg: ConstraintConfig):
    """PI inputs and targets of windows ``[N, L+1, ...]`` as the constraint makes them.

    Returns:
        ``(displacement [N, L, 2], target [N, L, 2])`` in PI units, ``target`` the
        true position after each step (``origin`` + true displacement).
    """
    scale, origin = cfg.velocity_scale, jnp.asarray(cfg.origin, jnp.float32)
    displacement = jax.vmap(ego_displacements, in_axes=(0, 0, None))(
        velocity, time, scale
    )
    target = jax.vmap(true_displacements, in_axes=(0, 0, None))(
        position, heading, scale
    )
    return displacement, target + origin[None, None, :]


def read_run_record(run_dir) -> dict:
    """``config.json`` of a PI run (a missing or corrupt file is a
    :class:`UserError`)."""
    path = Path(run_dir) / "config.json"
    require(path.is_file(), f"no config.json in PI run {run_dir}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"corrupt {path}: {err}") from None


def check_layout(run_dir, hparams, pi_cfg, arena_size: float, n_place=None) -> None:
    """The run's real place cells must be the ``sqrt(n_p) x sqrt(n_p)`` lattice over
    its ``arena_size`` m arena centred on the origin (the layout the constraint's start
    convention assumes), with ``n_place`` cells when given."""
    mask = np.asarray(hparams.place_mask) > 0
    real = int(mask.sum())
    require(
        n_place is None or real == n_place,
        f"PI run {run_dir} has {real} place cells, expected {n_place} (another "
        "place-cell layout)",
    )
    centres = np.asarray(hparams.centres)[mask]
    try:
        lattice = np.asarray(
            place_cell_centres(
                dataclasses.replace(pi_cfg.place_cell_config(arena_size), n_place=real)
            )
        )
    except UserError:
        lattice = None
    require(
        lattice is not None
        and lattice.shape == centres.shape
        and np.allclose(lattice, centres, atol=1e-5),
        f"PI run {run_dir}: its place cells are not the {real}-cell lattice over its "
        f"{arena_size} m arena (another place-cell layout)",
    )


@dataclasses.dataclass(frozen=True)
class ZeroShotSettings:
    """Settings of the zero-shot evaluation.

    Attributes:
        steps: steps per window ``L`` (frames ``L + 1``).
        stride: frames between window starts (None: ``L + 1``, non-overlapping).
        max_windows: at most this many windows (None: all).
        velocity_scale: robot metres -> PI units (the constraint's; 1 keeps metres).
        batch_size: windows per jitted call.
        n_resamples: bootstrap resamples of the 95 % interval.
        n_plot: windows whose decoded paths are kept for figures.
        seed: seed of the window subset and the bootstrap.
        n_place: place cells the run must have (None: any lattice).
    """

    steps: int = 40
    stride: int | None = None
    max_windows: int | None = None
    velocity_scale: float = 1.0
    batch_size: int = 256
    n_resamples: int = 1000
    n_plot: int = 4
    seed: int = 0
    n_place: int | None = None

    def validate(self) -> None:
        require(self.steps >= 1, f"window steps must be >= 1, got {self.steps}")
        for name in ("batch_size", "n_resamples", "n_plot"):
            value = getattr(self, name)
            require(value >= 1, f"{name} must be >= 1, got {value}")
        require(
            self.max_windows is None or self.max_windows >= 1,
            f"max_windows must be >= 1, got {self.max_windows}",
        )
        require(
            self.velocity_scale > 0,
            f"velocity_scale must be > 0, got {self.velocity_scale}",
        )


def load_pi(run_dir, settings: ZeroShotSettings):
    """``(source, pi_cfg, run_config)`` of a PI run, loaded by the constraint's loader
    and checked for its place-cell layout."""
    run = run_config_from_record(read_run_record(run_dir))
    cfg = ConstraintConfig(
        kind="brain-pi", pi_run=str(run_dir), velocity_scale=settings.velocity_scale
    )
    source, pi_cfg, _ = load_pi_source(cfg)
    check_layout(
        run_dir, source.hparams, pi_cfg, run.trajectory.arena_size, settings.n_place
    )
    half = run.trajectory.arena_size / 2
    require(
        all(abs(o) < half for o in cfg.origin),
        f"the start {cfg.origin} lies outside PI run {run_dir}'s arena",
    )
    return source, pi_cfg, run


def evaluate(source, pi_cfg, windows: dict, settings: ZeroShotSettings) -> dict:
    """Zero-shot errors of a loaded PI on gathered windows.

    Args:
        source: :class:`mpjax.pc.constraint.PISource`.
        pi_cfg: its ``PIConfig``.
        windows: :func:`gather_windows` output (``N`` windows of ``L + 1`` frames).
        settings: evaluation settings.

    Returns:
        Host arrays: ``error_cm``, ``zero_error_cm`` ``[N, L]``; curves ``mean_cm``,
        ``low_cm``, ``high_cm`` and ``zero_mean_cm``, ``zero_low_cm``,
        ``zero_high_cm`` ``[L]``; ``decoded``, ``target`` ``[n_plot, L + 1, 2]``
        (start included, robot metres); ``target_all`` ``[N, L + 1, 2]`` (PI units).
    """
    cfg = ConstraintConfig(velocity_scale=settings.velocity_scale)
    origin = jnp.asarray(cfg.origin, jnp.float32)
    n = windows["velocity"].shape[0]
    require(n >= 1, "no windows to evaluate")
    batch = settings.batch_size
    errors, zeros, decoded, targets = [], [], [], []
    for lo in range(0, n, batch):
        part = {k: v[lo : lo + batch] for k, v in windows.items()}
        size = part["velocity"].shape[0]
        pad = batch - size if n > batch else 0  # one compiled shape per run
        part = {
            k: np.concatenate([v, np.repeat(v[-1:], pad, 0)]) for k, v in part.items()
        }
        displacement, target = constraint_windows(
            *(
                jnp.asarray(part[k])
                for k in ("velocity", "time", "position", "heading")
            ),
            cfg,
        )
        out = zero_shot.batch_path_errors(
            source.params,
            source.hparams,
            pi_cfg,
            displacement,
            target,
            source.start_code,
            origin,
        )
        errors.append(np.asarray(out.error)[:size])
        zeros.append(np.asarray(out.zero_error)[:size])
        decoded.append(np.asarray(out.decoded)[:size])
        targets.append(np.asarray(target)[:size])
    to_cm = 100.0 / settings.velocity_scale
    error = np.concatenate(errors) * to_cm
    zero = np.concatenate(zeros) * to_cm
    key_pi, key_zero = jax.random.split(jax.random.key(settings.seed))
    curve = zero_shot.error_curve(key_pi, jnp.asarray(error), n, settings.n_resamples)
    zero_curve = zero_shot.error_curve(
        key_zero, jnp.asarray(zero), n, settings.n_resamples
    )
    start = np.broadcast_to(np.asarray(cfg.origin, np.float32), (n, 1, 2))
    decoded = np.concatenate([start, np.concatenate(decoded)], axis=1)
    target = np.concatenate([start, np.concatenate(targets)], axis=1)
    return {
        "error_cm": error,
        "zero_error_cm": zero,
        "mean_cm": np.asarray(curve.mean),
        "low_cm": np.asarray(curve.low),
        "high_cm": np.asarray(curve.high),
        "zero_mean_cm": np.asarray(zero_curve.mean),
        "zero_low_cm": np.asarray(zero_curve.low),
        "zero_high_cm": np.asarray(zero_curve.high),
        "decoded": decoded[: settings.n_plot] / settings.velocity_scale,
        "target": target[: settings.n_plot] / settings.velocity_scale,
        "target_all": target,
    }


def summary(result: dict, arena_size: float, velocity_scale: float) -> dict:
    """JSON-ready summary of :func:`evaluate`: curves per step since the start and
    the fraction of windows whose true position lies outside the PI's arena."""
    half = arena_size / 2
    target = result["target_all"][:, 1:]  # PI units
    outside = np.mean(np.any(np.abs(target) > half, axis=-1), axis=0)
    keys = ("mean_cm", "low_cm", "high_cm", "zero_mean_cm", "zero_low_cm")
    out = {k: np.asarray(result[k]).tolist() for k in (*keys, "zero_high_cm")}
    out.update(
        n_windows=int(result["error_cm"].shape[0]),
        steps=int(result["error_cm"].shape[1]),
        outside_arena=outside.tolist(),
        velocity_scale=velocity_scale,
        interval="95 % percentile bootstrap over windows",
    )
    return out


def evaluate_dataset(run_dir, data_dir, settings: ZeroShotSettings) -> dict:
    """:func:`summary` of PI run ``run_dir`` on dataset ``data_dir`` (the
    ``mpjax pi eval RUN_DIR --data DATA`` evaluation)."""
    settings.validate()
    source, pi_cfg, run = load_pi(run_dir, settings)
    motion, meta = read_motion(data_dir)
    n_robots, n_frames = motion["velocity"].shape[:2]
    index = window_index(
        n_robots,
        n_frames,
        settings.steps,
        settings.stride,
        settings.max_windows,
        settings.seed,
    )
    windows = gather_windows(motion, index, settings.steps)
    result = evaluate(source, pi_cfg, windows, settings)
    out = summary(result, run.trajectory.arena_size, settings.velocity_scale)
    out.update(
        run=str(run_dir),
        data=str(data_dir),
        scene=(meta.get("scene") or {}).get("name", ""),
        pretraining_steps=int(run.trajectory.n_steps),
    )
    return out


@jax.jit
def _stream_kinematics(velocity, time, scale):
    """Kinematics of the constraint's displacements of whole robot streams
    ``velocity [R, S, 3]``, ``time [R, S]``, and the step durations ``[R, S-1]``."""
    displacement = jax.vmap(ego_displacements, in_axes=(0, 0, None))(
        velocity, time, scale
    )
    dt = time[:, 1:] - time[:, :-1]
    return match.step_kinematics(displacement, dt), dt


def dataset_kinematics(
    data_dirs, velocity_scale: float = 1.0
) -> tuple[match.StepKinematics, np.ndarray]:
    """:func:`mpjax.motion.match.step_kinematics` of the displacement streams the
    constraint makes from every robot of ``data_dirs`` (whole trajectories, PI units),
    and their step durations ``dt`` (s)."""
    speeds, turns, valid, dts = [], [], [], []
    for path in data_dirs:
        motion, _ = read_motion(path)
        velocity, time = motion["velocity"], motion["time"]
        require(velocity.shape[1] >= 3, f"dataset {path} has fewer than 3 frames")
        kin, dt = _stream_kinematics(velocity, time, velocity_scale)
        speeds.append(np.asarray(kin.speed).ravel())
        turns.append(np.asarray(kin.turn_rate).ravel())
        valid.append(np.asarray(kin.turn_valid).ravel())
        dts.append(np.asarray(dt).ravel())
    kinematics = match.StepKinematics(
        np.concatenate(speeds), np.concatenate(turns), np.concatenate(valid)
    )
    return kinematics, np.concatenate(dts)


def matched_trajectory(
    base: TrajectoryConfig, data_dirs, velocity_scale: float = 1.0
) -> tuple[TrajectoryConfig, dict]:
    """``base`` matched to the pooled motion of ``data_dirs`` as the constraint feeds
    it (:func:`mpjax.motion.match.matched_trajectory_config`), and the JSON record of
    what was measured and set."""
    require(bool(data_dirs), "no dataset to match the motion of")
    kinematics, dt = dataset_kinematics(data_dirs, velocity_scale)
    stats = match.motion_stats(kinematics, dt)
    matched = match.matched_trajectory_config(stats, base)
    record = {
        "datasets": [str(p) for p in data_dirs],
        "velocity_scale": velocity_scale,
        "measured": dataclasses.asdict(stats),
        "set": {
            k: getattr(matched, k)
            for k in ("dt", "speed_scale", "turn_mean", "turn_std")
        },
    }
    return matched, record


def record_motion_match(run_dir, record: dict) -> None:
    """Add ``motion_match`` (:func:`matched_trajectory`'s record) to the PI run's
    ``config.json``."""
    config = read_run_record(run_dir)
    config["motion_match"] = record
    atomic_write_json(Path(run_dir) / "config.json", config)
