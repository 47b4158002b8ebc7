"""Self-motion sources: velocity integration, oracle code, frozen PI."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pc_synthetic import synthetic_trajectories

from mpjax import motion
from mpjax.errors import UserError
from mpjax.pc import constraint, losses


def test_integrated_velocity_equals_true_displacement():
    velocity, position, heading, time = synthetic_trajectories(3, 30, seed=2)
    for r in range(3):
        for start in (0, 7, 19):
            sl = slice(start, start + 10)
            disp = constraint.ego_displacements(velocity[r, sl], time[r, sl], 2.0)
            true = constraint.true_displacements(position[r, sl], heading[r, sl], 2.0)
            np.testing.assert_allclose(np.cumsum(disp, axis=0), true, atol=2e-5)


def test_oracle_code_decodes_to_displacement():
    velocity, position, heading, time = synthetic_trajectories(1, 10, seed=3)
    ccfg = constraint.ConstraintConfig(kind="oracle", n_place=400)
    source, place_cfg = constraint.make_oracle_source(ccfg)
    target = constraint.oracle_target(source, place_cfg, ccfg, position[0], heading[0])
    assert target.log_prob.shape == (9, 400) and bool(
        jnp.isfinite(target.log_prob).all()
    )
    decoded = motion.decode(target.log_prob, source.centres)
    true = constraint.true_displacements(position[0], heading[0])
    spacing = 1.2 / 20
    assert float(jnp.max(jnp.linalg.norm(decoded - true, axis=-1))) < spacing


def _tiny_pi(n_place=64, n_hidden=16):
    from mpjax.pi import model as pi_model

    cfg = pi_model.PIConfig(n_hidden=n_hidden, n_place=n_place)
    hparams = pi_model.hparams_for_variant("brain", cfg)
    params = pi_model.init(jax.random.key(0), cfg, hparams)
    place_cfg = cfg.place_cell_config()
    start = motion.encode(jnp.zeros((2,)), hparams.centres, place_cfg)
    return constraint.PISource(params, hparams, start), cfg


def test_frozen_pi_gets_exactly_zero_gradient():
    from mpjax.pi import model as pi_model

    source, pi_cfg = _tiny_pi()
    ccfg = constraint.ConstraintConfig(kind="brain-pi", pi_run="unused")
    velocity, _, _, time = synthetic_trajectories(1, 10, seed=4)
    logits = jax.random.normal(jax.random.key(1), (9, 64))
    hidden = jax.random.normal(jax.random.key(2), (9, 16))

    def loss(src, kind):
        target = constraint.pi_target(src, pi_cfg, ccfg, velocity[0], time[0])
        return losses.geo_loss(kind, logits, hidden, target)

    for kind in ("mse-grid",):  # uses both the place-code and the latent target
        grads = jax.jit(jax.grad(loss), static_argnums=1)(source, kind)
        assert all(
            float(jnp.abs(g).max()) == 0.0 for g in jax.tree_util.tree_leaves(grads)
        )
    # the same PI without the stop would receive gradient: the test can fail
    disp = constraint.ego_displacements(jnp.asarray(velocity[0]), jnp.asarray(time[0]))

    def raw(params):
        out = pi_model.apply(params, source.hparams, pi_cfg, disp, source.start_code)
        return jnp.sum(jax.nn.softmax(logits) * jax.nn.log_softmax(out.logits))

    g = jax.jit(jax.grad(raw))(source.params)
    assert float(jnp.abs(g["decoder"]["w"]).max()) > 0.0


def test_pi_target_shapes_and_alignment():
    source, pi_cfg = _tiny_pi()
    ccfg = constraint.ConstraintConfig(kind="brain-pi", pi_run="unused")
    velocity, _, _, time = synthetic_trajectories(1, 10, seed=5)
    target = constraint.pi_target(source, pi_cfg, ccfg, velocity[0], time[0])
    assert target.log_prob.shape == (9, 64) and target.latent.shape == (9, 16)
    np.testing.assert_allclose(jnp.exp(target.log_prob).sum(-1), 1.0, rtol=1e-5)


def test_config_errors_name_the_value():
    import pytest

    from mpjax.errors import UserError

    with pytest.raises(UserError, match="unknown constraint 'gps'"):
        constraint.ConstraintConfig(kind="gps").validate()
    with pytest.raises(UserError, match="needs --pi"):
        constraint.ConstraintConfig(kind="brain-pi").validate()
    with pytest.raises(UserError, match="velocity_scale"):
        dataclasses.replace(
            constraint.ConstraintConfig(), velocity_scale=0.0
        ).validate()


def test_absolute_oracle_codes_the_world_position_on_the_arena(tiny_dataset, tmp_path):
    """oracle-absolute: the scene's bounds mapped onto the arena, its longer side
    spanning the arena; the decoded target is the mapped position (within the place
    lattice's spacing); training reads the bounds from the dataset's meta."""
    from pc_synthetic import tiny_train_config

    from mpjax.pc import train

    ccfg = constraint.ConstraintConfig(
        kind="oracle-absolute", n_place=400, bounds=(0.0, 12.0, 0.0, 6.0)
    )
    source, place_cfg = constraint.make_oracle_source(ccfg)
    rng = np.random.default_rng(0)
    position = np.stack([rng.uniform(0, 12, 9), rng.uniform(0, 6, 9)], -1)
    target = constraint.absolute_target(source, place_cfg, ccfg, jnp.asarray(position))
    mapped = (position[1:] - np.array([6.0, 3.0])) * (place_cfg.arena_size / 12.0)
    decoded = np.asarray(motion.decode(target.log_prob, source.centres))
    spacing = place_cfg.arena_size / 20
    np.testing.assert_array_less(np.linalg.norm(decoded - mapped, axis=-1), spacing)
    assert np.abs(mapped).max() <= place_cfg.arena_size / 2

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    meta = json.loads((data / "meta.json").read_text())
    cfg = tiny_train_config(
        epochs=1, max_steps=2, constraint=constraint.ConstraintConfig("oracle-absolute")
    )
    with pytest.raises(UserError, match="no scene bounds"):
        train.train(cfg, data, tmp_path / "none", progress=False)
    meta["scene"]["bounds"] = [-0.6, 0.6, -0.6, 0.6]
    (data / "meta.json").write_text(json.dumps(meta))
    train.train(cfg, data, tmp_path / "run", progress=False)
    tcfg, _, _ = train.load_run(tmp_path / "run")
    assert tcfg.constraint.bounds == (-0.6, 0.6, -0.6, 0.6)
    assert dataclasses.replace(tcfg.constraint, bounds=()).kind == "oracle-absolute"
