"""Zero-shot path integration: the windowed decoding kernel against a float64 NumPy
reference of a tiny PI, the bootstrap curve, the constraint's window inputs, and the
motion statistics that match a trajectory config."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.motion import encode, match
from mpjax.motion.trajectory import TrajectoryConfig
from mpjax.pc import zero_shot as pc_zero_shot
from mpjax.pc.constraint import ConstraintConfig
from mpjax.pi import model, zero_shot
from mpjax.pi.model import PIConfig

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


def test_constraint_windows_are_the_constraint_frame():
    """The PI inputs are the midpoint-rule displacements in the first frame's
    egocentric frame; for a path integrated by the same rule they sum to the target."""
    rng = np.random.default_rng(2)
    n, frames, dt = 3, 9, 0.1
    velocity = np.stack(
        [
            rng.uniform(0.3, 0.6, (n, frames)),
            rng.normal(0, 0.05, (n, frames)),
            rng.normal(0, 1.0, (n, frames)),
        ],
        -1,
    )
    time = np.tile(np.arange(frames) * dt, (n, 1))
    heading = np.zeros((n, frames))
    position = np.zeros((n, frames, 2))
    heading[:, 0] = rng.uniform(-np.pi, np.pi, n)
    position[:, 0] = rng.uniform(-3, 3, (n, 2))
    for t in range(frames - 1):
        mid = heading[:, t] + 0.5 * velocity[:, t, 2] * dt
        c, s = np.cos(mid), np.sin(mid)
        vx, vy = velocity[:, t, 0], velocity[:, t, 1]
        position[:, t + 1] = position[:, t] + dt * np.stack(
            [c * vx - s * vy, s * vx + c * vy], -1
        )
        heading[:, t + 1] = heading[:, t] + velocity[:, t, 2] * dt
    cfg = ConstraintConfig(velocity_scale=0.5, origin=(0.1, -0.2))
    arrays = [jnp.asarray(a, jnp.float32) for a in (velocity, time, position, heading)]
    displacement, target = pc_zero_shot.constraint_windows(*arrays, cfg)
    assert displacement.shape == target.shape == (n, frames - 1, 2)
    ego = np.asarray(displacement)
    # first step: forward is +x of the first frame
    yaw0 = 0.5 * velocity[:, 0, 2] * dt
    first = (
        0.5
        * dt
        * np.stack(
            [
                np.cos(yaw0) * velocity[:, 0, 0] - np.sin(yaw0) * velocity[:, 0, 1],
                np.sin(yaw0) * velocity[:, 0, 0] + np.cos(yaw0) * velocity[:, 0, 1],
            ],
            -1,
        )
    )
    np.testing.assert_allclose(ego[:, 0], first, atol=1e-6)
    np.testing.assert_allclose(
        np.cumsum(ego, axis=1) + np.array([0.1, -0.2]), np.asarray(target), atol=1e-5
    )


def test_window_index_bounds():
    index = pc_zero_shot.window_index(3, 50, 9)
    assert index.shape == (3 * 5, 2) and index[:, 1].max() + 10 <= 50
    assert len(pc_zero_shot.window_index(3, 50, 9, stride=1, max_windows=7)) == 7
    with pytest.raises(UserError, match="needs 41 frames, the dataset has 30"):
        pc_zero_shot.window_index(2, 30, 40)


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
