"""ResNet encoder / mirrored decoder: shape contracts and float64 NumPy parity."""

import functools

import jax
import jax.numpy as jnp
import nn_np_reference as ref_np
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.nn import resnet

TINY = resnet.ResNetConfig(stages=(2, 1), widths=(4, 6), num_stages=2)
# Shared jitted entry points: tests reuse one compile per (cfg, train, shape).
APPLY = jax.jit(resnet.apply, static_argnames=("cfg", "train"))
DECODE = jax.jit(resnet.decoder_apply, static_argnames=("cfg", "train", "logits"))
BATCH = np.random.default_rng(3).uniform(0, 1, (32, 16, 16, 3)).astype(np.float32)


def _key(seed):
    return jax.random.key(seed, impl="rbg")


def _shapes(fn, *args):
    return jax.tree.map(lambda a: a.shape, jax.eval_shape(fn, *args))


@pytest.mark.parametrize(
    "cfg,size,latent",
    [
        (resnet.ResNetConfig(), 64, (8, 8, 128)),  # reference predictive coder
        (resnet.ResNetConfig(num_stages=4), 64, (2, 2, 512)),  # full ResNet-18 trunk
        (
            resnet.ResNetConfig(num_stages=3, stem="cifar", in_channels=1),
            32,
            (8, 8, 256),
        ),
    ],
)
def test_encoder_decoder_shape_contracts(cfg, size, latent):
    key = jax.random.key(0)
    params, state = jax.eval_shape(functools.partial(resnet.init, cfg=cfg), key)
    images = jax.ShapeDtypeStruct((3, size, size, cfg.in_channels), jnp.float32)
    for train in (True, False):
        z, new_state = jax.eval_shape(
            functools.partial(resnet.apply, cfg=cfg, train=train), params, state, images
        )
        assert z.shape == (3, *latent)
        assert jax.tree.map(lambda a: a.shape, new_state) == jax.tree.map(
            lambda a: a.shape, state
        )
    assert resnet.latent_shape(cfg, size, size) == latent
    dec_params, dec_state = jax.eval_shape(
        functools.partial(resnet.decoder_init, cfg=cfg), key
    )
    image, _ = jax.eval_shape(
        functools.partial(resnet.decoder_apply, cfg=cfg, train=True),
        dec_params,
        dec_state,
        z,
    )
    assert image.shape == images.shape


def test_resnet18_parameter_count_matches_torchvision_trunk():
    cfg = resnet.ResNetConfig(num_stages=4)
    params, state = jax.eval_shape(functools.partial(resnet.init, cfg=cfg), _key(0))
    count = sum(np.prod(a.shape) for a in jax.tree.leaves(params))
    # torchvision resnet18: 11,689,512 parameters, minus fc (512 * 1000 + 1000).
    assert count == 11_689_512 - 513_000
    assert params["layer2"]["0"]["downsample"]["conv"]["w"].shape == (1, 1, 64, 128)
    assert "downsample" not in params["layer1"]["0"]
    assert state["layer4"]["1"]["bn2"]["var"].shape == (512,)


def test_bad_image_size_and_config_raise_user_error():
    with pytest.raises(UserError, match="multiple of 8"):
        resnet.latent_shape(resnet.ResNetConfig(), 60, 64)
    with pytest.raises(UserError, match="num_stages"):
        resnet.ResNetConfig(num_stages=5)
    with pytest.raises(UserError, match="stem"):
        resnet.ResNetConfig(stem="vit")


