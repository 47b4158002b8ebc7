"""Rate maps, autocorrelograms and grid scores vs scipy/NumPy float64 references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage
import scipy.signal
import scipy.stats
from ratemap_oracle import scipy_ratemap

from mpjax.metrics import gridness as g


def test_ratemaps_match_binned_statistic():
    rng = np.random.default_rng(0)
    N, U, n_bins = 3000, 3, 8
    pos = rng.uniform(-0.1, 1.6, size=(N, 2))  # some samples outside the arena
    pos[:5] = [[0.0, 0.0], [1.5, 1.0], [1.5, 1.5], [0.7, 1.5], [np.nan, 0.3]]  # edges
    act = rng.normal(size=(N, U))
    act[10:40, 1] = np.nan  # dropped for unit 1 only
    bounds = (0.0, 1.5, 0.0, 1.5)
    got = np.asarray(g.ratemaps(pos, act, bounds, n_bins))
    assert got.shape == (U, n_bins, n_bins)
    for u in range(U):
        ref = scipy_ratemap(pos, act, u, bounds, n_bins)
        np.testing.assert_allclose(got[u], ref, rtol=1e-5, atol=1e-6)
    # a bin nobody visits is NaN
    sparse = np.asarray(g.ratemaps(np.array([[0.1, 0.1]]), np.ones((1, 1)), bounds, 4))
    assert sparse[0, 0, 0] == 1.0 and np.isnan(sparse[0]).sum() == 15


def banino_sac(seq, valid):
    """float64 reference: Banino's calculate_sac with the NaN mask applied."""

    def filter2(b, x):
        return scipy.signal.convolve2d(x, np.rot90(b, 2), mode="full")

    s = np.where(valid, seq, 0.0)
    w = valid.astype(np.float64)
    nb = np.round(filter2(w, w))
    s1, s2 = filter2(s, w), filter2(w, s)
    s1q, s2q = filter2(s * s, w), filter2(w, s * s)
    with np.errstate(all="ignore"):
        std1 = np.sqrt(s1q / nb - s1**2 / nb**2)
        std2 = np.sqrt(s2q / nb - s2**2 / nb**2)
        cov = filter2(s, s) / nb - s1 * s2 / nb**2
        out = cov / (std1 * std2)
    return np.nan_to_num(np.real(out), nan=0.0, posinf=0.0, neginf=0.0), nb


BOX = g.GridScoreConfig(support="box")  # Banino's scorer


def banino_scores(sac, n):
    """float64 reference of GridScorer.get_scores (rotation order 1, zero outside)."""
    config = BOX
    rotated = {
        a: scipy.ndimage.rotate(sac, a, reshape=False, order=1, mode="grid-constant")
        for a in g.CORR_ANGLES
    }
    hexs, sqs = [], []
    for mask in g.ring_masks(n, config):
        area = mask.sum()
        mean = (sac * mask).sum() / area
        centred = (sac * mask - mean) * mask
        var = (centred**2).sum() / area + 1e-5
        c = {
            a: (centred * (r - mean) * mask).sum() / area / var
            for a, r in rotated.items()
        }
        hexs.append(min(c[60], c[120]) - max(c[30], c[90], c[150]))
        sqs.append(c[90] - max(c[45], c[135]))
    return max(hexs), max(sqs)


def pattern(n, angles, period=0.3, phase=0.4):
    xs = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    th = np.deg2rad(np.asarray(angles))[:, None, None]
    return np.cos(2 * np.pi / period * (np.cos(th) * X + np.sin(th) * Y) + phase).sum(0)


def test_autocorrelogram_matches_reference_with_unvisited_bins():
    rng = np.random.default_rng(1)
    m = pattern(12, [0, 60, 120]) + 0.3 * rng.normal(size=(12, 12)) + 5.0
    m[rng.uniform(size=m.shape) < 0.15] = np.nan
    got = np.asarray(g.autocorrelogram(jnp.asarray(m)))
    ref, pairs = banino_sac(m, np.isfinite(m))
    reliable = pairs >= 6  # lags whose overlap is more than a few bins
    assert got.shape == (23, 23)
    assert got[11, 11] == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(got[reliable], ref[reliable], atol=2e-4)
    np.testing.assert_allclose(got, got[::-1, ::-1], atol=1e-4)  # point symmetry


