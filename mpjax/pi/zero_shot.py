"""Zero-shot path integration: a frozen PI decoded at every step of displacement
streams it was not trained on, its error against the true path, and the error's mean
with a 95 % percentile-bootstrap interval per step since the start.

One window of ``L`` steps (written per window, vmapped at the call site):

* ``displacement [L, 2]``: the per-step displacements fed to the PI (its units),
* ``target [L, 2]``: the true position after each step in the same frame, the start
  included (``origin + true displacement``),
* ``start_code [n_p]``: the place code of ``origin``, the PI's ``pos_1``.

The PI's estimate after step ``t`` is the top-k decoding (``PIConfig.decode_k``) of its
place code ``p_{t+1}``. The reference estimate is the constant start: its error is the
distance travelled from the origin, ``|target_t - origin|``. Errors are in the PI's
units (metres for ``velocity_scale = 1``).

On a robot dataset (:func:`evaluate_dataset`, ``mpjax pi eval RUN_DIR --data DATA``)
the windows are fed exactly as the PC constraint feeds them: each window of ``L + 1``
frames of one robot gives the ``L`` displacements of
:func:`mpjax.motion.displacement.ego_displacements` (body-frame velocities, midpoint
rule, egocentric frame of the window's first frame, times ``velocity_scale``) and the
true positions of :func:`mpjax.motion.displacement.true_displacements` plus
:data:`ORIGIN`; the PI starts from the place code of :data:`ORIGIN`
(:func:`mpjax.pi.train.load_frozen_pi`). Windows are non-overlapping by default
(``stride = L + 1``) and taken from all robots: the PI never saw any of them. Errors are
reported in robot centimetres (PI units divided by ``velocity_scale``).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import UserError, require
from mpjax.motion.displacement import window_displacements
from mpjax.motion.place_cells import decode, place_cell_centres
from mpjax.pi import model
from mpjax.pi.model import PIConfig, PIHparams
from mpjax.pi.train import load_frozen_pi, read_run_record, run_config_from_record
from mpjax.sim.dataset import gather_windows, read_motion, window_index

# pos_1 in PI arena coordinates (m): where every window starts (the PC constraint's
# default origin)
ORIGIN = (0.0, 0.0)


class PathErrors(NamedTuple):
    """Zero-shot errors of one window (or a batch, with leading axes).

    Attributes:
        decoded: ``[L, 2]`` decoded positions after steps 1..L.
        error: ``[L]`` distance of ``decoded`` from the target.
        zero_error: ``[L]`` distance of the constant start estimate from the target.
    """

    decoded: jax.Array
    error: jax.Array
    zero_error: jax.Array


class ErrorCurve(NamedTuple):
    """Mean error per step since the start and its 95 % bootstrap interval.

    Attributes:
        mean: ``[L]`` mean over windows.
        low, high: ``[L]`` 2.5 and 97.5 percentiles of bootstrap means.
    """

    mean: jax.Array
    low: jax.Array
    high: jax.Array


def decode_path(
    params: dict,
    hparams: PIHparams,
    cfg: PIConfig,
    displacement: jax.Array,
    start_code: jax.Array,
) -> jax.Array:
    """Decoded positions ``[L, 2]`` of the PI run over ``displacement [L, 2]`` from the
    place code ``start_code [n_p]``."""
    out = model.apply(params, hparams, cfg, displacement, start_code)
    return decode(out.logits, hparams.centres, cfg.decode_k)


def path_errors(
    params: dict,
    hparams: PIHparams,
    cfg: PIConfig,
    displacement: jax.Array,
    target: jax.Array,
    start_code: jax.Array,
    origin: jax.Array,
) -> PathErrors:
    """:class:`PathErrors` of one window (see the module docstring for the inputs;
    ``origin [2]``)."""
    decoded = decode_path(params, hparams, cfg, displacement, start_code)
    error = jnp.linalg.norm(decoded - target, axis=-1)
    zero_error = jnp.linalg.norm(target - origin[None, :], axis=-1)
    return PathErrors(decoded, error, zero_error)


@partial(jax.jit, static_argnames=("cfg",))
def batch_path_errors(
    params, hparams, cfg: PIConfig, displacement, target, start_code, origin
) -> PathErrors:
    """:func:`path_errors` over windows ``displacement, target [N, L, 2]`` (jitted;
    params, codes and origin shared)."""
    return jax.vmap(path_errors, in_axes=(None, None, None, 0, 0, None, None))(
        params, hparams, cfg, displacement, target, start_code, origin
    )


def bootstrap_step(errors, n_real, key):
    """One bootstrap mean ``[L]``: ``N`` draws among the first ``n_real`` windows of
    ``errors [N, L]``, the draws past ``n_real`` weighted 0 (fixed shapes)."""
    n = errors.shape[0]
    draws = jax.random.uniform(key, (n,))
    index = jnp.minimum((draws * n_real).astype(jnp.int32), n - 1)
    weight = (jnp.arange(n) < n_real).astype(errors.dtype)
    return jnp.einsum("n,nl->l", weight, errors[index]) / n_real


@partial(jax.jit, static_argnames=("n_resamples",))
def error_curve(
    key: jax.Array, errors: jax.Array, n_real: jax.Array, n_resamples: int = 1000
) -> ErrorCurve:
    """Mean of ``errors [N, L]`` over the first ``n_real`` windows (the rest is
    padding) and its 95 % percentile-bootstrap interval (``n_resamples`` resamples of
    the windows with replacement)."""
    n_real = jnp.asarray(n_real, errors.dtype)
    weight = (jnp.arange(errors.shape[0]) < n_real).astype(errors.dtype)
    mean = jnp.einsum("n,nl->l", weight, errors) / n_real
    keys = jax.random.split(key, n_resamples)
    means = jax.lax.map(partial(bootstrap_step, errors, n_real), keys)  # [B, L]
    low, high = jnp.quantile(means, jnp.asarray([0.025, 0.975]), axis=0)
    return ErrorCurve(mean, low, high)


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
    """Settings of the zero-shot evaluation on a robot dataset.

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
    """``(source, pi_cfg, run_config)`` of a PI run, loaded as the constraint loads it
    (:func:`mpjax.pi.train.load_frozen_pi` from :data:`ORIGIN`) and checked for its
    place-cell layout."""
    run = run_config_from_record(read_run_record(run_dir))
    source, pi_cfg, _ = load_frozen_pi(str(run_dir), ORIGIN)
    check_layout(
        run_dir, source.hparams, pi_cfg, run.trajectory.arena_size, settings.n_place
    )
    half = run.trajectory.arena_size / 2
    require(
        all(abs(o) < half for o in ORIGIN),
        f"the start {ORIGIN} lies outside PI run {run_dir}'s arena",
    )
    return source, pi_cfg, run


