"""Self-attention / transformer: NumPy parity, causality, vmap, positional encodings."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import nn_np_reference as ref_np
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.nn import attention

T, D, H = 6, 8, 2


def _key(seed):
    return jax.random.key(seed, impl="rbg")


def _mha_params(seed):
    rng = np.random.default_rng(seed)
    return {
        "in_proj": {
            "w": rng.standard_normal((D, 3 * D)) / np.sqrt(D),
            "b": rng.standard_normal(3 * D),
        },
        "out_proj": {
            "w": rng.standard_normal((D, D)) / np.sqrt(D),
            "b": rng.standard_normal(D),
        },
    }


def _f32(tree):
    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), tree)


@pytest.mark.parametrize("causal", [False, True])
def test_mha_matches_numpy_loops(causal):
    params = _mha_params(0)
    x = np.random.default_rng(1).standard_normal((T, D))
    user_mask = np.random.default_rng(2).uniform(size=(T, T)) > 0.3
    user_mask[np.arange(T), np.arange(T)] = True
    for mask in (None, user_mask):
        allowed = np.ones((T, T), bool) if mask is None else mask.copy()
        if causal:
            allowed &= np.tril(np.ones((T, T), bool))
        ref = ref_np.mha(
            x,
            params["in_proj"]["w"],
            params["in_proj"]["b"],
            params["out_proj"]["w"],
            params["out_proj"]["b"],
            H,
            allowed,
        )
        out = attention.mha(
            _f32(params),
            jnp.asarray(x, jnp.float32),
            H,
            causal=causal,
            mask=None if mask is None else jnp.asarray(mask),
        )
        np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-5)


def test_mha_fully_masked_row_is_finite():
    params = _mha_params(0)
    mask = np.ones((T, T), bool)
    mask[2] = False
    x = jnp.asarray(np.random.default_rng(1).standard_normal((T, D)), jnp.float32)
    out, weights = attention.mha(
        _f32(params), x, H, mask=jnp.asarray(mask), return_weights=True
    )
    assert bool(jnp.all(jnp.isfinite(out)))
    np.testing.assert_allclose(weights[:, 2], 0.0)
    np.testing.assert_allclose(out[2], params["out_proj"]["b"], rtol=1e-5)
    grad = jax.grad(
        lambda v: jnp.sum(attention.mha(_f32(params), v, H, mask=jnp.asarray(mask)))
    )(x)
    assert bool(jnp.all(jnp.isfinite(grad)))


CFG = attention.TransformerConfig(
    dim=D,
    num_heads=H,
    num_layers=2,
    mlp_hidden=16,
    causal=True,
    pos_encoding="learned",
    max_len=T,
)


@pytest.fixture(scope="module")
def transformer_params():
    return jax.jit(attention.transformer_init, static_argnums=1)(_key(0), CFG)


def test_causal_transformer_future_frames_do_not_change_the_past(transformer_params):
    """Changing frame t0 leaves outputs < t0 bit-identical (and gradients of earlier
    outputs w.r.t. later inputs are exactly zero)."""
    apply = jax.jit(functools.partial(attention.transformer_apply, cfg=CFG))
    x = jnp.asarray(np.random.default_rng(5).standard_normal((T, D)), jnp.float32)
    t0 = 3
    # A random (not constant-over-D: LayerNorm would remove that) change of the future.
    noise = np.random.default_rng(8).standard_normal((T - t0, D))
    x_changed = x.at[t0:].add(jnp.asarray(3.0 * noise, jnp.float32))
    y, y_changed = apply(transformer_params, x), apply(transformer_params, x_changed)
    np.testing.assert_array_equal(y[:t0], y_changed[:t0])
    assert float(jnp.max(jnp.abs(y[t0:] - y_changed[t0:]))) > 1e-3
    jac = jax.jacrev(lambda v: apply(transformer_params, v))(x)  # [T, D, T, D]
    upper = np.triu(np.ones((T, T), bool), k=1)  # output t, input s > t
    assert float(jnp.max(jnp.abs(jac.transpose(0, 2, 1, 3)[upper]))) == 0.0
    # A non-causal model does see the future.
    acausal = dataclasses.replace(CFG, causal=False)
    y_a = attention.transformer_apply(transformer_params, x, acausal)
    y_a2 = attention.transformer_apply(transformer_params, x_changed, acausal)
    assert float(jnp.max(jnp.abs(y_a[:t0] - y_a2[:t0]))) > 1e-3


def test_transformer_vmaps_over_batch(transformer_params):
    batch = jnp.asarray(
        np.random.default_rng(6).standard_normal((3, T, D)), jnp.float32
    )
    apply = functools.partial(attention.transformer_apply, transformer_params, cfg=CFG)
    batched = jax.jit(jax.vmap(apply))(batch)
    assert batched.shape == (3, T, D)
    np.testing.assert_allclose(batched[1], apply(batch[1]), rtol=1e-5, atol=1e-5)


def test_transformer_block_matches_numpy(transformer_params):
    """Pre-LN block: x + MHA(LN(x)), then x + W2 GELU(W1 LN(x))."""
    from math import erf

    cfg = dataclasses.replace(CFG, num_layers=1, pos_encoding="none", final_norm=False)
    block = jax.tree.map(
        lambda a: np.asarray(a, np.float64), transformer_params["blocks"]["0"]
    )
    x = np.random.default_rng(7).standard_normal((T, D))
    h = ref_np.layer_norm(x, block["ln1"]["scale"], block["ln1"]["bias"])
    allowed = np.tril(np.ones((T, T), bool))
    x1 = x + ref_np.mha(
        h,
        block["attn"]["in_proj"]["w"],
        block["attn"]["in_proj"]["b"],
        block["attn"]["out_proj"]["w"],
        block["attn"]["out_proj"]["b"],
        H,
        allowed,
    )
    h = ref_np.layer_norm(x1, block["ln2"]["scale"], block["ln2"]["bias"])
    pre = h @ block["fc1"]["w"] + block["fc1"]["b"]
    gelu = pre * 0.5 * (1 + np.vectorize(erf)(pre / np.sqrt(2)))
    ref = x1 + gelu @ block["fc2"]["w"] + block["fc2"]["b"]
    params = {"blocks": {"0": transformer_params["blocks"]["0"]}}
    out = attention.transformer_apply(params, jnp.asarray(x, jnp.float32), cfg)
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4)


def test_sinusoidal_encoding_formula_and_config_errors():
    table = np.asarray(attention.sinusoidal_encoding(50, 16))
    t, i = 7, 3
    angle = t / 10000 ** (2 * i / 16)
    np.testing.assert_allclose(table[t, 2 * i], np.sin(angle), rtol=1e-6)
    np.testing.assert_allclose(table[t, 2 * i + 1], np.cos(angle), rtol=1e-6)
    with pytest.raises(UserError, match="num_heads"):
        attention.TransformerConfig(dim=10, num_heads=4)
    with pytest.raises(UserError, match="pos_encoding"):
        attention.TransformerConfig(dim=8, num_heads=2, pos_encoding="rope")


def test_mha_init_matches_torch_defaults():
    params = jax.jit(attention.mha_init, static_argnums=(1, 2))(_key(3), 64, 8)
    bound_in = np.sqrt(6 / (64 + 192))  # xavier_uniform on [3D, D]
    assert float(jnp.max(jnp.abs(params["in_proj"]["w"]))) <= bound_in
    assert float(jnp.max(jnp.abs(params["in_proj"]["w"]))) > 0.95 * bound_in
    assert float(jnp.max(jnp.abs(params["out_proj"]["w"]))) <= 1 / 8
    np.testing.assert_array_equal(params["in_proj"]["b"], 0.0)
    np.testing.assert_array_equal(params["out_proj"]["b"], 0.0)
