"""Latents of a PC model on a dataset's windows, and the map scores of latents.

Latents are S's outputs, flattened ``h w C``. Two scoring protocols:

* ``"last-step"`` (the primary score), the reference predictive coder's
  (``notebooks/predictive_coding.ipynb`` of ``jgornet/predictive-coding-recovers-maps``:
  ``generate_latents(model, images)[:, -1]`` paired with the last frame's position):
  every window of stride 1 over the held-out robots, and of each window its last
  output, which has seen all ``T`` frames, paired with frame ``T``'s true position.
  The probe is fitted on the last outputs of training-robot windows (the reference
  fits and scores its probe on the same latents; mpjax scores held-out robots).
* ``"all-steps"``: non-overlapping held-out windows, every ``h_t`` that predicts a
  frame ``t >= 2`` (it has seen frames ``1..t-1``) paired with frame ``t``'s position,
  pooled, including the first steps of a window, which have seen one or two frames.

Every window is evaluated in eval mode (BatchNorm running statistics). The next-image
error is the per-frame MSE in ``[0, 1]`` pixel units and in the dataset's standardised
units (:mod:`mpjax.pc.pixels`), the latter comparable with the paper's tables.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.metrics.neighborhood import neighborhood_scores
from mpjax.pc import data as data_lib
from mpjax.pc import model as model_lib
from mpjax.pc import step as step_lib


@functools.lru_cache(maxsize=8)
def forward_fn(setup, last_only: bool):
    """Jitted ``forward(params, model_state, batch, source, pixel_std) -> (latent [B,
    S, D], error_unit [B, S], error_std [B, S], head [B, S], predicted [1, S, H, W, 3]
    in [0, 1]: the first window's, for the figure)`` with ``S = 1`` (``last_only``:
    the window's last latent) or ``T - 1``;
    ``pixel_std [3]`` (0-255) sets the standardised error's units; ``head`` is NaN
    without a geometric constraint. With ``last_only`` the latent is the output after
    frame ``T`` and the errors are those of the prediction of frame ``T``. One compile
    per setup and protocol."""
    cfg = setup.cfg
    mcfg = cfg.model
    unit = model_lib.unit_scale(mcfg).reshape(1, 1, 1, 1, -1)

    @jax.jit
    def forward(params, model_state, batch, source, pixel_std):
        frames = model_lib.input_frames(batch["frames"], mcfg)
        velocity = batch["velocity"] if mcfg.velocity_input else None
        out, _ = model_lib.apply(params, model_state, frames, mcfg, False, velocity)
        diff = (out.predicted - frames[:, 1:]) * unit  # [B, T-1, H, W, 3] in [0, 1]
        error_unit = jnp.mean(jnp.square(diff), axis=(2, 3, 4))
        per_std = (255.0 / pixel_std).reshape(1, 1, 1, 1, -1)
        error_std = jnp.mean(jnp.square(diff * per_std), axis=(2, 3, 4))
        target = step_lib.geo_targets(setup, source, batch)
        if target is not None:
            head = step_lib.head_errors(setup, source, out.logits, target)
        else:
            head = jnp.full(error_unit.shape, jnp.nan)
        flat = out.latent.reshape(*out.latent.shape[:2], -1)  # [B, T, D]
        predicted = model_lib.to_unit(out.predicted[:1], mcfg)  # only for the figure
        if last_only:  # the output that has seen the whole window
            return (
                flat[:, -1:],
                error_unit[:, -1:],
                error_std[:, -1:],
                head[:, -1:],
                predicted[:, -1:],
            )
        return flat[:, :-1], error_unit, error_std, head, predicted  # h_2..h_T

    return forward


def collect(setup, state, source, traj, windows, batch_size: int, pixel_std, last_only):
    """Eval-mode pass over ``windows`` (:class:`mpjax.pc.data.Windows`).

    Returns:
        dict of host arrays with ``n = windows`` (``last_only``) or ``windows x (T -
        1)`` rows, window-major: ``latent [n, D]``, ``position [n, 2]`` (world m),
        ``step [n]`` (1-based frame index in its window), ``frame_error [n]`` and
        ``frame_error_std [n]`` (next-image MSE in [0, 1] and standardised units),
        ``head_error [n]`` (NaN without a constraint), and ``sample``: the first
        window's predicted and true frames (both ``[S, H, W, 3]`` in [0, 1]).
    """
    length = setup.cfg.model.seq_len
    forward = forward_fn(setup, last_only)
    std = jnp.asarray(pixel_std, jnp.float32)
    loader = data_lib.Loader(traj, windows, length, batch_size, shuffle=False)
    parts = {k: [] for k in ("latent", "position", "step", "err", "err_std", "head")}
    sample = None
    first = length - 1 if last_only else 1
    for batch in loader.epoch(0):
        latent, err, err_std, head, predicted = jax.device_get(
            forward(state.params, state.model_state, batch, source, std)
        )
        steps = latent.shape[1]
        parts["latent"].append(latent.reshape(-1, latent.shape[-1]))
        parts["position"].append(batch["position"][:, first:].reshape(-1, 2))
        parts["step"].append(np.tile(np.arange(first, length) + 1, len(latent)))
        parts["err"].append(err.reshape(-1))
        parts["err_std"].append(err_std.reshape(-1))
        parts["head"].append(head.reshape(-1))
        if sample is None:
            truth = batch["frames"][0, first:].astype(np.float32) / 255.0
            sample = (predicted[0], truth[:steps])
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return {
        "latent": cat["latent"].astype(np.float32),
        "position": cat["position"].astype(np.float64),
        "step": cat["step"],
        "frame_error": cat["err"],
        "frame_error_std": cat["err_std"],
        "head_error": cat["head"],
        "sample": sample,
    }


def last_step_windows(traj, length: int, split: str, val_fraction: float, cap: int):
    """Windows for the last-step protocol: stride 1 over ``split``'s robots, evenly
    thinned (a larger stride) to at most ``cap`` windows."""
    windows = data_lib.split_windows(traj, length, split, val_fraction, stride=1)
    n = windows.robot.size
    if n <= cap:
        return windows
    keep = np.linspace(0, n - 1, cap).round().astype(np.int64)
    return data_lib.Windows(windows.robot[keep], windows.start[keep])


def window_frames(traj, windows, offset: int, pixel_mean, pixel_std) -> np.ndarray:
    """Frame ``start + offset`` of every window, standardised per channel with the
    given statistics (0-255 scale) and flattened: ``[n, H W 3]`` float32 (the raw
    pixels used as a baseline latent)."""
    mean = np.asarray(pixel_mean, np.float32)
    std = np.asarray(pixel_std, np.float32)
    rows = [
        traj.read(int(r), int(s) + offset, 1)["frames"][0]
        for r, s in zip(windows.robot, windows.start, strict=True)
    ]
    frames = (np.stack(rows).astype(np.float32) - mean) / std
    return frames.reshape(len(rows), -1)


def subsample(n: int, cap: int, seed: int) -> np.ndarray:
    """Sorted indices of at most ``cap`` of ``n`` rows (all when ``n <= cap``)."""
    if n <= cap:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, cap, replace=False))


def map_scores(positions, latents, ks, cap: int, seed: int) -> dict:
    """H(k), LCMC(k), T(k), C(k) of ``latents [n, D]`` against ``positions [n, 2]``
    on at most ``cap`` rows (:func:`subsample`); ``ks`` at or above half the rows are
    dropped. Returns lists and their means, ``n_frames``, ``ks``."""
    idx = subsample(len(latents), cap, seed)
    ks = tuple(k for k in ks if 1 <= k < len(idx) / 2)
    if not ks:
        return {"n_frames": int(len(idx)), "ks": []}
    scores = neighborhood_scores(positions[idx], latents[idx], ks)
    scores = {k: np.asarray(v, np.float64) for k, v in scores.items()}
    return {
        "n_frames": int(len(idx)),
        "ks": list(ks),
        **{name: scores[name].tolist() for name in ("H", "LCMC", "T", "C")},
        "H_mean": float(np.mean(scores["H"])),
        "LCMC_mean": float(np.mean(scores["LCMC"])),
    }


def step_variance_share(latents: np.ndarray, steps: np.ndarray) -> float:
    """Share of the latents' total variance explained by the step index within the
    window: ``sum_s n_s |mean_s - mean|^2 / sum_i |h_i - mean|^2`` (0: the step
    index carries none of the variance, 1: all of it)."""
    x = latents.astype(np.float64)
    centre = x.mean(axis=0)
    total = float(np.sum(np.square(x - centre)))
    between = 0.0
    for s in np.unique(steps):
        rows = x[steps == s]
        between += len(rows) * float(np.sum(np.square(rows.mean(axis=0) - centre)))
    return between / total if total > 0 else 0.0