def evaluate(source, pi_cfg, windows: dict, settings: ZeroShotSettings) -> dict:
    """Zero-shot errors of a loaded PI on gathered windows.

    Args:
        source: :class:`mpjax.pi.train.PISource`.
        pi_cfg: its ``PIConfig``.
        windows: :func:`mpjax.sim.dataset.gather_windows` output (``N`` windows of
            ``L + 1`` frames).
        settings: evaluation settings.

    Returns:
        Host arrays: ``error_cm``, ``zero_error_cm`` ``[N, L]``; curves ``mean_cm``,
        ``low_cm``, ``high_cm`` and ``zero_mean_cm``, ``zero_low_cm``,
        ``zero_high_cm`` ``[L]``; ``decoded``, ``target`` ``[n_plot, L + 1, 2]``
        (start included, robot metres); ``target_all`` ``[N, L + 1, 2]`` (PI units).
    """
    origin = jnp.asarray(ORIGIN, jnp.float32)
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
        displacement, target = window_displacements(
            *(
                jnp.asarray(part[k])
                for k in ("velocity", "time", "position", "heading")
            ),
            settings.velocity_scale,
            ORIGIN,
        )
        out = batch_path_errors(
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
    curve = error_curve(key_pi, jnp.asarray(error), n, settings.n_resamples)
    zero_curve = error_curve(key_zero, jnp.asarray(zero), n, settings.n_resamples)
    start = np.broadcast_to(np.asarray(ORIGIN, np.float32), (n, 1, 2))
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
