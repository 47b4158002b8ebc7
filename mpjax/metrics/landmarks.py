"""Landmark identification from a memory bank of latent states.

Paper, Methods "Downstream tasks": the latent states ``h_t`` recorded at predefined
landmarks along the training trajectories form a memory bank of reference embeddings; a
query latent is assigned the landmark of its nearest bank embedding (L2 or cosine), and
the robot navigates to that landmark. The ground truth of a query is the landmark
nearest to the robot's true position. Fixed shapes: the bank keeps every recorded
latent with a label, ``-1`` marking rows that belong to no landmark (masked out of the
search).

Online trials (Fig. 6d-f): :func:`landmark_identifier` is the memory-bank search a
deployed model uses to pick its navigation target, and :func:`score_trials` scores a
closed-loop rollout (:class:`mpjax.sim.online.Rollout`: start, query position,
predicted landmark, path) against the landmark truly nearest to the query position.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require

METRICS = ("l2", "cosine")


class MemoryBank(NamedTuple):
    """Reference embeddings ``[M, D]``; landmark labels ``int32 [M]`` (-1 = none)."""

    embeddings: jax.Array
    labels: jax.Array


def nearest_landmark(positions, landmark_positions):
    """Index ``int32 [N]`` of the landmark nearest to each position.

    Args:
        positions: ``[N, 2]`` (metres).
        landmark_positions: ``[L, 2]`` (metres).
    """
    d2 = jnp.sum((positions[:, None, :] - landmark_positions[None, :, :]) ** 2, -1)
    return jnp.argmin(d2, axis=1).astype(jnp.int32)


def landmark_labels(positions, landmark_positions, radius: float):
    """Label ``int32 [N]`` of each position: its nearest landmark if within ``radius``
    metres, else -1."""
    d2 = jnp.sum((positions[:, None, :] - landmark_positions[None, :, :]) ** 2, -1)
    nearest = jnp.argmin(d2, axis=1).astype(jnp.int32)
    close = jnp.min(d2, axis=1) <= radius**2
    return jnp.where(close, nearest, -1)


def build_memory_bank(latents, positions, landmark_positions, radius: float):
    """Memory bank of the latents recorded within ``radius`` of a landmark.

    Args:
        latents: ``[N, ...]`` training latents (flattened to ``[N, D]``).
        positions: ``[N, 2]`` their positions (metres).
        landmark_positions: ``[L, 2]``.
        radius: metres.
    """
    require(
        np.ndim(positions) == 2 and np.shape(positions)[1] == 2,
        f"positions must be [N, 2], got shape {np.shape(positions)}",
    )
    require(
        np.shape(latents)[0] == np.shape(positions)[0],
        f"{np.shape(latents)[0]} latents but {np.shape(positions)[0]} positions",
    )
    require(
        np.ndim(landmark_positions) == 2 and np.shape(landmark_positions)[1] == 2,
        f"landmark positions must be [L, 2], got {np.shape(landmark_positions)}",
    )
    latents = jnp.asarray(latents)
    embeddings = latents.reshape(latents.shape[0], -1)
    labels = landmark_labels(
        jnp.asarray(positions), jnp.asarray(landmark_positions), radius
    )
    return MemoryBank(embeddings, labels)


@functools.partial(jax.jit, static_argnames=("metric",))
def identify(bank: MemoryBank, queries, metric: str = "l2"):
    """Landmark of the nearest bank embedding for each query.

    Args:
        bank: :class:`MemoryBank` ``([M, D], [M])``.
        queries: ``[Q, ...]`` query latents (flattened to ``[Q, D]``).
        metric: ``"l2"`` (Euclidean) or ``"cosine"`` (static).

    Returns:
        ``(labels int32 [Q], bank_index int32 [Q])``: the predicted landmark and the
        matched bank row. ``labels`` is -1 if the bank holds no labelled row.
    """
    dtype = jnp.result_type(float)
    emb = jnp.asarray(bank.embeddings, dtype)
    q = jnp.asarray(queries, dtype).reshape(queries.shape[0], -1)
    if metric == "cosine":
        emb = emb / jnp.maximum(jnp.linalg.norm(emb, axis=1, keepdims=True), 1e-12)
        q = q / jnp.maximum(jnp.linalg.norm(q, axis=1, keepdims=True), 1e-12)
        score = -(q @ emb.T)  # [Q, M], smaller = nearer
    else:  # ||q||^2 is the same for every bank row
        score = jnp.sum(emb * emb, axis=1)[None, :] - 2.0 * (q @ emb.T)
    score = jnp.where(bank.labels[None, :] >= 0, score, jnp.inf)
    index = jnp.argmin(score, axis=1).astype(jnp.int32)
    labels = jnp.where(jnp.any(bank.labels >= 0), bank.labels[index], -1)
    return labels.astype(jnp.int32), index


def identification_report(predicted, true, n_landmarks: int):
    """Success rate and confusion matrix.

    Args:
        predicted: ``int32 [Q]`` predicted landmarks (-1 = none).
        true: ``int32 [Q]`` true landmarks; queries with -1 are ignored.
        n_landmarks: ``L``.

    Returns:
        dict: ``success_rate`` (fraction of scored queries identified correctly),
        ``confusion [L, L]`` (rows = true, columns = predicted; a -1 prediction counts
        as an error and appears in no column), ``recall [L]`` (NaN for a landmark that
        no query has) and ``n_queries``.
    """
    predicted = jnp.asarray(predicted, jnp.int32)
    true = jnp.asarray(true, jnp.int32)
    scored = true >= 0
    hit = scored & (predicted == true)
    n = jnp.sum(scored)
    in_range = scored & (predicted >= 0)
    flat = jnp.where(in_range, true * n_landmarks + predicted, 0)
    confusion = jax.ops.segment_sum(
        in_range.astype(jnp.int32), flat, num_segments=n_landmarks * n_landmarks
    ).reshape(n_landmarks, n_landmarks)
    per_true = jax.ops.segment_sum(
        scored.astype(jnp.int32), jnp.where(scored, true, 0), num_segments=n_landmarks
    )
    diag = jnp.diagonal(confusion)
    recall = jnp.where(per_true > 0, diag / jnp.maximum(per_true, 1), jnp.nan)
    rate = jnp.sum(hit) / jnp.maximum(n, 1)
    return {
        "success_rate": rate,
        "confusion": confusion,
        "recall": recall,
        "n_queries": n,
    }


def landmark_identification(
    bank: MemoryBank,
    queries,
    query_positions,
    landmark_positions,
    metric: str = "l2",
):
    """Identify each query's landmark and score against the nearest true landmark.

    Args:
        bank: :class:`MemoryBank`.
        queries: ``[Q, ...]`` query latents.
        query_positions: ``[Q, 2]`` true positions of the queries (metres).
        landmark_positions: ``[L, 2]``.
        metric: ``"l2"`` or ``"cosine"``.

    Returns:
        :func:`identification_report` dict plus ``predicted [Q]`` and ``true [Q]``.
    """
    require(metric in METRICS, f"metric must be one of {METRICS}, got {metric!r}")
    q_shape, b_shape = np.shape(queries), np.shape(bank.embeddings)
    require(
        int(np.prod(q_shape[1:])) == b_shape[1],
        f"query latents {q_shape[1:]} do not match bank embeddings of size "
        f"{b_shape[1]}",
    )
    predicted, _ = identify(bank, jnp.asarray(queries), metric)
    true = nearest_landmark(
        jnp.asarray(query_positions), jnp.asarray(landmark_positions)
    )
    out = identification_report(predicted, true, int(np.shape(landmark_positions)[0]))
    out.update(predicted=predicted, true=true)
    return out


# ----------------------------------------------------------------------- online trials


def landmark_identifier(
    bank: MemoryBank, n_landmarks: int, metric: str = "l2"
) -> Callable:
    """``identify(query latents [N, D]) -> int [N]``: the landmark of each query's
    nearest bank embedding (host function; the navigation target of an online trial).

    Args:
        bank: :class:`MemoryBank` with at least one labelled row, labels ``< L``.
        n_landmarks: ``L``.
        metric: ``"l2"`` or ``"cosine"``.
    """
    require(metric in METRICS, f"metric must be one of {METRICS}, got {metric!r}")
    labels = np.asarray(bank.labels)
    require(
        bool((labels >= 0).any()),
        "the memory bank holds no latent near any landmark (raise the bank radius)",
    )
    require(
        int(labels.max()) < n_landmarks,
        f"bank labels reach {int(labels.max())}, but there are {n_landmarks} landmarks",
    )
    size = int(np.shape(bank.embeddings)[1])

    def identify_queries(latents):
        latents = np.asarray(latents)
        require(
            latents.ndim == 2 and latents.shape[1] == size,
            f"query latents of shape {latents.shape} but bank embeddings of size "
            f"{size}",
        )
        predicted, _ = identify(bank, jnp.asarray(latents), metric)
        return np.asarray(predicted, np.int64)

    return identify_queries


class TrialRecord(NamedTuple):
    """Scored outcome of N online trials of one model (NumPy).

    Attributes:
        start: ``[N, 3]`` start pose (x m, y m, yaw rad).
        query_position: ``[N, 2]`` position of the query latent's frame (m).
        true: ``int [N]`` index of the landmark nearest to ``query_position``.
        second: ``int [N]`` the second-nearest landmark.
        predicted: ``int [N]`` the identified landmark.
        path: ``[N, P, 2]`` positions of every frame, query walk then navigation (m).
        query_frames: ``P_q``: the first ``P_q`` path points are the query walk.
        final_position: ``[N, 2]`` (m).
        distance_true: ``[N]`` final distance to the true nearest landmark (m).
        distance_predicted: ``[N]`` final distance to the predicted landmark (m).
        identified: bool ``[N]``: predicted == true.
        reached_predicted: bool ``[N]``: ``distance_predicted <= goal_radius``.
        success: bool ``[N]``: ``distance_true <= goal_radius``.
        goal_radius: the success radius (m).
    """

    start: np.ndarray
    query_position: np.ndarray
    true: np.ndarray
    second: np.ndarray
    predicted: np.ndarray
    path: np.ndarray
    query_frames: int
    final_position: np.ndarray
    distance_true: np.ndarray
    distance_predicted: np.ndarray
    identified: np.ndarray
    reached_predicted: np.ndarray
    success: np.ndarray
    goal_radius: float


def score_trials(rollout, landmark_positions, goal_radius: float) -> TrialRecord:
    """Score a rollout against the landmark truly nearest to each query position.

    Args:
        rollout: :class:`mpjax.sim.online.Rollout` (``start [N, 3]``,
            ``query_position [N, 2]``, ``predicted int [N]``, ``path [N, P, 2]``,
            ``query_frames``).
        landmark_positions: ``[L, 2]`` true landmark positions (m), ``L >= 2``.
        goal_radius: success if the path ends within this of the true nearest
            landmark (m).
    """
    require(
        goal_radius > 0 and math.isfinite(goal_radius),
        f"goal_radius must be > 0, got {goal_radius}",
    )
    marks = np.asarray(landmark_positions, np.float64)
    require(
        marks.ndim == 2 and marks.shape[0] >= 2 and marks.shape[1] == 2,
        f"landmark positions must be [L >= 2, 2], got {marks.shape}",
    )
    query = np.asarray(rollout.query_position, np.float64)
    d = np.linalg.norm(query[:, None, :] - marks[None, :, :], axis=-1)
    order = np.argsort(d, axis=1, kind="stable")
    true, second = order[:, 0], order[:, 1]
    predicted = np.asarray(rollout.predicted, np.int64)
    path = np.asarray(rollout.path, np.float64)
    final = path[:, -1]
    rows = np.arange(final.shape[0])
    dist = np.linalg.norm(final[:, None, :] - marks[None, :, :], axis=-1)
    return TrialRecord(
        start=np.asarray(rollout.start, np.float64),
        query_position=query,
        true=true,
        second=second,
        predicted=predicted,
        path=path,
        query_frames=int(rollout.query_frames),
        final_position=final,
        distance_true=dist[rows, true],
        distance_predicted=dist[rows, predicted],
        identified=predicted == true,
        reached_predicted=dist[rows, predicted] <= goal_radius,
        success=dist[rows, true] <= goal_radius,
        goal_radius=float(goal_radius),
    )


def summarize_trials(record: TrialRecord) -> dict:
    """Scores of one model's trials.

    Returns:
        dict: ``trials``, ``successes``, ``success_rate`` (identified and reached the
        true nearest landmark), ``identification_accuracy``, ``navigation_rate``
        (reached the predicted landmark, whatever it was), ``failures``,
        ``failures_second_closest`` (failures whose prediction was the second-closest
        landmark: the paper's failure mode) and its share ``second_closest_share``
        (NaN without failures), ``failures_misidentified``.
    """
    n = int(record.success.size)
    success = np.asarray(record.success, bool)
    fail = ~success
    second = fail & (record.predicted == record.second)
    n_fail = int(fail.sum())
    return {
        "trials": n,
        "successes": int(success.sum()),
        "success_rate": float(success.mean()),
        "identification_accuracy": float(np.mean(record.identified)),
        "navigation_rate": float(np.mean(record.reached_predicted)),
        "failures": n_fail,
        "failures_misidentified": int((fail & ~record.identified).sum()),
        "failures_second_closest": int(second.sum()),
        "second_closest_share": float(second.sum() / n_fail) if n_fail else math.nan,
    }