def test_rotation_matches_scipy():
    img = np.random.default_rng(2).normal(size=(15, 15))
    for angle in (30, 45, 90, 150):
        ref = scipy.ndimage.rotate(
            img, angle, reshape=False, order=1, mode="grid-constant"
        )
        np.testing.assert_allclose(
            np.asarray(g.rotate(jnp.asarray(img), angle)), ref, atol=1e-5
        )


def test_synthetic_grids_and_reference_scores():
    n = 20
    rng = np.random.default_rng(3)
    maps = np.stack(
        [
            pattern(n, [0, 60, 120]),  # hexagonal
            pattern(n, [15, 75, 135], period=0.4),  # rotated hexagonal
            pattern(n, [0, 90]),  # square
            rng.normal(size=(n, n)),  # noise
        ]
    )
    for config in (g.GridScoreConfig(), BOX):
        hexagonal, square = (
            np.asarray(v) for v in g.grid_scores(jnp.asarray(maps), config)
        )
        assert hexagonal.shape == (4,)
        assert hexagonal[0] > 0.8 and hexagonal[1] > 0.8
        assert square[0] < 0.5 * hexagonal[0] and square[1] < 0.5 * hexagonal[1]
        assert square[2] > 0.8 and hexagonal[2] < 0.0
        assert abs(hexagonal[3]) < 0.3 and abs(square[3]) < 0.3
    # hexagonal, square: the last config's, the box (Banino's reference)
    for i, m in enumerate(maps):
        sac, _ = banino_sac(m, np.ones_like(m, bool))
        ref_hex, ref_sq = banino_scores(sac, n)
        assert hexagonal[i] == pytest.approx(ref_hex, abs=2e-3)
        assert square[i] == pytest.approx(ref_sq, abs=2e-3)
    shapes = jax.eval_shape(g.grid_scores, jax.ShapeDtypeStruct((7, n, n), jnp.float32))
    assert shapes[0].shape == (7,) and shapes[1].shape == (7,)


def test_single_field_scores_no_square_grid_on_the_disc():
    """One Gaussian field: the box's square-symmetric overlaps make it score square;
    on the disc neither score sees a grid, and the disc keeps a grid's scores."""
    n = 32
    xs = np.arange(n) + 0.5
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    fields = np.stack(
        [
            np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * 1.5**2))
            for cx, cy in [(16, 16), (10, 20), (12, 14)]
        ]
    )
    hex_disc, sq_disc = (np.asarray(v) for v in g.grid_scores(jnp.asarray(fields)))
    _, sq_box = (np.asarray(v) for v in g.grid_scores(jnp.asarray(fields), BOX))
    assert sq_box[0] > 1.0  # the bias the disc removes
    assert np.all(np.abs(sq_disc) < 0.2) and np.all(np.abs(hex_disc) < 0.2)
    grid = pattern(n, [10, 70, 130], period=0.35)
    h_disc, s_disc = g.gridness(jnp.asarray(grid))
    h_box, _ = g.gridness(jnp.asarray(grid), BOX)
    assert float(h_disc) > 1.0 and abs(float(h_disc) - float(h_box)) < 0.2
    assert float(s_disc) < 0.5
    inside = g.disc_mask(n)
    assert inside.sum() == pytest.approx(np.pi * n**2 / 4, rel=0.03)
    assert np.array_equal(inside, inside.T) and np.array_equal(inside, inside[::-1])


def test_grid_score_config_rejects_unknown_support():
    from mpjax.errors import UserError

    with pytest.raises(UserError, match="'ring'"):
        g.GridScoreConfig(support="ring")


@pytest.mark.parametrize(
    "pos, act, bounds, match",
    [
        (np.zeros((5, 3)), np.zeros((5, 2)), (0, 1, 0, 1), r"\[N, 2\]"),
        (np.zeros((5, 2)), np.zeros((4, 2)), (0, 1, 0, 1), "N = 5"),
        (np.zeros((5, 2)), np.zeros((5, 2)), (1, 0, 0, 1), "min < max"),
        (np.zeros((5, 2)), np.zeros((5, 2)), "abcd", "4 numbers"),
    ],
)
def test_ratemaps_bad_input(pos, act, bounds, match):
    from mpjax.errors import UserError

    with pytest.raises(UserError, match=match):
        g.ratemaps(pos, act, bounds, 4)
