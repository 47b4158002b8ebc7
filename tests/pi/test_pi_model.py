"""The five PI cells and the model vs a float64 NumPy reference of the paper's
equations."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.motion.place_cells import place_cell_centres
from mpjax.pi import model
from mpjax.pi.cells import PIState, cell_step
from mpjax.pi.model import VARIANTS, PIConfig

CFG = PIConfig(n_hidden=24, n_place=36)
T = 12


def reference_apply(params, hp, velocity, start_code):
    """Paper eqs. (amrsnn1-4) and the rate RNN, float64, written per variant."""
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    f = {k: float(getattr(hp, k)) for k in model.SCALAR_HPARAMS}
    w_in, w_rec = p["recurrent"]["w_in"], p["recurrent"]["w_rec"]
    thr = p["recurrent"]["threshold"]
    g = start_code.astype(np.float64) @ p["encoder"]["w"]
    v_mem = np.zeros_like(g)
    latents, membranes, outputs = [g], [], []
    for t in range(velocity.shape[0]):
        drive = velocity[t] @ w_in + g @ w_rec
        v_mem = f["tau_s"] * v_mem + (1 - f["tau_s"]) * drive
        if f["spiking"] == 0:  # rate
            s = np.maximum(v_mem, 0)
        elif f["analog"] == 0:  # binary spikes
            s = (v_mem >= thr).astype(np.float64)
        else:  # analog amplitude clip(V, 0, 1)
            s = np.where(v_mem >= thr, np.clip(v_mem, 0, 1), 0.0)
        g = f["alpha"] * g + (1 - f["alpha"]) * s
        latents.append(g)
        membranes.append(v_mem)
        outputs.append(s)
    latents = np.stack(latents)
    return (
        latents[1:] @ p["decoder"]["w"],
        latents,
        np.stack(membranes),
        np.stack(outputs),
    )


def _inputs(seed=0, cfg=CFG):
    rng = np.random.default_rng(seed)
    velocity = rng.normal(0, 0.03, (T, 2)).astype(np.float32)
    code = rng.dirichlet(np.ones(cfg.n_place)).astype(np.float32)
    return velocity, code


def _params(variant, cfg=CFG, **over):
    hp = model.hparams_for_variant(variant, cfg, **over)
    params = model.init(jax.random.key(1), cfg, hp)
    # larger weights so spikes really happen in a short sequence
    params["encoder"]["w"] = params["encoder"]["w"] * 8.0
    params["recurrent"]["w_in"] = params["recurrent"]["w_in"] * 10.0
    return hp, params


apply = jax.jit(model.apply, static_argnums=2)


@pytest.mark.parametrize("variant", VARIANTS)
def test_apply_matches_float64_reference(variant):
    velocity, code = _inputs()
    hp, params = _params(variant)
    out = apply(params, hp, CFG, jnp.asarray(velocity), jnp.asarray(code))
    logits, latent, membrane, spikes = reference_apply(params, hp, velocity, code)
    np.testing.assert_allclose(out.membrane, membrane, atol=2e-5, rtol=1e-4)
    np.testing.assert_allclose(out.spikes, spikes, atol=2e-5, rtol=1e-4)
    np.testing.assert_allclose(out.latent, latent, atol=2e-5, rtol=1e-4)
    np.testing.assert_allclose(out.logits, logits, atol=1e-4, rtol=1e-4)
    if variant != "rate":
        assert 0.05 < np.mean(spikes > 0) < 0.95, "test inputs should make spikes"
    if variant in ("spike", "spike-lt"):
        assert set(np.unique(np.asarray(out.spikes))) <= {0.0, 1.0}


def test_rate_variant_is_the_relu_rnn():
    velocity, code = _inputs(3)
    hp, params = _params("rate")
    out = apply(params, hp, CFG, jnp.asarray(velocity), jnp.asarray(code))
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    g = code @ p["encoder"]["w"]
    for t in range(T):
        g = np.maximum(
            velocity[t] @ p["recurrent"]["w_in"] + g @ p["recurrent"]["w_rec"], 0
        )
        np.testing.assert_allclose(out.latent[t + 1], g, atol=2e-5, rtol=1e-4)


def test_cell_step_is_a_module_level_step():
    hp, params = _params("brain")
    cell = model.cell_params(params, hp)
    state = PIState(jnp.zeros(CFG.n_hidden), jnp.ones(CFG.n_hidden) * 0.2)
    new, (membrane, spikes, latent) = cell_step(
        state, jnp.ones(CFG.n_hidden), cell, "arctan"
    )
    np.testing.assert_allclose(new.latent, latent)
    np.testing.assert_allclose(new.membrane, membrane)


@jax.jit
def _loss_grad(params, hp, velocity, code, target):
    cfg = PIConfig(n_hidden=params["decoder"]["w"].shape[0], n_place=target.shape[-1])

    def loss(p):
        out = model.apply(p, hp, cfg, velocity, code)
        logp = jax.nn.log_softmax(out.logits)
        return -jnp.sum(jnp.where(jnp.isfinite(logp), target * logp, 0.0))

    return jax.grad(loss)(params)


def _grads(variant, cfg=CFG, **over):
    velocity, code = _inputs(1, cfg)
    hp, params = _params(variant, cfg, **over)
    target = jax.nn.softmax(
        jnp.asarray(np.random.default_rng(2).normal(size=(T, cfg.n_place)))
    )
    return (
        hp,
        params,
        _loss_grad(params, hp, jnp.asarray(velocity), jnp.asarray(code), target),
    )


@pytest.mark.parametrize("variant", VARIANTS)
def test_threshold_learns_only_where_learnable(variant):
    hp, _, grads = _grads(variant)
    g_thr = np.asarray(grads["recurrent"]["threshold"])
    if variant in ("spike-lt", "brain"):
        assert np.abs(g_thr).max() > 0
    else:
        assert np.all(g_thr == 0)
    # every variant passes gradient into the recurrent and input weights (surrogate)
    assert np.abs(np.asarray(grads["recurrent"]["w_rec"])).max() > 0
    assert np.abs(np.asarray(grads["recurrent"]["w_in"])).max() > 0


def test_padded_units_and_cells_are_inert():
    cfg = CFG  # same shapes as the other tests: the compiled programs are shared
    h_mask = np.r_[np.ones(18), np.zeros(6)].astype(np.float32)
    p_mask = np.r_[np.ones(25), np.zeros(11)].astype(np.float32)
    hp, params, grads = _grads("brain", cfg, hidden_mask=h_mask, place_mask=p_mask)
    pad_h, pad_p = h_mask == 0, p_mask == 0
    for path, g in jax.tree_util.tree_flatten_with_path(grads)[0]:
        assert np.all(np.isfinite(np.asarray(g))), path
    assert np.all(np.asarray(params["decoder"]["w"])[:, pad_p] == 0)
    assert np.all(np.asarray(grads["decoder"]["w"])[pad_h] == 0)
    assert np.all(np.asarray(grads["decoder"]["w"])[:, pad_p] == 0)
    assert np.all(np.asarray(grads["recurrent"]["w_rec"])[pad_h] == 0)
    assert np.all(np.asarray(grads["recurrent"]["w_rec"])[:, pad_h] == 0)
    assert np.all(np.asarray(grads["recurrent"]["w_in"])[:, pad_h] == 0)
    assert np.all(np.asarray(grads["recurrent"]["threshold"])[pad_h] == 0)
    velocity, code = _inputs(1, cfg)
    out = apply(params, hp, cfg, jnp.asarray(velocity), jnp.asarray(code))
    assert np.all(np.asarray(out.latent)[:, pad_h] == 0)
    assert np.all(np.asarray(out.membrane)[:, pad_h] == 0)
    assert np.all(np.isneginf(np.asarray(out.logits)[:, pad_p]))


def test_shapes_and_variant_defaults():
    hp = model.hparams_for_variant("brain", CFG)
    params = model.init(jax.random.key(0), CFG, hp)
    out = jax.eval_shape(
        lambda p: model.apply(p, hp, CFG, jnp.zeros((T, 2)), jnp.zeros(36)), params
    )
    assert out.logits.shape == (T, 36) and out.latent.shape == (T + 1, 24)
    assert out.membrane.shape == out.spikes.shape == (T, 24)
    rate, brain = (model.hparams_for_variant(v, CFG) for v in ("rate", "brain"))
    assert (float(rate.learning_rate), float(rate.weight_decay)) == pytest.approx(
        (1e-4, 1e-4)
    )
    assert (float(brain.learning_rate), float(brain.weight_decay)) == pytest.approx(
        (1e-3, 1e-3)
    )
    assert all(isinstance(leaf, jax.Array) for leaf in hp)
    with pytest.raises(UserError, match="unknown variant"):
        model.hparams_for_variant("lstm", CFG)
    with pytest.raises(UserError, match="alpha"):
        model.hparams_for_variant("brain", CFG, alpha=1.5)
    for bad, match in [
        ({"gradient": "pallas"}, "gradient must be one of fused, autodiff"),
        ({"loss_reduction": "online"}, "loss_reduction must be one of"),
    ]:
        with pytest.raises(UserError, match=match):
            model.validate_config(dataclasses.replace(CFG, **bad))


def test_auto_resolves_on_the_host_by_backend_and_arena():
    """ "auto" is made concrete once, on the host: the window loss on a GPU, the
    separate one elsewhere and over an arena finer than the window was sized for. A
    named setting is kept, and a named window over a smaller arena is a clear
    error."""
    cfg = model.PIConfig()
    assert model.resolve(cfg, "cpu").loss_reduction == "separate"
    assert model.resolve(cfg, "gpu").loss_reduction == "window"
    assert model.resolve(cfg, "gpu", 2.0).loss_reduction == "window"  # coarser
    assert model.resolve(cfg, "gpu", 1.0).loss_reduction == "separate"
    named = dataclasses.replace(cfg, loss_reduction="separate")
    assert model.resolve(named, "gpu") == named
    window = dataclasses.replace(cfg, loss_reduction="window")
    assert model.resolve(window, "cpu") == window
    with pytest.raises(UserError, match="arena_size is 1.0 m"):
        model.resolve(window, "gpu", 1.0)


def test_random_place_layout_resolves_to_the_separate_loss():
    """The window loss needs the lattice's geometry: with random centres "auto" runs
    "separate" everywhere and a named window is a clear error."""
    cfg = model.PIConfig(place_layout="random")
    assert model.resolve(cfg, "gpu").loss_reduction == "separate"
    assert cfg.place_cell_config().layout == "random"
    with pytest.raises(UserError, match="place_layout"):
        model.resolve(dataclasses.replace(cfg, loss_reduction="window"), "gpu")


def test_place_seed_draws_the_random_centres():
    """``place_seed`` is the random layout's seed: the model's centres are those of
    :func:`place_cell_centres` with that seed, another seed draws others, and the
    lattice ignores it."""
    cfg = model.PIConfig(n_place=144, place_layout="random", place_seed=5)
    centres = np.asarray(model.hparams_for_variant("rate", cfg, 2.2).centres)
    expected = place_cell_centres(
        dataclasses.replace(cfg.place_cell_config(2.2), layout_seed=5)
    )
    np.testing.assert_array_equal(centres, np.asarray(expected))
    other_cfg = dataclasses.replace(cfg, place_seed=6)
    other = model.hparams_for_variant("rate", other_cfg, 2.2)
    assert not np.allclose(np.asarray(other.centres), centres)
    lattice = [
        model.hparams_for_variant("rate", PIConfig(n_place=144, place_seed=s)).centres
        for s in (0, 5)
    ]
    np.testing.assert_array_equal(lattice[0], lattice[1])


def test_uniform_init_has_the_normal_init_stds():
    cfg = PIConfig(n_hidden=256, n_place=144, recurrent_scale=1 / np.sqrt(3))
    hp = model.hparams_for_variant("rate", cfg)
    uniform = dataclasses.replace(cfg, init_distribution="uniform")
    model.validate_config(uniform)
    w = {c: model.init(jax.random.key(0), c, hp) for c in (cfg, uniform)}
    for part, name in (("recurrent", "w_rec"), ("encoder", "w"), ("decoder", "w")):
        a, b = (np.asarray(w[c][part][name]) for c in (cfg, uniform))
        np.testing.assert_allclose(b.std(), a.std(), rtol=0.02)
        assert np.max(np.abs(b)) <= np.sqrt(3) * b.std() * 1.01  # bounded: uniform
        assert np.max(np.abs(a)) > 2.5 * a.std()  # normal tails
    with pytest.raises(UserError, match="'laplace'"):
        model.validate_config(dataclasses.replace(cfg, init_distribution="laplace"))


def test_random_layout_takes_any_cell_count():
    """Random centres need no square count (512, Sorscher et al.'s): they lie in the
    arena, one training step on them is finite, and the lattice still rejects 512."""
    from mpjax.motion import TrajectoryConfig, sample_trajectories
    from mpjax.pi.step import loss_fn

    cfg = model.PIConfig(n_hidden=8, n_place=512, place_layout="random")
    model.validate_config(cfg)
    hp = model.hparams_for_variant("rate", cfg, 2.2)
    centres = np.asarray(hp.centres)
    assert centres.shape == (512, 2) and np.abs(centres).max() <= 1.1
    traj_cfg = TrajectoryConfig(arena_size=2.2, n_steps=5)
    traj = sample_trajectories(jax.random.key(1), traj_cfg, 3)
    params = model.init(jax.random.key(0), cfg, hp)
    loss, aux = jax.jit(loss_fn, static_argnums=2)(
        params, hp, model.resolve(cfg, "cpu", 2.2), traj
    )
    assert np.isfinite(float(loss)) and aux["logits"].shape == (3, 5, 512)
    with pytest.raises(UserError, match="perfect square on the lattice"):
        model.validate_config(dataclasses.replace(cfg, place_layout="lattice"))
