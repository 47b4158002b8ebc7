"""Cognitive-map metrics as jittable kernels.

Paper, Methods "Metrics" and "Downstream tasks":

- :mod:`~mpjax.metrics.neighborhood`: trustworthiness T(k), continuity C(k), their
  harmonic mean H(k) and LCMC(k), all k from one rank computation.
- :mod:`~mpjax.metrics.gridness`: rate maps, spatial autocorrelograms, hexagonal and
  square grid scores (the per-map function is ``mpjax.metrics.gridness.gridness``; the
  package attribute ``gridness`` is the module).
- :mod:`~mpjax.metrics.probe`: absolute-position probe (conv-pool + two linear layers),
  held-out error, fraction within a radius, error heatmap.
- :mod:`~mpjax.metrics.landmarks`: memory-bank landmark identification, offline and
  as the scoring of online trials (rollouts from :mod:`mpjax.sim.online`).
"""

from mpjax.metrics.gridness import (
    GridScoreConfig,
    autocorrelogram,
    grid_scores,
    ratemaps,
)
from mpjax.metrics.neighborhood import (
    continuity,
    lcmc,
    neighborhood_scores,
    trustworthiness,
)

__all__ = [
    "GridScoreConfig",
    "autocorrelogram",
    "continuity",
    "grid_scores",
    "lcmc",
    "neighborhood_scores",
    "ratemaps",
    "trustworthiness",
]
