"""Absolute-position probe: the paper's downstream position predictor.

Paper, Methods "Downstream tasks" (after Gornet & Thomson 2024): an auxiliary network
maps the latent state ``h_t`` to the 2-D position; it is "a convolution-pooling block
followed by two linear layers". Here:

- map latents ``[N, H, W, C]`` (NHWC, as :mod:`mpjax.nn`): ``conv k x k (C ->
  conv_channels, 'SAME') -> ReLU -> max-pool p x p (stride p, window clipped to the
  map) -> flatten -> dense(hidden) -> ReLU -> dense(2)``;
- vector latents ``[N, D]``: the same without the convolution-pooling block (a 1 x 1
  map has nothing to pool).

Inputs are standardised per feature with the training split's statistics and targets
with the training positions' mean/std; the network is trained with
:func:`mpjax.optim.adam` on mini-batches (one jitted ``lax.scan``) and **scored on a
held-out split**: mean/median Euclidean error (metres), the fraction of test samples
within ``radius`` metres, the trivial baseline (predict the mean training position), and
a per-bin mean-error heatmap over the arena (paper Fig. 5d).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from mpjax import optim
from mpjax.errors import require
from mpjax.metrics.gridness import ratemaps
from mpjax.nn import conv, dense, pool


@dataclasses.dataclass(frozen=True)
class ProbeConfig:
    """Static probe settings.

    Attributes:
        conv_channels: output channels of the convolution.
        kernel_size: convolution kernel (odd, 'SAME' padding).
        pool: max-pool window and stride (clipped to the map size).
        hidden: width of the first linear layer.
        steps: Adam steps.
        batch_size: mini-batch size (clipped to the training-set size).
    """

    conv_channels: int = 64
    kernel_size: int = 3
    pool: int = 2
    hidden: int = 256
    steps: int = 2000
    batch_size: int = 256


class ProbeHParams(NamedTuple):
    """Sweepable probe hyper-parameters (arrays allowed)."""

    learning_rate: float | jax.Array = 1e-3
    weight_decay: float | jax.Array = 0.0


class ProbeModel(NamedTuple):
    """A trained probe: parameters and the normalisation of inputs and targets."""

    params: dict
    in_mean: jax.Array  # latent.shape[1:]
    in_std: jax.Array  # latent.shape[1:]
    out_mean: jax.Array  # [2], metres
    out_std: jax.Array  # [2], metres


def _pooled_size(size: int, pool: int) -> int:
    window = min(pool, size)
    return (size - window) // window + 1


def probe_init(key, latent_shape: tuple[int, ...], cfg: ProbeConfig) -> dict:
    """Initialise the probe for one latent of shape ``(H, W, C)`` or ``(D,)``.

    Returns:
        ``{"conv": ..., "hidden": ..., "out": ...}`` (``"conv"`` only for map latents).
    """
    require(
        len(latent_shape) in (1, 3),
        f"latent must be a vector (D,) or a map (H, W, C), got shape {latent_shape}",
    )
    require(cfg.kernel_size % 2 == 1, f"kernel_size must be odd, got {cfg.kernel_size}")
    key_conv, key_hidden, key_out = jax.random.split(key, 3)
    params = {}
    if len(latent_shape) == 3:
        h, w, c = latent_shape
        params["conv"] = conv.conv2d_init(
            key_conv, c, cfg.conv_channels, cfg.kernel_size
        )
        features = _pooled_size(h, cfg.pool) * _pooled_size(w, cfg.pool)
        features *= cfg.conv_channels
    else:
        features = latent_shape[0]
    params["hidden"] = dense.dense_init(key_hidden, features, cfg.hidden)
    params["out"] = dense.dense_init(key_out, cfg.hidden, 2)
    return params


def _conv_same(params: dict, x):
    """``conv.conv2d`` with odd ``k x k`` HWIO kernel and ``'SAME'`` zero padding,
    ``[N, H, W, C] -> [N, H, W, O]``, as one matmul over the ``k x k`` shifted views
    of the map: a convolution inside the training scan runs on XLA:CPU's slow path
    (~60x a step outside the scan), and a matmul batches over probes under vmap."""
    kh, kw, c, _ = params["w"].shape
    n, h, w, _ = x.shape
    padded = jnp.pad(x, ((0, 0), (kh // 2, kh // 2), (kw // 2, kw // 2), (0, 0)))
    views = [padded[:, i : i + h, j : j + w] for i in range(kh) for j in range(kw)]
    views = jnp.concatenate(views, axis=-1)  # [N, H, W, kh kw C]
    kernel = params["w"].reshape(kh * kw * c, -1)  # [kh kw C, O]
    return jnp.einsum("nhwk,ko->nhwo", views, kernel) + params["b"][None, None, None]


def probe_apply(params: dict, latents, cfg: ProbeConfig):
    """Standardised position predictions ``[N, 2]`` from standardised ``latents``.

    Args:
        params: from :func:`probe_init`.
        latents: ``[N, H, W, C]`` or ``[N, D]`` (batch-native).
        cfg: static settings.
    """
    x = latents
    if "conv" in params:
        x = jax.nn.relu(_conv_same(params["conv"], x))
        window = (min(cfg.pool, x.shape[1]), min(cfg.pool, x.shape[2]))
        x = pool.max_pool(x, window)
        x = x.reshape(x.shape[0], -1)
    x = jax.nn.relu(dense.dense(params["hidden"], x))
    return dense.dense(params["out"], x)


def _train_step(cfg, opt, impl, latents, targets, carry, key_data):
    """One Adam step on a random mini-batch; ``lax.scan`` body over raw key data of
    PRNG implementation ``impl`` (typed keys as scan inputs under ``vmap`` trip JAX's
    key-reuse checker)."""
    params, opt_state = carry
    key = jax.random.wrap_key_data(key_data, impl=impl)
    n = latents.shape[0]
    batch = jax.random.randint(key, (min(cfg.batch_size, n),), 0, n)
    x = jnp.take(latents, batch, axis=0)
    y = jnp.take(targets, batch, axis=0)

    def loss_fn(p):
        return jnp.mean(jnp.sum((probe_apply(p, x, cfg) - y) ** 2, axis=-1))

    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, opt_state = opt.update(grads, opt_state, params)
    return (optim.apply_updates(params, updates), opt_state), loss


def _fit_probe(key, latents, positions, hparams: ProbeHParams, cfg: ProbeConfig):
    """:func:`fit_probe` before ``jit``: one probe, vmappable over states."""
    latents = jnp.asarray(latents, jnp.float32)
    positions = jnp.asarray(positions, jnp.float32)
    in_mean = jnp.mean(latents, axis=0)
    in_std = jnp.std(latents, axis=0) + 1e-6
    out_mean = jnp.mean(positions, axis=0)
    out_std = jnp.std(positions, axis=0) + 1e-6
    x = (latents - in_mean[None]) / in_std[None]
    y = (positions - out_mean[None]) / out_std[None]
    key_init, key_train = jax.random.split(key)
    params = probe_init(key_init, tuple(latents.shape[1:]), cfg)
    opt = optim.adam(hparams.learning_rate, weight_decay=hparams.weight_decay)
    impl = jax.random.key_impl(key)
    step = functools.partial(_train_step, cfg, opt, impl, x, y)
    keys = jax.random.key_data(jax.random.split(key_train, cfg.steps))
    (params, _), losses = lax.scan(step, (params, opt.init(params)), keys)
    return ProbeModel(params, in_mean, in_std, out_mean, out_std), losses


@functools.partial(jax.jit, static_argnames=("cfg",))
def fit_probe(key, latents, positions, hparams: ProbeHParams, cfg: ProbeConfig):
    """Train the probe on a training split.

    Args:
        key: PRNG key.
        latents: ``[N, H, W, C]`` or ``[N, D]`` training latents.
        positions: ``[N, 2]`` training positions (metres).
        hparams: learning rate and (coupled, torch-Adam) weight decay.
        cfg: static settings.

    Returns:
        ``(model, losses)``: a :class:`ProbeModel` and the training loss ``[steps]``
        (mean squared error in standardised units).
    """
    return _fit_probe(key, latents, positions, hparams, cfg)


@functools.partial(jax.jit, static_argnames=("cfg",))
def fit_probes(keys, latents, positions, hparams: ProbeHParams, cfg: ProbeConfig):
    """Train ``S`` independent probes in one program (:func:`fit_probe` vmapped).

    Args:
        keys: ``[S]`` PRNG keys, one per probe.
        latents: ``[S, N, H, W, C]`` or ``[S, N, D]`` training latents.
        positions: ``[S, N, 2]`` training positions (metres).
        hparams: shared by all probes.
        cfg: static settings.

    Returns:
        ``(models, losses)``: :class:`ProbeModel` leaves with a leading ``[S]`` axis
        and the training losses ``[S, steps]``.
    """

    def fit(key, state_latents, state_positions):
        return _fit_probe(key, state_latents, state_positions, hparams, cfg)

    return jax.vmap(fit)(keys, latents, positions)


@functools.partial(jax.jit, static_argnames=("cfg",))
def predict_positions(model: ProbeModel, latents, cfg: ProbeConfig):
    """Positions ``[N, 2]`` (metres) predicted from raw latents ``[N, ...]``."""
    x = (jnp.asarray(latents, jnp.float32) - model.in_mean[None]) / model.in_std[None]
    return (
        probe_apply(model.params, x, cfg) * model.out_std[None] + model.out_mean[None]
    )


@functools.partial(jax.jit, static_argnames=("cfg",))
def predict_positions_batched(models: ProbeModel, latents, cfg: ProbeConfig):
    """Positions ``[S, N, 2]`` of ``S`` probes (leading axis of ``models``) from raw
    latents ``[S, N, ...]``."""
    return jax.vmap(lambda m, x: predict_positions(m, x, cfg))(models, latents)


def error_heatmap(positions, errors, bounds, n_bins: int = 20):
    """Mean position error per spatial bin ``[n_bins(x), n_bins(y)]`` (NaN = no sample).

    Args:
        positions: ``[N, 2]`` true positions (metres).
        errors: ``[N]`` errors (metres).
        bounds: ``(xmin, xmax, ymin, ymax)``.
        n_bins: bins per axis.
    """
    bounds = tuple(float(b) for b in bounds)
    return ratemaps(positions, jnp.asarray(errors)[:, None], bounds, n_bins)[0]


def score_predictions(predicted, positions, train_mean, radius: float = 0.5):
    """Scores of position predictions on a held-out split.

    Args:
        predicted: ``[N, 2]`` predicted positions (metres).
        positions: ``[N, 2]`` true positions (metres).
        train_mean: ``[2]`` mean training position (the trivial predictor).
        radius: success radius (metres).

    Returns:
        dict: ``errors [N]``, ``mean_error_m``, ``median_error_m``, ``fraction_within``,
        ``baseline_mean_error_m`` (error of always predicting ``train_mean``).
    """
    errors = jnp.linalg.norm(predicted - positions, axis=-1)
    baseline = jnp.linalg.norm(positions - train_mean[None], axis=-1)
    return {
        "errors": errors,
        "mean_error_m": jnp.mean(errors),
        "median_error_m": jnp.median(errors),
        "fraction_within": jnp.mean((errors <= radius).astype(jnp.float32)),
        "baseline_mean_error_m": jnp.mean(baseline),
    }


def _checked_split(train_latents, train_positions, test_latents, test_positions):
    """The four arrays as float32 NumPy, after the shape and finiteness checks of
    :func:`evaluate_probe`."""
    train_latents = np.asarray(train_latents, np.float32)
    test_latents = np.asarray(test_latents, np.float32)
    train_positions = np.asarray(train_positions, np.float32)
    test_positions = np.asarray(test_positions, np.float32)
    for name, lat, pos in (
        ("train", train_latents, train_positions),
        ("test", test_latents, test_positions),
    ):
        require(
            lat.ndim in (2, 4),
            f"{name} latents must be [N, D] or [N, H, W, C], got {lat.shape}",
        )
        require(pos.ndim == 2 and pos.shape[1] == 2, f"{name} positions must be [N, 2]")
        require(
            lat.shape[0] == pos.shape[0] and lat.shape[0] > 0,
            f"{name}: {lat.shape[0]} latents but {pos.shape[0]} positions",
        )
        require(np.all(np.isfinite(lat)), f"{name} latents contain NaN or inf")
        require(np.all(np.isfinite(pos)), f"{name} positions contain NaN or inf")
    require(
        train_latents.shape[1:] == test_latents.shape[1:],
        f"train latents {train_latents.shape[1:]} and test latents "
        f"{test_latents.shape[1:]} differ in shape",
    )
    return train_latents, train_positions, test_latents, test_positions


def _probe_config(config, steps) -> ProbeConfig:
    cfg = config or ProbeConfig()
    if steps is not None:
        cfg = dataclasses.replace(cfg, steps=int(steps))
    require(cfg.steps >= 1, f"probe steps must be >= 1, got {cfg.steps}")
    return cfg


def _scored(predicted, test_positions, out_mean, losses, radius, bounds, n_bins):
    """The result dict of :func:`evaluate_probe` for one probe's test predictions."""
    out = score_predictions(predicted, test_positions, out_mean, radius)
    if bounds is None:
        lo, hi = test_positions.min(0), test_positions.max(0)
        bounds = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
    out["heatmap"] = error_heatmap(test_positions, out["errors"], bounds, n_bins)
    out.update(predicted=predicted, train_loss=losses, bounds=bounds, radius_m=radius)
    return out


