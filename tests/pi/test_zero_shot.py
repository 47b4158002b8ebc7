"""Zero-shot path integration: the windowed decoding kernel against a float64 NumPy
reference of a tiny PI, the bootstrap curve, the dataset's windows, and the motion
statistics that match a trajectory config."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.motion import encode, match
from mpjax.motion.trajectory import TrajectoryConfig
from mpjax.pi import model, zero_shot
from mpjax.pi.model import PIConfig
from mpjax.sim.dataset import window_index

CFG = PIConfig(n_hidden=16, n_place=36)


def reference_errors(params, hp, displacement, target, start_code, origin, k):
    """Float64 NumPy: the PI forward (rate ReLU / brain analog spikes), top-k decoding
    of every step, distances to the target and of the start to the target."""
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    f = {name: float(getattr(hp, name)) for name in model.SCALAR_HPARAMS}
    centres = np.asarray(hp.centres, np.float64)
    decoded = np.zeros(displacement.shape)
    for n in range(displacement.shape[0]):
        g = start_code @ p["encoder"]["w"]
        v_mem = np.zeros_like(g)
        for t in range(displacement.shape[1]):
            drive = (
                displacement[n, t] @ p["recurrent"]["w_in"]
                + g @ p["recurrent"]["w_rec"]
            )
            v_mem = f["tau_s"] * v_mem + (1 - f["tau_s"]) * drive
            if f["spiking"] == 0:
                s = np.maximum(v_mem, 0)
            else:
                thr = p["recurrent"]["threshold"]
                s = np.where(v_mem >= thr, np.clip(v_mem, 0, 1), 0.0)
            g = f["alpha"] * g + (1 - f["alpha"]) * s
            logits = g @ p["decoder"]["w"]
            top = np.argsort(-logits)[:k]
            decoded[n, t] = centres[top].mean(0)
    error = np.linalg.norm(decoded - target, axis=-1)
    zero = np.linalg.norm(target - origin, axis=-1)
    return decoded, error, zero


@pytest.mark.parametrize("variant", ["rate", "brain"])
def test_path_errors_match_float64_reference(variant):
    with jax.enable_x64(True):
        hp = model.hparams_for_variant(variant, CFG)
        hp = hp._replace(centres=hp.centres.astype(jnp.float64))
        params = model.init(jax.random.key(3), CFG, hp)
        params["recurrent"]["w_in"] = params["recurrent"]["w_in"] * 20.0
        params["encoder"]["w"] = params["encoder"]["w"] * 8.0
        rng = np.random.default_rng(0)
        displacement = rng.normal(0, 0.05, (5, 7, 2))
        target = rng.uniform(-0.5, 0.5, (5, 7, 2))
        origin = np.zeros(2)
        start_code = np.asarray(
            encode(jnp.zeros(2), hp.centres, CFG.place_cell_config()), np.float64
        )
        out = zero_shot.batch_path_errors(
            params,
            hp,
            CFG,
            jnp.asarray(displacement),
            jnp.asarray(target),
            jnp.asarray(start_code),
            jnp.asarray(origin),
        )
        decoded, error, zero = reference_errors(
            params, hp, displacement, target, start_code, origin, CFG.decode_k
        )
    assert out.decoded.shape == (5, 7, 2) and out.error.shape == (5, 7)
    np.testing.assert_allclose(np.asarray(out.decoded), decoded, atol=1e-9)
    np.testing.assert_allclose(np.asarray(out.error), error, atol=1e-9)
    np.testing.assert_allclose(np.asarray(out.zero_error), zero, atol=1e-12)
    assert np.unique(decoded.reshape(-1, 2), axis=0).shape[0] > 3  # the path moves


def test_error_curve_mean_interval_and_padding():
    rng = np.random.default_rng(1)
    errors = rng.gamma(2.0, 1.0, (400, 6))
    padded = np.concatenate([errors, np.full((50, 6), 1e6)])  # padding is ignored
    curve = zero_shot.error_curve(jax.random.key(0), jnp.asarray(padded), 400, 2000)
    mean = errors.mean(0)
    np.testing.assert_allclose(np.asarray(curve.mean), mean, rtol=1e-5)
    low, high = np.asarray(curve.low), np.asarray(curve.high)
    assert np.all(low < mean) and np.all(mean < high)
    width = 2 * 1.96 * errors.std(0, ddof=1) / np.sqrt(400)  # normal theory
    np.testing.assert_allclose(high - low, width, rtol=0.2)


def test_window_index_bounds():
    index = window_index(3, 50, 9)
    assert index.shape == (3 * 5, 2) and index[:, 1].max() + 10 <= 50
    assert len(window_index(3, 50, 9, stride=1, max_windows=7)) == 7
    with pytest.raises(UserError, match="needs 41 frames, the dataset has 30"):
        window_index(2, 30, 40)


def test_match_recovers_the_generator_parameters():
    """Measured on the paper's walk in an arena too large for its walls, the matched
    config gives back its speed scale, turn mean/std and dt."""
    walk = dataclasses.replace(TrajectoryConfig(), arena_size=40.0, dt=0.05)
    kin = match.pretraining_kinematics(jax.random.key(0), walk, 2000)
    stats = match.motion_stats(kin, np.full(np.shape(kin.speed), walk.dt))
    matched = match.matched_trajectory_config(stats)
    assert matched.dt == pytest.approx(0.05)
    assert matched.speed_scale == pytest.approx(walk.speed_scale, rel=0.03)
    assert matched.turn_std == pytest.approx(walk.turn_std, rel=0.05)
    assert abs(matched.turn_mean) < 0.05
    assert matched.arena_size == TrajectoryConfig().arena_size  # only motion is set


def test_step_kinematics_of_a_circle():
    """A circle at 0.5 m/s turning 1 rad/s: constant speed and turn rate; standing
    steps give no turns."""
    dt, t = 0.1, np.arange(30)
    angle = 1.0 * dt * t
    d = 0.5 * dt * np.stack([np.cos(angle), np.sin(angle)], -1)
    d[10] = 0.0
    kin = match.step_kinematics(jnp.asarray(d), jnp.full((30,), dt))
    speed, turn, valid = (np.asarray(x) for x in kin)
    np.testing.assert_allclose(speed[np.arange(30) != 10], 0.5, rtol=1e-5)
    assert valid[9] == 0 and valid[10] == 0 and valid.sum() == 27
    np.testing.assert_allclose(turn[valid > 0], 1.0, rtol=1e-4)
