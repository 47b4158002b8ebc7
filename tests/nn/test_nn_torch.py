"""Parity with PyTorch's own layers and with the PyTorch reference modules
(``benchmarks/_torch_reference.py``)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from benchmarks import _torch_reference as tref  # noqa: E402
from mpjax.nn import attention, conv, norm, pool, resnet, torch_compat  # noqa: E402

F = torch.nn.functional


def _rand(seed, shape):
    return np.random.default_rng(seed).standard_normal(shape).astype(np.float32)


def _nchw(x):
    return torch.from_numpy(np.ascontiguousarray(np.asarray(x).transpose(0, 3, 1, 2)))


def _nhwc(t):
    return t.detach().numpy().transpose(0, 2, 3, 1)


def _load(module, sd):
    missing, unexpected = module.load_state_dict(
        {k: torch.from_numpy(v) for k, v in sd.items()}, strict=False
    )
    assert not unexpected, unexpected
    assert all(k.endswith("num_batches_tracked") for k in missing), missing


def test_conv_and_conv_transpose_match_torch():
    x = _rand(0, (2, 9, 10, 3))
    w = _rand(1, (3, 3, 3, 5))
    b = _rand(2, (5,))
    for stride, pad, dil in [(1, 1, 1), (2, 1, 1), (2, 0, 2)]:
        ours = conv.conv2d({"w": w, "b": b}, jnp.asarray(x), stride, pad, dil)
        ref = F.conv2d(
            _nchw(x),
            torch.from_numpy(w.transpose(3, 2, 0, 1)),
            torch.from_numpy(b),
            stride,
            pad,
            dil,
        )
        np.testing.assert_allclose(ours, _nhwc(ref), rtol=1e-4, atol=1e-4)
    wt = _rand(3, (4, 4, 3, 2))  # [kh, kw, in, out]
    for stride, pad, out_pad, dil in [
        (2, 1, 1, 1),
        (2, 1, 0, 1),
        (3, 2, 1, 1),
        (2, 1, 1, 2),
    ]:
        ours = conv.conv_transpose2d(
            {"w": wt}, jnp.asarray(x), stride, pad, out_pad, dil
        )
        ref = F.conv_transpose2d(
            _nchw(x),
            torch.from_numpy(wt.transpose(2, 3, 0, 1)),
            None,
            stride,
            pad,
            out_pad,
            dilation=dil,
        )
        np.testing.assert_allclose(ours, _nhwc(ref), rtol=1e-4, atol=1e-4)


def test_pools_norms_match_torch():
    x = _rand(4, (2, 7, 9, 3))
    np.testing.assert_allclose(
        pool.max_pool(jnp.asarray(x), 3, 2, 1),
        _nhwc(F.max_pool2d(_nchw(x), 3, 2, 1)),
        rtol=1e-6,
    )
    np.testing.assert_allclose(
        pool.adaptive_avg_pool(jnp.asarray(x), (3, 4)),
        _nhwc(F.adaptive_avg_pool2d(_nchw(x), (3, 4))),
        rtol=1e-5,
        atol=1e-6,
    )
    # Gradient with ties (integer inputs): PyTorch routes it to the first maximum.
    xt = np.round(x)
    cot = _rand(7, (2, 4, 5, 3))
    grad = jax.jit(jax.grad(lambda v: jnp.sum(pool.max_pool(v, 3, 2, 1) * cot)))(
        jnp.asarray(xt)
    )
    xt_torch = _nchw(xt).requires_grad_(True)
    torch.sum(F.max_pool2d(xt_torch, 3, 2, 1) * _nchw(cot)).backward()
    np.testing.assert_allclose(grad, _nhwc(xt_torch.grad), rtol=1e-6, atol=1e-6)
    bn = torch.nn.BatchNorm2d(3)
    with torch.no_grad():
        bn.weight.copy_(torch.tensor([1.0, 2.0, -0.5]))
        bn.bias.copy_(torch.tensor([0.1, 0.0, 1.0]))
    params = {"scale": bn.weight.detach().numpy(), "bias": bn.bias.detach().numpy()}
    _, state = norm.batch_norm_init(3)
    for _ in range(2):  # two train steps: running stats compound
        y, state = norm.batch_norm(params, state, jnp.asarray(x), True)
        ref = bn.train()(_nchw(x))
        np.testing.assert_allclose(y, _nhwc(ref), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(state["mean"], bn.running_mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(state["var"], bn.running_var, rtol=1e-5)
    y_eval, _ = norm.batch_norm(params, state, jnp.asarray(x), False)
    np.testing.assert_allclose(y_eval, _nhwc(bn.eval()(_nchw(x))), rtol=1e-4, atol=1e-5)
    ln = torch.nn.LayerNorm(3)
    np.testing.assert_allclose(
        norm.layer_norm(norm.layer_norm_init(3), jnp.asarray(x)),
        ln(torch.from_numpy(x)).detach().numpy(),
        rtol=1e-4,
        atol=1e-5,
    )


def _numpy_init(init_fn, seed):
    """Our init's structure, values from NumPy (weights N(0, 1/fan_in), BN/bias
    U(0.5, 1.5)), fresh running statistics."""
    rng = np.random.default_rng(seed)
    params, state = jax.eval_shape(init_fn, jax.random.key(0, impl="rbg"))

    def fill(path, leaf):
        if jax.tree_util.keystr(path).endswith("['w']"):
            return (
                rng.standard_normal(leaf.shape) / np.sqrt(np.prod(leaf.shape[:-1]))
            ).astype(np.float32)
        return rng.uniform(0.5, 1.5, leaf.shape).astype(np.float32)

    params = jax.tree_util.tree_map_with_path(fill, params)
    state = jax.tree_util.tree_map_with_path(
        lambda p, a: (
            np.zeros(a.shape, np.float32)
            if "mean" in jax.tree_util.keystr(p)
            else np.ones(a.shape, np.float32)
        ),
        state,
    )
    return params, state


@pytest.mark.parametrize("stem,with_grad", [("imagenet", True), ("cifar", False)])
def test_resnet_encoder_decoder_match_torch_modules(stem, with_grad):
    """Forward (train and eval), running-stat updates and (imagenet stem) parameter
    gradients of the tiny encoder + decoder equal the PyTorch reference loaded with our
    weights."""
    cfg = resnet.ResNetConfig(stages=(2, 1), widths=(4, 6), stem=stem)
    size = 16 if stem == "imagenet" else 8
    params, state = _numpy_init(functools.partial(resnet.init, cfg=cfg), 1)
    dparams, dstate = _numpy_init(functools.partial(resnet.decoder_init, cfg=cfg), 2)
    transposed = torch_compat.resnet_decoder_transposed(cfg)
    enc, dec = tref.ResNetEncoder(cfg), tref.ResNetDecoder(cfg)
    _load(enc, torch_compat.to_state_dict(params, state))
    _load(dec, torch_compat.to_state_dict(dparams, dstate, transposed=transposed))
    x = np.random.default_rng(3).uniform(0, 1, (3, size, size, 3)).astype(np.float32)
    weight = _rand(5, (3, size, size, 3))

    def loss_fn(p, s):
        z, s_enc = resnet.apply(p["enc"], s["enc"], jnp.asarray(x), cfg, True)
        image, s_dec = resnet.decoder_apply(p["dec"], s["dec"], z, cfg, True)
        return jnp.sum(image * weight), (z, image, {"enc": s_enc, "dec": s_dec})

    both = ({"enc": params, "dec": dparams}, {"enc": state, "dec": dstate})
    if with_grad:
        step = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))
        (loss, (z, image, new_state)), grads = step(*both)
    else:
        loss, (z, image, new_state) = jax.jit(loss_fn)(*both)
    enc.train(), dec.train()
    z_ref = enc(_nchw(x))
    image_ref = dec(z_ref)
    loss_ref = torch.sum(image_ref * _nchw(weight))
    loss_ref.backward()
    np.testing.assert_allclose(z, _nhwc(z_ref), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(image, _nhwc(image_ref), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(loss, loss_ref.item(), rtol=1e-4)
    sd_state = torch_compat.to_state_dict(None, new_state["enc"])
    sd_state |= torch_compat.to_state_dict(None, new_state["dec"], prefix="dec.")
    torch_state = dict(enc.state_dict()) | {
        f"dec.{k}": v for k, v in dec.state_dict().items()
    }
    for key, value in sd_state.items():
        np.testing.assert_allclose(
            value, torch_state[key], rtol=1e-4, atol=1e-5, err_msg=key
        )
    if with_grad:
        grad_sd = torch_compat.to_state_dict(grads["enc"]) | torch_compat.to_state_dict(
            grads["dec"], prefix="dec.", transposed=transposed
        )
        torch_grads = {k: p.grad.numpy() for k, p in enc.named_parameters()} | {
            f"dec.{k}": p.grad.numpy() for k, p in dec.named_parameters()
        }
        assert set(grad_sd) == set(torch_grads)
        for key, value in grad_sd.items():
            scale = np.abs(torch_grads[key]).max() + 1e-6
            np.testing.assert_allclose(
                value / scale, torch_grads[key] / scale, atol=2e-4, err_msg=key
            )
    # Eval mode with the updated running statistics.
    z_eval, _ = jax.jit(functools.partial(resnet.apply, cfg=cfg, train=False))(
        params, new_state["enc"], jnp.asarray(x)
    )
    enc.eval()
    np.testing.assert_allclose(z_eval, _nhwc(enc(_nchw(x))), rtol=1e-4, atol=1e-4)


def test_state_dict_round_trip_and_errors():
    cfg = resnet.ResNetConfig(stages=(1, 1), widths=(4, 8))
    params, state = _numpy_init(functools.partial(resnet.decoder_init, cfg=cfg), 4)
    transposed = torch_compat.resnet_decoder_transposed(cfg)
    sd = torch_compat.to_state_dict(params, state, transposed=transposed)
    assert sd["layer2.0.upsample.0.weight"].shape == (8, 4, 1, 1)  # [in, out, kh, kw]
    assert sd["layer2.0.conv1.weight"].shape == (8, 8, 3, 3)
    back, back_state = torch_compat.from_state_dict(
        sd, params, state, transposed=transposed
    )
    for a, b in zip(
        jax.tree.leaves((params, state)),
        jax.tree.leaves((back, back_state)),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    from mpjax.errors import UserError

    with pytest.raises(UserError, match="head.bias"):
        torch_compat.from_state_dict(
            {k: v for k, v in sd.items() if k != "head.bias"},
            params,
            transposed=transposed,
        )


def test_transformer_matches_torch_multihead_attention():
    cfg = attention.TransformerConfig(
        dim=16,
        num_heads=4,
        num_layers=2,
        mlp_hidden=24,
        causal=True,
        pos_encoding="sinusoidal",
    )
    rng = np.random.default_rng(0)
    shapes = jax.eval_shape(
        functools.partial(attention.transformer_init, cfg=cfg),
        jax.random.key(0, impl="rbg"),
    )
    params = jax.tree.map(  # non-zero biases, non-unit LayerNorms
        lambda a: (0.5 * rng.standard_normal(a.shape)).astype(np.float32), shapes
    )
    model = tref.Transformer(cfg)
    _load(model, torch_compat.to_state_dict(params))
    x = _rand(6, (3, 7, 16))
    apply = jax.jit(jax.vmap(lambda s: attention.transformer_apply(params, s, cfg)))
    ours = apply(jnp.asarray(x))
    ref = model.eval()(torch.from_numpy(x)).detach().numpy()
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-4)


def test_torch_initialised_weights_load_into_our_encoder():
    """The reverse direction: a PyTorch ``state_dict`` (torch's own init, extra
    ``num_batches_tracked`` keys) loads into our trees; eval outputs agree."""
    cfg = resnet.ResNetConfig(stages=(1, 1), widths=(4, 8), stem="cifar")
    torch.manual_seed(0)
    enc = tref.ResNetEncoder(cfg)
    with torch.no_grad():  # non-trivial running statistics and BN affine parameters
        for module in enc.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 1.5)
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.5, 0.5)
    sd = {k: v.numpy() for k, v in enc.state_dict().items()}
    template = jax.eval_shape(
        functools.partial(resnet.init, cfg=cfg), jax.random.key(0, impl="rbg")
    )
    params, state = torch_compat.from_state_dict(sd, *template)
    x = np.random.default_rng(1).uniform(0, 1, (2, 8, 8, 3)).astype(np.float32)
    ours, _ = jax.jit(functools.partial(resnet.apply, cfg=cfg, train=False))(
        params, state, jnp.asarray(x)
    )
    np.testing.assert_allclose(ours, _nhwc(enc.eval()(_nchw(x))), rtol=1e-4, atol=1e-5)


def test_masked_mha_gradients_match_torch():
    """Causal MHA input and parameter gradients equal torch.nn.MultiheadAttention's."""
    dim, heads, length = 8, 2, 5
    rng = np.random.default_rng(3)
    params = {
        "in_proj": {
            "w": rng.standard_normal((dim, 3 * dim)).astype(np.float32) / 3,
            "b": rng.standard_normal(3 * dim).astype(np.float32),
        },
        "out_proj": {
            "w": rng.standard_normal((dim, dim)).astype(np.float32) / 3,
            "b": rng.standard_normal(dim).astype(np.float32),
        },
    }
    x = _rand(4, (length, dim))
    weight = _rand(5, (length, dim))

    @jax.jit
    def grads(params, x):
        def loss(p, v):
            return jnp.sum(attention.mha(p, v, heads, causal=True) * weight)

        return jax.grad(loss, argnums=(0, 1))(params, x)

    g_params, g_x = grads(params, jnp.asarray(x))
    mha = torch.nn.MultiheadAttention(dim, heads, batch_first=True)
    sd = torch_compat.to_state_dict({"attn": params})
    _load(mha, {k.removeprefix("attn."): v for k, v in sd.items()})
    xt = torch.from_numpy(x[None]).requires_grad_(True)
    mask = torch.triu(torch.ones(length, length, dtype=torch.bool), diagonal=1)
    out = mha(xt, xt, xt, attn_mask=mask, need_weights=False)[0]
    torch.sum(out * torch.from_numpy(weight[None])).backward()
    np.testing.assert_allclose(g_x, xt.grad[0].numpy(), rtol=1e-4, atol=1e-5)
    ours = {
        k.removeprefix("attn."): v
        for k, v in torch_compat.to_state_dict({"attn": g_params}).items()
    }
    for name, p in mha.named_parameters():
        np.testing.assert_allclose(
            ours[name], p.grad.numpy(), rtol=1e-4, atol=1e-5, err_msg=name
        )