def evaluate_probe(
    key,
    train_latents,
    train_positions,
    test_latents,
    test_positions,
    *,
    steps: int | None = None,
    config: ProbeConfig | None = None,
    hparams: ProbeHParams | None = None,
    radius: float = 0.5,
    bounds: tuple[float, float, float, float] | None = None,
    n_bins: int = 20,
) -> dict:
    """Fit the probe on the training split and score it on the held-out split.

    Args:
        key: PRNG key.
        train_latents: ``[N_train, H, W, C]`` or ``[N_train, D]``.
        train_positions: ``[N_train, 2]`` (metres).
        test_latents: ``[N_test, ...]`` (same trailing shape).
        test_positions: ``[N_test, 2]`` (metres).
        steps: overrides ``config.steps``.
        config: static settings (default :class:`ProbeConfig`).
        hparams: default :class:`ProbeHParams`.
        radius: success radius for ``fraction_within`` (metres).
        bounds: arena ``(xmin, xmax, ymin, ymax)`` for the error heatmap (default: the
            test positions' extent).
        n_bins: heatmap bins per axis.

    Returns:
        dict: the :func:`score_predictions` entries, plus ``predicted [N_test, 2]``,
        ``heatmap [n_bins, n_bins]``, ``bounds``, ``radius_m`` and ``train_loss
        [steps]``.

    Raises:
        UserError: for mismatched shapes or non-finite values.
    """
    train_latents, train_positions, test_latents, test_positions = _checked_split(
        train_latents, train_positions, test_latents, test_positions
    )
    cfg = _probe_config(config, steps)
    hparams = hparams or ProbeHParams()
    model, losses = fit_probe(key, train_latents, train_positions, hparams, cfg)
    predicted = predict_positions(model, test_latents, cfg)
    return _scored(
        predicted, test_positions, model.out_mean, losses, radius, bounds, n_bins
    )


