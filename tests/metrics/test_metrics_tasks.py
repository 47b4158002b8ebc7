"""Landmark identification vs NumPy references."""

import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.metrics import landmarks


def test_landmark_identification_matches_bruteforce():
    rng = np.random.default_rng(1)
    L, D = 4, 16
    marks = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]])
    prototypes = rng.normal(size=(L, D))
    pos = rng.uniform(-0.2, 2.2, size=(400, 2))
    near = np.argmin(((pos[:, None] - marks[None]) ** 2).sum(-1), 1)
    latents = prototypes[near] + 0.5 * rng.normal(size=(400, D))
    bank = landmarks.build_memory_bank(latents[:300], pos[:300], marks, radius=0.6)
    labels = np.asarray(bank.labels)
    d = np.sqrt(((pos[:300, None] - marks[None]) ** 2).sum(-1))
    np.testing.assert_array_equal(labels, np.where(d.min(1) <= 0.6, d.argmin(1), -1))
    queries = latents[300:]
    for metric in ("l2", "cosine"):
        out = landmarks.landmark_identification(
            bank, queries, pos[300:], marks, metric=metric
        )
        emb = latents[:300][labels >= 0]
        if metric == "l2":
            dist = ((queries[:, None] - emb[None]) ** 2).sum(-1)
        else:
            qn = queries / np.linalg.norm(queries, axis=1, keepdims=True)
            en = emb / np.linalg.norm(emb, axis=1, keepdims=True)
            dist = -qn @ en.T
        ref_pred = labels[labels >= 0][dist.argmin(1)]
        np.testing.assert_array_equal(np.asarray(out["predicted"]), ref_pred)
        ref_conf = np.zeros((L, L), int)
        np.add.at(ref_conf, (near[300:], ref_pred), 1)
        np.testing.assert_array_equal(np.asarray(out["confusion"]), ref_conf)
        rate = float(out["success_rate"])
        assert rate == pytest.approx((ref_pred == near[300:]).mean())
        assert rate > 0.9  # separable prototypes
    # cosine ignores the scale of the query latents, L2 does not
    scaled = landmarks.landmark_identification(
        bank, 5 * queries, pos[300:], marks, "cosine"
    )
    np.testing.assert_array_equal(np.asarray(scaled["predicted"]), ref_pred)
    with pytest.raises(UserError, match="metric"):
        landmarks.landmark_identification(bank, queries, pos[300:], marks, "l1")


def test_identification_report_ignores_unlabelled_queries():
    rep = landmarks.identification_report(
        jnp.array([0, 1, 1, -1, 2]), jnp.array([0, 1, 2, 2, -1]), 3
    )
    assert float(rep["success_rate"]) == pytest.approx(2 / 4)
    np.testing.assert_array_equal(
        np.asarray(rep["confusion"]), [[1, 0, 0], [0, 1, 0], [0, 1, 0]]
    )
    np.testing.assert_allclose(np.asarray(rep["recall"]), [1.0, 1.0, 0.0])
