"""The absolute-position probe of a PC evaluation (paper Methods, "Downstream tasks";
:mod:`mpjax.metrics.probe`): fitted on training-robot latents, scored on held-out ones,
one state at a time or several states' probes in one program. ``cfg`` is the
evaluation's :class:`mpjax.pc.evaluate.EvalConfig` (``probe_steps``,
``probe_channels``, ``probe_hidden``, ``seed``)."""

from __future__ import annotations

import jax
import numpy as np

from mpjax.metrics import probe as probe_lib


def position_probe(
    train_latent, train_pos, test_latent, test_pos, latent_shape, cfg
) -> dict:
    """The paper's absolute-position probe (``mpjax.metrics.probe``) fitted on
    ``train_latent [n, D]`` / ``train_pos [n, 2]`` and scored on the test pair;
    ``latent_shape`` is ``(h, w, C)`` with ``D = h w C``. Errors in metres."""
    h, w, c = latent_shape
    result = probe_lib.evaluate_probe(
        jax.random.key(cfg.seed),
        train_latent.reshape(-1, h, w, c),
        train_pos.astype(np.float32),
        test_latent.reshape(-1, h, w, c),
        test_pos.astype(np.float32),
        steps=cfg.probe_steps,
        config=_probe_config(cfg),
    )
    return _probe_summary(result, test_pos)


def position_probes(
    train_latents, train_pos, test_latents, test_pos, latent_shape, cfg
):
    """:func:`position_probe` for ``S`` states, the probes trained in one program
    (``mpjax.metrics.probe.evaluate_probes``, each with the key of ``cfg.seed``).

    Args:
        train_latents: ``[S, n, D]``; train_pos: ``[S, n, 2]``.
        test_latents: ``[S, m, D]``; test_pos: ``[S, m, 2]``.
        latent_shape: ``(h, w, C)`` with ``D = h w C``.
        cfg: evaluation settings.

    Returns:
        ``S`` dicts, each as :func:`position_probe` returns.
    """
    h, w, c = latent_shape
    n_states = len(train_latents)
    results = probe_lib.evaluate_probes(
        _repeated_key(cfg.seed, n_states),
        np.stack(train_latents).reshape(n_states, -1, h, w, c),
        np.stack(train_pos).astype(np.float32),
        np.stack(test_latents).reshape(n_states, -1, h, w, c),
        np.stack(test_pos).astype(np.float32),
        steps=cfg.probe_steps,
        config=_probe_config(cfg),
    )
    return [
        _probe_summary(result, pos)
        for result, pos in zip(results, test_pos, strict=True)
    ]


def _repeated_key(seed: int, n: int):
    """``[n]`` copies of ``jax.random.key(seed)`` (wrapped from its raw data: stacked
    typed keys count as consumed for the key-reuse checker)."""
    key = jax.random.key(seed)
    data = np.asarray(jax.random.key_data(key))
    return jax.random.wrap_key_data(
        np.repeat(data[None], n, axis=0), impl=jax.random.key_impl(key)
    )


def _probe_config(cfg) -> probe_lib.ProbeConfig:
    return probe_lib.ProbeConfig(
        conv_channels=cfg.probe_channels, hidden=cfg.probe_hidden
    )


def _probe_summary(result: dict, test_pos) -> dict:
    """A probe result as host values: arrays as NumPy, scalars as floats."""
    out = {"kind": "conv-pool + 2 linear (mpjax.metrics.probe)"}
    for k, v in dict(result).items():
        out[k] = np.asarray(v) if np.ndim(v) else float(v)
    if "errors" not in out and "predicted" in out:
        out["errors"] = np.linalg.norm(out["predicted"] - test_pos, axis=-1)
    if "mean_error_m" not in out and "errors" in out:
        out["mean_error_m"] = float(np.mean(out["errors"]))
    return out
