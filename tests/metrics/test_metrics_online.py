"""Scoring of online landmark trials (Fig. 6d-f): the memory-bank identifier picks the
nearest bank row's landmark, and a rollout is scored against the landmark truly
nearest to each query position (success, identification, the second-closest failure
mode), checked on hand-made rollouts."""

import math

import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.metrics import landmarks as lm
from mpjax.sim.online import Rollout

MARKS = np.asarray([[2.0, 1.0], [5.0, 1.0], [8.0, 1.0], [11.0, 1.0]])


def _rollout(query, predicted, final):
    """N trials whose query walk ends at ``query [N, 2]`` and path at ``final``."""
    query, final = np.asarray(query, float), np.asarray(final, float)
    n = len(query)
    path = np.stack([query, query, final], axis=1)  # [N, 3, 2]
    start = np.concatenate([query, np.zeros((n, 1))], axis=1)
    latents = np.zeros((n, 3, 2))
    return Rollout(start, query, latents, np.asarray(predicted), path, 2)


def test_identifier_is_the_nearest_bank_rows_landmark():
    rng = np.random.default_rng(0)
    xy = rng.uniform([0, 0], [13, 2], (400, 2))
    bank = lm.build_memory_bank(xy, xy, MARKS, 1.0)  # latent = position
    identify = lm.landmark_identifier(bank, len(MARKS))
    queries = MARKS + rng.normal(scale=0.2, size=MARKS.shape)
    np.testing.assert_array_equal(identify(queries), np.arange(4))
    cosine = lm.landmark_identifier(bank, len(MARKS), metric="cosine")
    assert cosine(queries).shape == (4,)
    with pytest.raises(UserError, match="bank embeddings of size 2"):
        identify(np.zeros((4, 3)))
    empty = lm.MemoryBank(np.zeros((3, 2)), np.full((3,), -1, np.int32))
    with pytest.raises(UserError, match="memory bank holds no latent"):
        lm.landmark_identifier(empty, 4)
    with pytest.raises(UserError, match="bank labels reach 3"):
        lm.landmark_identifier(bank, 3)
    with pytest.raises(UserError, match="metric"):
        lm.landmark_identifier(bank, 4, metric="manhattan")


def test_scores_against_the_true_nearest_landmark():
    query = [[2.2, 1.0], [6.0, 1.0], [7.0, 1.0], [10.0, 1.0]]
    # trial 0 right and reached; 1 wrong (second-closest) and reached there;
    # 2 right but stopped short; 3 wrong (not second-closest) and reached
    predicted = [0, 2, 2, 0]
    final = [[2.1, 1.0], [8.2, 1.0], [6.0, 1.0], [2.0, 1.3]]
    r = lm.score_trials(_rollout(query, predicted, final), MARKS, goal_radius=0.5)
    np.testing.assert_array_equal(r.true, [0, 1, 2, 3])
    np.testing.assert_array_equal(r.second, [1, 2, 1, 2])
    np.testing.assert_array_equal(r.identified, [True, False, True, False])
    np.testing.assert_array_equal(r.reached_predicted, [True, True, False, True])
    np.testing.assert_array_equal(r.success, [True, False, False, False])
    np.testing.assert_allclose(r.distance_true, [0.1, 3.2, 2.0, math.hypot(9, 0.3)])
    np.testing.assert_allclose(r.final_position, final)
    assert r.query_frames == 2 and r.goal_radius == 0.5
    s = lm.summarize_trials(r)
    assert (s["trials"], s["successes"], s["failures"]) == (4, 1, 3)
    assert s["identification_accuracy"] == 0.5 and s["navigation_rate"] == 0.75
    assert s["failures_misidentified"] == 2 and s["failures_second_closest"] == 1
    assert s["second_closest_share"] == pytest.approx(1 / 3)
    with pytest.raises(UserError, match="goal_radius"):
        lm.score_trials(_rollout(query, predicted, final), MARKS, goal_radius=0.0)


def test_no_failures_have_no_second_closest_share():
    r = lm.score_trials(_rollout(MARKS, np.arange(4), MARKS), MARKS, 0.5)
    s = lm.summarize_trials(r)
    assert s["success_rate"] == 1.0 and s["failures"] == 0
    assert math.isnan(s["second_closest_share"])
