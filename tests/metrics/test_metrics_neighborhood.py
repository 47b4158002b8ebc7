"""T(k), C(k), H(k), LCMC(k): parity with sklearn and a float64 co-ranking reference."""

import jax
import numpy as np
import pytest
from sklearn.manifold import trustworthiness as sk_trustworthiness

from mpjax.errors import UserError
from mpjax.metrics import neighborhood as nb


def stable_ranks(A):
    """float64 ranks ``[n, n]`` (1 = nearest, self = n), ties in index order."""
    A = np.asarray(A, np.float64)
    n = len(A)
    D = ((A[:, None, :] - A[None, :, :]) ** 2).sum(-1)
    np.fill_diagonal(D, np.inf)
    order = np.argsort(D, axis=1, kind="stable")
    R = np.empty_like(order)
    R[np.arange(n)[:, None], order] = np.arange(1, n + 1)
    return R


def coranking_scores(X, Z, ks):
    """Reference T, C, H, LCMC from the co-ranking matrix Q[r_X - 1, r_Z - 1]."""
    n = len(X)
    RX, RZ = stable_ranks(X), stable_ranks(Z)
    off = ~np.eye(n, dtype=bool)
    Q = np.zeros((n - 1, n - 1), np.int64)
    np.add.at(Q, (RX[off] - 1, RZ[off] - 1), 1)
    rank = np.arange(1, n)
    out = {"T": [], "C": [], "H": [], "LCMC": []}
    for k in ks:
        c = 2.0 / (n * k * (2.0 * n - 3.0 * k - 1.0))
        far_x = np.clip(rank - k, 0, None)[:, None]  # rows: r_X
        far_z = np.clip(rank - k, 0, None)[None, :]  # cols: r_Z
        t = 1.0 - c * np.sum(Q[:, :k] * far_x)
        c_ = 1.0 - c * np.sum(Q[:k, :] * far_z)
        out["T"].append(t)
        out["C"].append(c_)
        out["H"].append(2 * t * c_ / (t + c_))
        out["LCMC"].append(Q[:k, :k].sum() / (n * k) - k / (n - 1))
    return {key: np.array(v) for key, v in out.items()}


def datasets():
    """Two data sets of one shape (one compile): X [150, 2], Z [150, 16]."""
    rng = np.random.default_rng(0)
    n = 150
    pos = rng.uniform(0, 2, size=(n, 2))
    noisy = np.concatenate([pos, 0.3 * rng.normal(size=(n, 14))], 1)
    angle = 3 * np.pi * pos[:, :1]
    roll = np.concatenate(
        [angle * np.cos(angle), pos[:, 1:], angle * np.sin(angle)]
        + [0.05 * rng.normal(size=(n, 13))],
        1,
    )
    return pos, (noisy, roll)


KS = (1, 3, 5, 10, 25, 74)


@pytest.mark.parametrize("method", ["count", "sort"])
def test_matches_sklearn_and_coranking(method):
    X, latents = datasets()
    for Z in latents:
        with jax.enable_x64(True):
            got = nb.neighborhood_scores(X, Z, KS, block_size=37, method=method)
            got = {k: np.asarray(v) for k, v in got.items()}
        ref = coranking_scores(X, Z, KS)
        for i, k in enumerate(KS):
            sk_t = sk_trustworthiness(X, Z, n_neighbors=k)
            sk_c = sk_trustworthiness(Z, X, n_neighbors=k)
            assert got["T"][i] == pytest.approx(sk_t, abs=1e-12)
            assert got["C"][i] == pytest.approx(sk_c, abs=1e-12)
        for key in ("T", "C", "H", "LCMC"):
            np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=1e-12)


def duplicated():
    """Positions with grid (symmetric) ties and exact duplicates; X [120, 2]."""
    rng = np.random.default_rng(1)
    base = rng.integers(0, 6, size=(60, 2)).astype(np.float64)
    X = np.concatenate([base, base[:40], base[:20]])
    Z = np.concatenate([X, rng.normal(size=(len(X), 10))], 1)  # tie-free, [120, 12]
    Z_dup = Z.copy()
    Z_dup[100:110] = Z_dup[0:10]  # duplicated latents as well
    perm = rng.permutation(len(X))
    return X[perm], Z[perm], Z_dup[perm]


