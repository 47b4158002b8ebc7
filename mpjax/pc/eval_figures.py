"""Figures of a PC evaluation: ``neighborhood.png`` (H(k), LCMC(k) under both scoring
protocols), ``predictions.png`` (predicted frames beside the truth), ``probe.png``
(probe error over the environment) and ``latent_pca.png`` (first two principal
components coloured by position)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from mpjax.io import atomic_write_figure


def _subplots(rows, cols, figsize, **kw):
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(rows, cols, **kw)


def write_figures(folder: Path, summary: dict, last: dict, pooled: dict, probe: dict):
    """The four figures in ``folder``; ``last`` / ``pooled`` are the collected
    last-step and all-steps latents (:func:`mpjax.pc.latents.collect`)."""
    folder = Path(folder)
    fig, axes = _subplots(1, 2, (9, 3.4))
    for scores, label in ((summary, "last step"), (summary["all_steps"], "all steps")):
        if scores.get("H"):
            axes[0].plot(scores["ks"], scores["H"], marker="o", label=label)
            axes[1].plot(scores["ks"], scores["LCMC"], marker="o", label=label)
    axes[0].set(xlabel="k", ylabel="H(k)", title="trustworthiness/continuity")
    axes[1].set(xlabel="k", ylabel="LCMC(k)", title="local continuity")
    axes[0].legend(fontsize=8)
    atomic_write_figure(folder / "neighborhood.png", fig)

    predicted, truth = pooled["sample"]
    steps = predicted.shape[0]
    fig, axes = _subplots(2, steps, (1.3 * steps, 2.8), squeeze=False)
    for t in range(steps):
        axes[0, t].imshow(np.clip(truth[t], 0, 1))
        axes[1, t].imshow(np.clip(predicted[t], 0, 1))
        axes[0, t].set_title(f"t={t + 2}", fontsize=7)
        for a in axes[:, t]:
            a.axis("off")
    axes[0, 0].text(-0.2, 0.5, "true", transform=axes[0, 0].transAxes, ha="right")
    axes[1, 0].text(-0.2, 0.5, "pred", transform=axes[1, 0].transAxes, ha="right")
    atomic_write_figure(folder / "predictions.png", fig)

    pos = last["position"]
    fig, ax = _subplots(1, 1, (4.2, 3.6))
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=probe["errors"], s=4, cmap="magma")
    fig.colorbar(sc, ax=ax, label="probe error (m)")
    ax.set(
        xlabel="x (m)", ylabel="y (m)", title="absolute-position probe", aspect="equal"
    )
    atomic_write_figure(folder / "probe.png", fig)

    lat = last["latent"][: min(len(pos), 5000)].astype(np.float64)
    lat = lat - lat.mean(0)
    _, _, vt = np.linalg.svd(lat, full_matrices=False)
    pcs = lat @ vt[:2].T
    fig, axes = _subplots(1, 2, (8, 3.6))
    for i, a in enumerate(axes):
        sc = a.scatter(pcs[:, 0], pcs[:, 1], c=pos[: len(pcs), i], s=3, cmap="viridis")
        fig.colorbar(sc, ax=a, label=f"{'xy'[i]} (m)")
        a.set(xlabel="PC 1", ylabel="PC 2", title=f"latent PCA coloured by {'xy'[i]}")
    atomic_write_figure(folder / "latent_pca.png", fig)
