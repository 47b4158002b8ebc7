"""Cognitive-map metrics as jittable kernels.

Paper, Methods "Metrics" and "Downstream tasks":

- :mod:`~mpjax.metrics.neighborhood`: trustworthiness T(k), continuity C(k), their
  harmonic mean H(k) and LCMC(k), all k from one rank computation.
"""

from mpjax.metrics.neighborhood import (
    continuity,
    lcmc,
    neighborhood_scores,
    trustworthiness,
)

__all__ = ["continuity", "lcmc", "neighborhood_scores", "trustworthiness"]