@pytest.mark.parametrize("method", ["count", "sort"])
def test_ties_follow_stable_index_rule(method):
    X, Z, Z_dup = duplicated()
    ks = (1, 4, 9, 30, 59)
    for latents in (Z, Z_dup):
        ref = coranking_scores(X, latents, ks)
        with jax.enable_x64(True):
            got = nb.neighborhood_scores(X, latents, ks, block_size=16, method=method)
        for key in ref:
            np.testing.assert_allclose(np.asarray(got[key]), ref[key], atol=1e-12)
        if latents is Z:
            # sklearn's T with the tie order in X pinned (stable ranks as distances)
            pinned = stable_ranks(X).astype(np.float64)
            for i, k in enumerate(ks):
                sk_t = sk_trustworthiness(
                    pinned, Z, n_neighbors=k, metric="precomputed"
                )
                assert float(got["T"][i]) == pytest.approx(sk_t, abs=1e-12)
    if method == "sort":
        return  # the float32 check below compiles once more; count suffices
    # Integer-valued data have exact float32 distances: the same ties in float32.
    Z_int = np.concatenate([X, (X**2) % 3], 1)
    got32 = nb.neighborhood_scores(X, Z_int, ks, method=method)
    ref32 = coranking_scores(X, Z_int, ks)
    for key in ref32:
        np.testing.assert_allclose(np.asarray(got32[key]), ref32[key], atol=1e-6)


def test_invariants():
    rng = np.random.default_rng(2)
    n = 400
    X = rng.uniform(size=(n, 2))
    ks = (5, 20, 150)  # k_max = 150: several threshold chunks per group in "count"
    scaled = np.concatenate([3.0 * X + 1.0, np.zeros((n, 2))], 1)  # similarity map
    same = nb.neighborhood_scores(X, scaled, ks)
    for key in ("T", "C", "H"):
        np.testing.assert_allclose(np.asarray(same[key]), 1.0, atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(same["LCMC"]), 1.0 - np.array(ks) / (n - 1), atol=1e-6
    )
    unrelated = nb.neighborhood_scores(X, rng.normal(size=(n, 4)), ks)
    assert np.all(np.abs(np.asarray(unrelated["LCMC"])) < 0.02)  # chance level
    assert np.all(np.abs(np.asarray(unrelated["T"])[:2] - 0.5) < 0.05)
    # single-k helpers agree with the batched call
    Z = scaled + rng.normal(size=scaled.shape)
    both = nb.neighborhood_scores(X, Z, (7,))
    assert float(nb.trustworthiness(X, Z, 7)) == pytest.approx(float(both["T"][0]))
    assert float(nb.continuity(X, Z, 7)) == pytest.approx(float(both["C"][0]))
    assert float(nb.lcmc(X, Z, 7)) == pytest.approx(float(both["LCMC"][0]))


def test_jit_and_compile_once():
    rng = np.random.default_rng(3)
    X, Z = rng.normal(size=(64, 2)), rng.normal(size=(64, 9))
    f = jax.jit(lambda a, b: nb.neighborhood_scores(a, b, (3, 8), block_size=16))
    eager = nb.neighborhood_scores(X, Z, (3, 8), block_size=16)
    jitted = f(X, Z)
    for key in eager:
        np.testing.assert_allclose(
            np.asarray(jitted[key]), np.asarray(eager[key]), rtol=1e-6
        )
    before = nb.per_sample_sums._cache_size()
    nb.neighborhood_scores(X + 1.0, Z * 2.0, (3, 8), block_size=16)
    assert nb.per_sample_sums._cache_size() == before


@pytest.mark.parametrize(
    "X, Z, ks, match",
    [
        (np.zeros((10, 2)), np.zeros((11, 3)), (2,), "same number of samples"),
        (np.zeros(10), np.zeros((10, 3)), (2,), "2-D"),
        (np.zeros((10, 2)), np.full((10, 3), np.nan), (2,), "NaN"),
        (np.zeros((10, 2)), np.zeros((10, 3)), (5,), "n/2"),
        (np.zeros((10, 2)), np.zeros((10, 3)), (0,), ">= 1"),
        (np.zeros((10, 2)), np.zeros((10, 3)), (), "empty"),
        (np.zeros((10, 2)), np.zeros((10, 3)), (2.5,), "integer"),
    ],
)
def test_bad_input_is_user_error(X, Z, ks, match):
    with pytest.raises(UserError, match=match):
        nb.neighborhood_scores(X, Z, ks)


def test_bad_method_and_block():
    X = np.random.default_rng(0).normal(size=(10, 2))
    with pytest.raises(UserError, match="method"):
        nb.neighborhood_scores(X, X, 2, method="fast")
    with pytest.raises(UserError, match="block_size"):
        nb.neighborhood_scores(X, X, 2, block_size=0)
