"""PC model: shape contracts (causality is tested on a trained model in test_train)."""

import dataclasses

import jax
import jax.numpy as jnp

from mpjax.pc import model


def test_default_shapes_via_eval_shape():
    cfg = model.PCConfig()  # 64 x 64 frames, 128 x 8 x 8 latent, 3600 place cells
    params, state = jax.eval_shape(lambda k: model.init(k, cfg), jax.random.key(0))
    frames = jax.ShapeDtypeStruct((16, 10, 64, 64, 3), jnp.float32)
    out, new_state = jax.eval_shape(
        lambda p, s, f: model.apply(p, s, f, cfg, True), params, state, frames
    )
    assert out.predicted.shape == (16, 9, 64, 64, 3)
    assert out.latent.shape == (16, 10, 8, 8, 128)
    assert out.logits.shape == (16, 9, 3600)
    assert out.hidden.shape == (16, 9, 256)
    assert jax.tree_util.tree_structure(new_state) == jax.tree_util.tree_structure(
        state
    )
    # velocity input and the full four-stage ResNet-18
    full = dataclasses.replace(
        cfg,
        velocity_input=True,
        encoder=dataclasses.replace(cfg.encoder, num_stages=4),
    )
    params, state = jax.eval_shape(lambda k: model.init(k, full), jax.random.key(0))
    out, _ = jax.eval_shape(
        lambda p, s, f, v: model.apply(p, s, f, full, False, v),
        params,
        state,
        frames,
        jax.ShapeDtypeStruct((16, 10, 3), jnp.float32),
    )
    assert out.latent.shape == (16, 10, 2, 2, 512)
    assert out.predicted.shape == (16, 9, 64, 64, 3)


def test_bfloat16_compute_keeps_float32_outputs():
    cfg = dataclasses.replace(
        model.smoke_config(), compute_dtype="bfloat16", velocity_input=True
    )
    params, state = jax.eval_shape(lambda k: model.init(k, cfg), jax.random.key(0))
    out, _ = jax.eval_shape(
        lambda p, s, f, v: model.apply(p, s, f, cfg, True, v),
        params,
        state,
        jax.ShapeDtypeStruct((2, 10, 16, 16, 3), jnp.float32),
        jax.ShapeDtypeStruct((2, 10, 3), jnp.float32),
    )
    assert out.predicted.dtype == out.logits.dtype == out.latent.dtype == jnp.float32
    assert all(p.dtype == jnp.float32 for p in jax.tree_util.tree_leaves(params))


def test_cpu_reduced_model_shapes():
    cfg = model.cpu_config()  # 32 x 32 frames, 64 x 4 x 4 latent, 900 place cells
    cfg.validate()
    params, state = jax.eval_shape(lambda k: model.init(k, cfg), jax.random.key(0))
    frames = jax.ShapeDtypeStruct((4, 10, 32, 32, 3), jnp.float32)
    out, _ = jax.eval_shape(
        lambda p, s, f: model.apply(p, s, f, cfg, True), params, state, frames
    )
    assert out.predicted.shape == (4, 9, 32, 32, 3)
    assert out.latent.shape == (4, 10, 4, 4, 64)
    assert out.logits.shape == (4, 9, 900)
    assert out.hidden.shape == (4, 9, 128)