def test_load_resnet_encoder_from_npz(tmp_path):
    """A torchvision-keyed 4-stage state_dict (.npz) loads into a 2-stage encoder
    (deeper stages and fc ignored); a missing file or key is a UserError."""
    from mpjax.errors import UserError
    from mpjax.io import atomic_save_npz

    full = resnet.ResNetConfig(stages=(1, 1, 1, 1), widths=(4, 8, 8, 8))
    sd = {k: v.numpy() for k, v in tref.ResNetEncoder(full).state_dict().items()}
    sd |= {"fc.weight": np.zeros((10, 8), np.float32), "fc.bias": np.zeros(10)}
    atomic_save_npz(tmp_path / "r.npz", **sd)
    two = resnet.ResNetConfig(stages=(1, 1, 1, 1), widths=(4, 8, 8, 8), num_stages=2)
    params, state = torch_compat.load_resnet_encoder(tmp_path / "r.npz", two)
    np.testing.assert_array_equal(
        params["layer2"]["0"]["conv1"]["w"],
        sd["layer2.0.conv1.weight"].transpose(2, 3, 1, 0),
    )
    np.testing.assert_array_equal(state["bn1"]["var"], sd["bn1.running_var"])
    assert "layer3" not in params
    with pytest.raises(UserError, match="not found"):
        torch_compat.load_resnet_encoder(tmp_path / "missing.npz", two)
    del sd["layer1.0.bn2.running_mean"]
    atomic_save_npz(tmp_path / "bad.npz", **sd)
    with pytest.raises(UserError, match="layer1.0.bn2.running_mean"):
        torch_compat.load_resnet_encoder(tmp_path / "bad.npz", two)
