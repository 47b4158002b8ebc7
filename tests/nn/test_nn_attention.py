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


_jit_mha = jax.jit(attention.mha, static_argnames=("num_heads", "causal"))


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
        out = _jit_mha(
            _f32(params),
            jnp.asarray(x, jnp.float32),
            H,
            causal=causal,
            mask=None if mask is None else jnp.asarray(mask),
        )
        np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-5)


def test_mha_fully_masked_row_is_finite():
    params = _f32(_mha_params(0))
    mask = np.ones((T, T), bool)
    mask[2] = False
    x = jnp.asarray(np.random.default_rng(1).standard_normal((T, D)), jnp.float32)

    @jax.jit
    def run(x):
        def total(v):
            out, weights = attention.mha(
                params, v, H, mask=jnp.asarray(mask), return_weights=True
            )
            return jnp.sum(out), (out, weights)

        return jax.grad(total, has_aux=True)(x)

    grad, (out, weights) = run(x)
    assert bool(jnp.all(jnp.isfinite(out))) and bool(jnp.all(jnp.isfinite(grad)))
    np.testing.assert_allclose(weights[:, 2], 0.0)
    np.testing.assert_allclose(out[2], params["out_proj"]["b"], rtol=1e-5)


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
    """init's structure, values from NumPy (non-zero biases, non-unit LayerNorms)."""
    rng = np.random.default_rng(0)
    shapes = jax.eval_shape(
        functools.partial(attention.transformer_init, cfg=CFG), _key(0)
    )
    return jax.tree.map(
        lambda a: jnp.asarray(0.5 * rng.standard_normal(a.shape), jnp.float32), shapes
    )


def test_causal_transformer_future_frames_do_not_change_the_past(transformer_params):
    """Changing frames >= t0 leaves outputs < t0 bit-identical, and the Jacobian of
    output t w.r.t. input s > t is exactly zero; a non-causal model sees the future."""

    def apply(x, cfg):
        return attention.transformer_apply(transformer_params, x, cfg)

    @jax.jit
    def causal_with_jacobian(x):
        return jax.jacrev(lambda v: (apply(v, CFG), apply(v, CFG)), has_aux=True)(x)

    x = jnp.asarray(np.random.default_rng(5).standard_normal((T, D)), jnp.float32)
    t0 = 3
    # A random (not constant-over-D: LayerNorm would remove that) change of the future.
    noise = np.random.default_rng(8).standard_normal((T - t0, D))
    x_changed = x.at[t0:].add(jnp.asarray(3.0 * noise, jnp.float32))
    jac, y = jax.tree.map(np.asarray, causal_with_jacobian(x))  # jac: [T, D, T, D]
    y_changed = np.asarray(causal_with_jacobian(x_changed)[1])
    np.testing.assert_array_equal(y[:t0], y_changed[:t0])
    assert np.abs(y[t0:] - y_changed[t0:]).max() > 1e-3
    upper = np.triu(np.ones((T, T), bool), k=1)  # output t, input s > t
    assert np.abs(jac.transpose(0, 2, 1, 3)[upper]).max() == 0.0
    assert np.abs(jac.transpose(0, 2, 1, 3)[~upper]).max() > 0.0
    acausal = jax.jit(
        functools.partial(apply, cfg=dataclasses.replace(CFG, causal=False))
    )
    y_a, y_a_changed = np.asarray(acausal(x)), np.asarray(acausal(x_changed))
    assert np.abs(y_a[:t0] - y_a_changed[:t0]).max() > 1e-3


def test_transformer_vmaps_over_batch_and_block_matches_numpy(transformer_params):
    """vmap over a batch equals per-sequence calls; one pre-LN block equals
    x + MHA(LN(x)), then x + W2 GELU(W1 LN(x)) in float64 NumPy."""
    from math import erf

    batch = jnp.asarray(
        np.random.default_rng(6).standard_normal((3, T, D)), jnp.float32
    )
    apply = jax.jit(functools.partial(attention.transformer_apply, cfg=CFG))
    batched = jax.jit(jax.vmap(apply, in_axes=(None, 0)))(transformer_params, batch)
    assert batched.shape == (3, T, D)
    np.testing.assert_allclose(
        batched[1], apply(transformer_params, batch[1]), rtol=1e-5, atol=1e-5
    )

    cfg = dataclasses.replace(CFG, num_layers=1, pos_encoding="none", final_norm=False)
    block = jax.tree.map(
        lambda a: np.asarray(a, np.float64), transformer_params["blocks"]["0"]
    )
    x = np.random.default_rng(7).standard_normal((T, D))
    h = ref_np.layer_norm(x, block["ln1"]["scale"], block["ln1"]["bias"])
    attn = block["attn"]
    x1 = x + ref_np.mha(
        h,
        attn["in_proj"]["w"],
        attn["in_proj"]["b"],
        attn["out_proj"]["w"],
        attn["out_proj"]["b"],
        H,
        np.tril(np.ones((T, T), bool)),
    )
    h = ref_np.layer_norm(x1, block["ln2"]["scale"], block["ln2"]["bias"])
    pre = h @ block["fc1"]["w"] + block["fc1"]["b"]
    gelu = pre * 0.5 * (1 + np.vectorize(erf)(pre / np.sqrt(2)))
    ref = x1 + gelu @ block["fc2"]["w"] + block["fc2"]["b"]
    params = {"blocks": {"0": transformer_params["blocks"]["0"]}}
    out = jax.jit(functools.partial(attention.transformer_apply, cfg=cfg))(
        params, jnp.asarray(x, jnp.float32)
    )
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
