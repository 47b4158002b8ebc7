"""A trained PC run deployed on the simulated robot (paper Methods, "Downstream tasks":
online landmark identification; trials in :mod:`mpjax.sim.online`, scored by
:mod:`mpjax.metrics.landmarks`).

* :func:`embedder`: the run's eval-mode outputs after each frame of a window,
  flattened ``h w C``; the last one is the latent of the last-step protocol exactly as
  :func:`mpjax.pc.latents.collect` computes it (BatchNorm running statistics, the
  run's pixel units);
* :func:`memory_bank`: the run's training latents near the landmarks as the memory
  bank (``RUN_DIR/latents.npz``, written by an evaluation with ``save_latents``);
* :func:`online_model`: both, as a :class:`mpjax.sim.online.OnlineModel`.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require
from mpjax.io import load_npz
from mpjax.metrics import landmarks as lm
from mpjax.pc import model as model_lib
from mpjax.pc import train as train_lib
from mpjax.sim.online import OnlineModel


def embedder(run_dir):
    """``(embed, model_cfg)`` of a PC run.

    ``embed(window) -> float32 [N, T, D]`` takes NumPy ``frames uint8 [N, T, H, W,
    3]`` and ``velocity [N, T, 3]`` (used iff the model has the velocity input); latent
    ``i`` is S's output after frame ``i`` (0-based), which has seen frames ``0..i``
    and is paired with frame ``i``'s position.
    """
    tcfg, state, _ = train_lib.load_run(run_dir)
    cfg = tcfg.model
    params = jax.tree.map(jnp.asarray, state.params)
    model_state = jax.tree.map(jnp.asarray, state.model_state)

    @jax.jit
    def latents(params, model_state, frames, velocity):
        x = model_lib.input_frames(frames, cfg)  # [N, T, H, W, 3]
        h = model_lib.encode_sequence(
            params, model_state, x, cfg, velocity if cfg.velocity_input else None
        )  # [N, T, h, w, C]
        return h.reshape(h.shape[0], h.shape[1], -1)

    def embed(window):
        frames = np.asarray(window["frames"])
        size = cfg.image_size
        require(
            frames.ndim == 5 and frames.shape[2:] == (size, size, 3),
            f"query frames {frames.shape[2:]} do not match the PC run's image size "
            f"{cfg.image_size} ({run_dir})",
        )
        velocity = np.asarray(window["velocity"], np.float32)
        return np.asarray(latents(params, model_state, frames, velocity))

    return embed, cfg


def memory_bank(run_dir, landmark_xy, radius: float):
    """The run's memory bank: training latents within ``radius`` m of a landmark.

    Only the labelled rows are kept (host-side), so the bank that goes to the device
    is the landmark latents, not every training latent.

    Args:
        run_dir: a PC run evaluated with ``save_latents`` (``latents.npz``).
        landmark_xy: ``[L, 2]`` landmark positions (m).
        radius: metres.
    """
    path = Path(run_dir) / "latents.npz"
    require(
        path.is_file(),
        f"{path} not found: evaluate the run with EvalConfig(save_latents=True) "
        "(as experiments/fig6_eden.py does)",
    )
    z = load_npz(path)
    labels = np.asarray(
        lm.landmark_labels(z["train_position"], np.asarray(landmark_xy), radius)
    )
    keep = labels >= 0
    return lm.build_memory_bank(
        z["train_latent"][keep],
        z["train_position"][keep],
        np.asarray(landmark_xy),
        radius,
    )


def online_model(name: str, run_dir, landmark_xy, radius: float):
    """A PC run as a :class:`mpjax.sim.online.OnlineModel` (embedder + memory-bank
    identifier, :func:`mpjax.metrics.landmarks.landmark_identifier`)."""
    embed, _ = embedder(run_dir)
    bank = memory_bank(run_dir, landmark_xy, radius)
    return OnlineModel(name, embed, lm.landmark_identifier(bank, len(landmark_xy)))
