"""Rate maps accumulated in chunks, their samples per bin, and what too few do to the
hexagonal score of a known grid."""

import math

import jax
import numpy as np
from ratemap_oracle import scipy_ratemap

from mpjax.metrics import gridness, ratemap
from mpjax.motion.trajectory import TrajectoryConfig, sample_trajectories

BOUNDS = (0.0, 1.5, 0.0, 1.5)


def test_chunked_sums_equal_one_pass_and_binned_statistic():
    rng = np.random.default_rng(0)
    n, units, n_bins = 3000, 3, 8
    pos = rng.uniform(-0.1, 1.6, size=(n, 2))  # some samples outside the arena
    pos[:3] = [[1.5, 1.5], [np.nan, 0.3], [0.0, 0.0]]
    act = rng.normal(size=(n, units))
    act[10:40, 1] = np.nan  # dropped for unit 1 only
    sums = None
    for part in np.array_split(np.arange(n), 7):  # uneven chunks
        new = ratemap.binned_sums(pos[part], act[part], BOUNDS, n_bins)
        sums = new if sums is None else ratemap.add_sums(sums, new)
    maps = np.asarray(ratemap.maps_from_sums(sums, n_bins))
    np.testing.assert_allclose(
        maps, np.asarray(gridness.ratemaps(pos, act, BOUNDS, n_bins)), rtol=1e-5
    )
    for u in range(units):
        ref = scipy_ratemap(pos, act, u, BOUNDS, n_bins)
        np.testing.assert_allclose(maps[u], ref, rtol=1e-5, atol=1e-6)
    # visits count positions inside the bounds, whatever the activations
    inside = np.all((pos >= 0.0) & (pos <= 1.5), axis=1)
    visits = np.asarray(sums.visits).reshape(n_bins, n_bins)
    ref_visits = np.histogram2d(
        pos[inside, 0], pos[inside, 1], bins=n_bins, range=[BOUNDS[:2], BOUNDS[2:]]
    )[0]
    np.testing.assert_array_equal(visits, ref_visits)
    mean, empty = ratemap.coverage(sums.visits)
    assert float(mean) == inside.sum() / n_bins**2 and float(empty) == 0.0
    mean, empty = ratemap.coverage(np.array([0.0, 4.0, 0.0, 8.0]))
    assert (float(mean), float(empty)) == (3.0, 0.5)


def test_reference_samples_per_bin_and_trajectories_for():
    # Sorscher et al.: 50 batches x 200 trajectories x 20 steps over 20 x 20 bins
    assert ratemap.REFERENCE_SAMPLES_PER_BIN == 50 * 200 * 20 // (20 * 20)
    assert ratemap.trajectories_for(500, 32, 20) == 25_600
    assert ratemap.trajectories_for(10, 32, 20) == 512
    assert ratemap.trajectories_for(500, 20, 20) == 10_000
    assert ratemap.trajectories_for(1, 2, 20) == 1  # at least one
    from mpjax.pi.evaluate import EvalSettings
    from mpjax.pi.sweep.spec import SweepSettings

    assert SweepSettings().ratemap_samples_per_bin == ratemap.REFERENCE_SAMPLES_PER_BIN
    assert EvalSettings().ratemap_samples_per_bin == ratemap.REFERENCE_SAMPLES_PER_BIN


# A known hexagonal pattern: three plane waves 60 degrees apart, period 0.4 m, in the
# PI's 1.2 m arena over the sweep's 32 x 32 bins.
N_BINS, PERIOD, ORIENTATION = 32, 0.4, 0.3
TRAJ = TrajectoryConfig()  # 1.2 m arena, T = 20 binned positions per trajectory
HALF = TRAJ.arena_size / 2
# Per-sample noise of three times the map's spatial standard deviation: a bin mean of
# n samples has noise variance 9 / n of the map's (0.018 at 500 a bin, 0.9 at 10).
NOISE = 3.0
SEEDS = range(4)
_sample = jax.jit(sample_trajectories, static_argnums=(1, 2))


def _grid_rate(position):
    k = 4 * np.pi / (np.sqrt(3) * PERIOD)
    angles = ORIENTATION + np.deg2rad([0.0, 60.0, 120.0])
    wave = k * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # [3, 2]
    return np.cos(position @ wave.T).sum(-1)


def _noiseless_map():
    centres = (np.arange(N_BINS) + 0.5) / N_BINS * TRAJ.arena_size - HALF
    x, y = np.meshgrid(centres, centres, indexing="ij")
    return _grid_rate(np.stack([x, y], axis=-1))  # [x_bin, y_bin]


def _sampled_score(samples_per_bin, seed, map_std):
    """Hexagonal score of the grid sampled as the evaluation samples a unit: the
    positions 1..T of random-walk trajectories, a noisy rate at each, binned."""
    n_traj = ratemap.trajectories_for(samples_per_bin, N_BINS, TRAJ.n_steps)
    traj = _sample(jax.random.key(seed), TRAJ, n_traj)
    position = np.asarray(traj.position[:, 1:], np.float64).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    rate = _grid_rate(position) + NOISE * map_std * rng.normal(size=len(position))
    bounds = (-HALF, HALF, -HALF, HALF)
    sums = ratemap.binned_sums(position, rate[:, None], bounds, N_BINS)
    mean, empty = ratemap.coverage(sums.visits)
    hexagonal, _ = gridness.gridness(ratemap.maps_from_sums(sums, N_BINS)[0])
    return float(hexagonal), float(mean), float(empty)


def test_hexagonal_score_needs_the_reference_samples_per_bin():
    """At the reference's 500 samples a bin the score of a noisy grid is the
    noiseless map's; at ~10 (the 500 held-out trajectories of a sweep over 32 x 32
    bins) it is lower and scatters from seed to seed.

    Measured (4 seeds): noiseless 1.560; 500 a bin 1.559-1.563; 10 a bin 1.37-1.51,
    0.11 lower on average. Tolerances: 0.02 at 500 a bin (the bin means carry 1.8 %
    of the map's variance as noise; the scatter measured is below 0.003), and a drop
    of at least 0.05 on average at 10 a bin, with a seed-to-seed spread at least five
    times that at 500 (measured 0.06 against 0.0015).
    """
    noiseless = _noiseless_map()
    clean, _ = gridness.gridness(noiseless)
    clean = float(clean)
    assert clean > 1.3  # a hexagonal pattern, scored as one
    results = {
        spb: [_sampled_score(spb, seed, noiseless.std()) for seed in SEEDS]
        for spb in (10, ratemap.REFERENCE_SAMPLES_PER_BIN)
    }
    scores = {spb: np.array([r[0] for r in rows]) for spb, rows in results.items()}
    for spb, rows in results.items():
        means = [r[1] for r in rows]
        print(
            f"{spb} samples/bin: hexagonal {np.round(scores[spb], 3)} "
            f"(noiseless {clean:.3f}); measured samples/bin {np.mean(means):.1f}, "
            f"empty bins {np.mean([r[2] for r in rows]):.4f}"
        )
        # the trajectory count of trajectories_for gives the samples per bin asked
        assert all(math.isclose(m, spb, rel_tol=0.01) for m in means)
    reference, few = scores[ratemap.REFERENCE_SAMPLES_PER_BIN], scores[10]
    assert np.max(np.abs(reference - clean)) < 0.02
    assert np.mean(clean - few) > 0.05
    assert np.all(few < reference)
    assert np.std(few) > 5 * np.std(reference)