def evaluate_probes(
    keys,
    train_latents,
    train_positions,
    test_latents,
    test_positions,
    *,
    steps: int | None = None,
    config: ProbeConfig | None = None,
    hparams: ProbeHParams | None = None,
    radius: float = 0.5,
    bounds: tuple[float, float, float, float] | None = None,
    n_bins: int = 20,
) -> list[dict]:
    """:func:`evaluate_probe` for ``S`` states at once, the probes trained in one
    program (:func:`fit_probes`); the same keys give the same results.

    Args:
        keys: ``[S]`` PRNG keys, one per state.
        train_latents: ``[S, N_train, H, W, C]`` or ``[S, N_train, D]``.
        train_positions: ``[S, N_train, 2]`` (metres).
        test_latents: ``[S, N_test, ...]``.
        test_positions: ``[S, N_test, 2]`` (metres).
        steps, config, hparams, radius, n_bins: as :func:`evaluate_probe`, shared.
        bounds: shared heatmap bounds (default: each state's test extent).

    Returns:
        ``S`` dicts, each as :func:`evaluate_probe` returns.

    Raises:
        UserError: for mismatched shapes or non-finite values.
    """
    n_states = len(train_latents)
    require(
        n_states >= 1
        and len(keys) == len(train_positions) == len(test_latents) == n_states
        and len(test_positions) == n_states,
        "keys, latents and positions must share their leading (state) axis",
    )
    splits = [
        _checked_split(*arrays)
        for arrays in zip(
            train_latents, train_positions, test_latents, test_positions, strict=True
        )
    ]
    require(
        all(
            [a.shape for a in split] == [a.shape for a in splits[0]] for split in splits
        ),
        "every state's latents and positions must have the same shapes",
    )
    train_latents, train_positions, test_latents, test_positions = (
        np.stack(column) for column in zip(*splits, strict=True)
    )
    cfg = _probe_config(config, steps)
    hparams = hparams or ProbeHParams()
    models, losses = fit_probes(keys, train_latents, train_positions, hparams, cfg)
    predicted = predict_positions_batched(models, test_latents, cfg)
    return [
        _scored(
            predicted[s],
            test_positions[s],
            models.out_mean[s],
            losses[s],
            radius,
            bounds,
            n_bins,
        )
        for s in range(n_states)
    ]


def train_test_split(key, n: int, test_fraction: float = 0.2, block: int = 1):
    """Random split of ``n`` samples into train/test index arrays, by blocks.

    Consecutive frames of a trajectory are nearly identical, so splitting single frames
    leaks the test set into training; ``block > 1`` assigns whole runs of ``block``
    consecutive samples to one side.

    Returns:
        ``(train_idx, test_idx)``: NumPy int arrays, sorted.
    """
    require(
        0.0 < test_fraction < 1.0,
        f"test_fraction must be in (0, 1), got {test_fraction}",
    )
    require(block >= 1, f"block must be >= 1, got {block}")
    n_blocks = -(-n // block)
    n_test = max(1, int(round(test_fraction * n_blocks)))
    require(
        n_test < n_blocks, f"too few samples ({n}) for a split in blocks of {block}"
    )
    order = np.asarray(jax.random.permutation(key, n_blocks))
    is_test = np.zeros(n_blocks, bool)
    is_test[order[:n_test]] = True
    sample_test = np.repeat(is_test, block)[:n]
    return np.flatnonzero(~sample_test), np.flatnonzero(sample_test)