def _numpy_filled(init_fn, seed):
    """``(params, state)`` with init's structure, filled by NumPy (no RNG compiles):
    weights ``N(0, 1/fan_in)``, BN/bias parameters ``U(0.5, 1.5)``, fresh running
    stats."""
    rng = np.random.default_rng(seed)
    params, state = jax.eval_shape(init_fn, _key(seed))

    def fill(path, leaf):
        name = jax.tree_util.keystr(path)
        if name.endswith("['w']"):
            fan_in = int(np.prod(leaf.shape[:-1]))
            values = rng.standard_normal(leaf.shape) / np.sqrt(fan_in)
        else:
            values = rng.uniform(0.5, 1.5, leaf.shape)
        return jnp.asarray(values, jnp.float32)

    params = jax.tree_util.tree_map_with_path(fill, params)
    state = jax.tree_util.tree_map_with_path(
        lambda p, a: (
            jnp.zeros(a.shape)
            if "mean" in jax.tree_util.keystr(p)
            else jnp.ones(a.shape)
        ),
        state,
    )
    return params, state


@pytest.fixture(scope="module")
def tiny_model():
    enc = _numpy_filled(functools.partial(resnet.init, cfg=TINY), 1)
    dec = _numpy_filled(functools.partial(resnet.decoder_init, cfg=TINY), 2)
    return enc, dec


def _f64(tree):
    return jax.tree.map(lambda a: np.asarray(a, np.float64), tree)


def test_encoder_and_decoder_match_numpy_reference(tiny_model):
    (params, state), (dec_params, dec_state) = tiny_model
    x = BATCH.astype(np.float64)
    z, new_state = APPLY(params, state, jnp.asarray(BATCH), cfg=TINY, train=True)
    z_ref = ref_np.resnet_encoder(_f64(params), x, TINY.stages)
    assert z.shape == z_ref.shape == (32, 2, 2, 6)
    np.testing.assert_allclose(z, z_ref, rtol=1e-3, atol=1e-4)
    # Running statistics moved towards the batch statistics of the stem BN.
    stem = ref_np.conv2d(x, np.asarray(params["conv1"]["w"], np.float64), None, 2, 3)
    np.testing.assert_allclose(
        new_state["bn1"]["mean"], 0.1 * stem.mean(axis=(0, 1, 2)), rtol=1e-4, atol=1e-6
    )
    image, _ = DECODE(dec_params, dec_state, z, cfg=TINY, train=True)
    image_ref = ref_np.resnet_decoder(
        _f64(dec_params), np.asarray(z, np.float64), TINY.stages
    )
    assert image.shape == x.shape
    np.testing.assert_allclose(image, image_ref, rtol=1e-3, atol=1e-4)
    assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0


def test_eval_mode_uses_running_stats_and_matches_train_after_warmup(tiny_model):
    """BN train/eval consistency: running stats follow a fixed batch, so after warm-up
    eval-mode output equals train-mode output on that batch; eval leaves state as is."""
    (params, state), _ = tiny_model
    x = jnp.asarray(BATCH)
    z_eval0, same = APPLY(params, state, x, cfg=TINY, train=False)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), same, state))
    z_train, running = APPLY(params, state, x, cfg=TINY, train=True)
    for _ in range(100):  # momentum 0.1: 0.9 ** 100 ~ 3e-5 of the init remains
        _, running = APPLY(params, running, x, cfg=TINY, train=True)
    z_eval, _ = APPLY(params, running, x, cfg=TINY, train=False)
    # Unbiased vs biased variance differ by n/(n-1) <= 128/127 (deepest BN: n=128).
    np.testing.assert_allclose(z_eval, z_train, rtol=2e-2, atol=2e-2)
    assert float(jnp.max(jnp.abs(z_eval0 - z_train))) > 0.1


def test_tiny_autoencoder_learns_under_jit_grad():
    """jit(grad) through encoder and decoder in train mode (cifar stem: the cheapest
    compile; the max-pool gradient is tested in test_nn_pool): every gradient leaf
    is finite and non-zero, and 40 Adam steps on 8 fixed smooth images cut the
    reconstruction MSE by >= 4x (measured: 0.143 -> 0.005)."""
    from mpjax import optim

    cfg = resnet.ResNetConfig(stages=(1, 1), widths=(4, 6), stem="cifar")
    enc, enc_state = _numpy_filled(functools.partial(resnet.init, cfg=cfg), 5)
    dec, dec_state = _numpy_filled(functools.partial(resnet.decoder_init, cfg=cfg), 6)
    rng = np.random.default_rng(9)
    ramp = np.linspace(0, 1, 8)
    colours = rng.uniform(0.1, 0.9, (8, 1, 1, 3))
    x = colours * (0.7 + 0.3 * ramp[None, :, None, None] * ramp[None, None, :, None])
    x = jnp.asarray(x, jnp.float32)

    def loss_fn(params, states):
        z, enc_s = resnet.apply(params["enc"], states["enc"], x, cfg, train=True)
        image, dec_s = resnet.decoder_apply(params["dec"], states["dec"], z, cfg, True)
        return jnp.mean(jnp.square(image - x)), {"enc": enc_s, "dec": dec_s}

    opt = optim.adam(1e-2)

    def step(carry, _):
        params, states, opt_state = carry
        (loss, states), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, states
        )
        updates, opt_state = opt.update(grads, opt_state, params)
        leaves = jax.tree.leaves(grads)
        ok = jnp.stack([jnp.all(jnp.isfinite(g)) & jnp.any(g != 0) for g in leaves])
        return (optim.apply_updates(params, updates), states, opt_state), (loss, ok)

    params = {"enc": enc, "dec": dec}
    states = {"enc": enc_state, "dec": dec_state}
    run = jax.jit(lambda c: jax.lax.scan(step, c, None, length=40))
    _, (losses, ok) = run((params, states, opt.init(params)))
    assert bool(jnp.all(ok[0])), "a gradient leaf is zero or non-finite"
    assert float(losses[-1]) < float(losses[0]) / 4, losses


def test_bfloat16_activations_follow_float32(tiny_model):
    """bf16 images through f32 parameters: outputs stay bf16 (BN statistics in f32)
    and close to the f32 forward (same batch as the eval test: that compile is reused).
    """
    (params, state), _ = tiny_model
    x = jnp.asarray(BATCH)
    z32, _ = APPLY(params, state, x, cfg=TINY, train=False)
    z16, _ = APPLY(params, state, x.astype(jnp.bfloat16), cfg=TINY, train=False)
    assert z16.dtype == jnp.bfloat16
    np.testing.assert_allclose(np.asarray(z16, np.float32), z32, rtol=0.1, atol=0.1)


def test_default_init_statistics_match_torchvision():
    """One-flat-draw init: every conv kernel is N(0, 2 / (kh kw out)) (torchvision's
    kaiming_normal fan_out), leaves are independent, BN starts at scale 1 / bias 0."""
    cfg = resnet.ResNetConfig()
    params, state = jax.jit(resnet.init, static_argnums=1)(_key(7), cfg)
    flat = {
        jax.tree_util.keystr(p): np.asarray(v)
        for p, v in jax.tree_util.tree_flatten_with_path(params)[0]
    }
    convs = {k: v for k, v in flat.items() if k.endswith("['w']")}
    assert len(convs) == 1 + 2 * 4 + 1  # stem, 4 blocks x 2 convs, 1 downsample
    for name, w in convs.items():
        kh, kw, _, out = w.shape
        np.testing.assert_allclose(
            w.std(), np.sqrt(2 / (kh * kw * out)), rtol=0.1, err_msg=name
        )
        assert abs(w.mean()) < 0.1 * w.std(), name
    a = convs["['layer1']['0']['conv1']['w']"].ravel()
    b = convs["['layer1']['1']['conv1']['w']"].ravel()
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.05
    for name, v in flat.items():
        if "bn" in name:
            np.testing.assert_array_equal(v, 1.0 if "scale" in name else 0.0)
    assert float(state["layer2"]["0"]["downsample"]["bn"]["var"][0]) == 1.0
