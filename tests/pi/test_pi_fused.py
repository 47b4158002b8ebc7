"""The fused training path (hand-written VJPs) equals JAX autodiff of the plain model.

Everything runs in float64 so that the comparison is exact up to summation order (a
spike flips only if the membrane sits within rounding of its threshold).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.motion import TrajectoryConfig, sample_trajectories
from mpjax.motion.place_cells import PlaceCellConfig, encode, place_cell_centres
from mpjax.pi import fused, model, step
from mpjax.pi.loss import cross_entropy
from mpjax.pi.model import VARIANTS, PIConfig

FUSED = PIConfig(n_hidden=16, n_place=25, gradient="fused", loss_reduction="separate")
AUTODIFF = dataclasses.replace(FUSED, gradient="autodiff")
T, B = 9, 6


def _setup(variant, padded=False):
    over = {}
    if padded:  # 12 real units of 16, 16 real cells of 25 on their own 4 x 4 lattice
        over["hidden_mask"] = np.r_[np.ones(12), np.zeros(4)]
        centres = np.zeros((25, 2))
        centres[:16] = np.asarray(place_cell_centres(PlaceCellConfig(n_place=16)))
        over["place_mask"] = np.r_[np.ones(16), np.zeros(9)]
        over["centres"] = centres
    hp = model.hparams_for_variant(variant, FUSED, **over)
    hp = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), hp)
    params = model.init(jax.random.key(3), FUSED, hp)
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), params)
    params["encoder"]["w"] = params["encoder"]["w"] * 8.0  # make spikes happen
    params["recurrent"]["w_in"] = params["recurrent"]["w_in"] * 10.0
    traj = sample_trajectories(jax.random.key(4), TrajectoryConfig(n_steps=T), B)
    traj = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), traj)
    return hp, params, traj


def _close(a, b, rtol=1e-9):
    for x, y in zip(
        jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True
    ):
        x, y = np.asarray(x), np.asarray(y)
        scale = max(np.max(np.abs(y)), 1e-12)
        assert np.max(np.abs(x - y)) <= rtol * scale, (np.max(np.abs(x - y)), scale)


CASES = [(v, False) for v in VARIANTS] + [("rate", True), ("brain", True)]


def _equations(jaxpr):
    """Every equation of ``jaxpr`` and of the jaxprs nested in it (scan bodies, pjit,
    custom_vjp, ...)."""
    from jax._src import core

    for eqn in jaxpr.eqns:
        yield eqn
        for inner in core.jaxprs_in_params(eqn.params):
            yield from _equations(inner)


def _scan_carries(fn, *args):
    """The carry counts of every scan in ``fn``'s jaxpr, sorted."""
    jaxpr = jax.make_jaxpr(fn)(*args).jaxpr
    return sorted(
        e.params["num_carry"] for e in _equations(jaxpr) if e.primitive.name == "scan"
    )


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def test_fused_loss_and_gradients_equal_autodiff():
    """Every variant dense, rate and brain padded: all seven configurations (the
    variants are data) in ONE vmapped call per gradient path."""
    with jax.enable_x64(True):
        setups = [_setup(variant, padded) for variant, padded in CASES]
        traj = setups[0][2]
        hps = _stack([hp for hp, _, _ in setups])
        params = _stack([p for _, p, _ in setups])

        def loss(params, hp, cfg):
            return step.loss_fn(params, hp, cfg, traj)[0]

        def grads(cfg):
            value_and_grad = jax.value_and_grad(loss, argnums=(0, 1))
            return jax.jit(jax.vmap(lambda p, h: value_and_grad(p, h, cfg)))(
                params, hps
            )

        value_f, (grads_f, hgrads_f) = grads(FUSED)
        value_a, (grads_a, hgrads_a) = grads(AUTODIFF)
        np.testing.assert_allclose(value_f, value_a, rtol=1e-12)
        # the code on each position's window of cells (gathered forward, scattered
        # backward), each config's own lattice
        window = dataclasses.replace(FUSED, loss_reduction="window")
        value_w, (grads_w, _) = grads(window)
        np.testing.assert_allclose(value_w, value_a, rtol=1e-12)
        _close(grads_w, grads_a)
        # the unrolled scan (each step behind an optimization barrier)
        unrolled = dataclasses.replace(FUSED, unroll=3)
        value_u, (grads_u, hgrads_u) = grads(unrolled)
        np.testing.assert_allclose(value_u, value_a, rtol=1e-12)
        _close(grads_u, grads_a)
        _close((hgrads_u.alpha, hgrads_u.tau_s), (hgrads_a.alpha, hgrads_a.tau_s))
        for i, (variant, padded) in enumerate(CASES):
            case = f"{variant} {'padded' if padded else 'dense'}"
            pick = functools.partial(jax.tree_util.tree_map, lambda x, i=i: x[i])
            g_f, g_a = pick(grads_f), pick(grads_a)
            _close(g_f, g_a)
            for name in ("alpha", "tau_s"):  # continuous hparams: exact gradients
                _close(getattr(pick(hgrads_f), name), getattr(pick(hgrads_a), name))
            assert float(jnp.abs(g_a["recurrent"]["w_rec"]).max()) > 0, case
            if padded:  # padded units and cells: exactly zero gradient
                assert not np.any(np.asarray(g_f["recurrent"]["w_rec"])[12:]), case
                assert not np.any(np.asarray(g_f["decoder"]["w"])[:, 16:]), case


@pytest.mark.parametrize("variant", ["rate", "brain"])
def test_all_outputs_get_the_right_cotangents(variant):
    """A loss over every output (membrane, spikes, latent, logits), batched and
    vmapped per example: both equal autodiff."""
    with jax.enable_x64(True):
        hp, params, traj = _setup(variant)
        start = step.batch_targets(hp, FUSED, traj.position[:, 0])
        weights = [
            jax.random.normal(jax.random.key(10 + i), shape, jnp.float64)
            for i, shape in enumerate([(B, T, 16), (B, T, 16), (B, T + 1, 16)])
        ]

        def loss(params, cfg, batched):
            if batched:
                out = model.apply(params, hp, cfg, traj.velocity, start)
            else:
                out = jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
                    params, hp, cfg, traj.velocity, start
                )
            terms = [out.membrane, out.spikes, out.latent]
            value = sum(jnp.sum(w * x) for w, x in zip(weights, terms, strict=True))
            return value + jnp.sum(jnp.tanh(out.logits))

        grad = jax.jit(jax.grad(loss), static_argnums=(1, 2))
        ref = grad(params, AUTODIFF, True)
        _close(grad(params, FUSED, True), ref)
        _close(grad(params, FUSED, False), ref)
        unrolled = dataclasses.replace(FUSED, unroll=3)
        _close(grad(params, unrolled, True), ref)


def test_leak_gradients_only_when_the_leak_factors_are_differentiated():
    """The fused backward computes the ``tau_s``/``alpha`` gradients (two of its
    five carries, and the rebuilt drives) only when the hparams are differentiated:
    the training step, which differentiates the params only, runs three carries,
    and the params' gradients are the same either way."""
    with jax.enable_x64(True):
        hp, params, traj = _setup("brain", padded=True)
        start = step.batch_targets(hp, FUSED, traj.position[:, 0])
        cfg = dataclasses.replace(FUSED, unroll=3)
        weights = jax.random.normal(jax.random.key(5), (B, T + 1, 16), jnp.float64)

        def loss(params, hp):
            out = model.apply(params, hp, cfg, traj.velocity, start)
            return jnp.sum(weights * out.latent) + jnp.sum(out.membrane**2)

        both = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, hp)
        _close(jax.jit(jax.grad(loss))(params, hp), both[0])
        assert float(jnp.max(jnp.abs(both[1].alpha))) > 0
        assert float(jnp.max(jnp.abs(both[1].tau_s))) > 0
        # forward (membrane, latent), then the backward's carries
        assert _scan_carries(lambda p: jax.grad(loss)(p, hp), params) == [2, 3]
        assert _scan_carries(jax.grad(loss, argnums=(0, 1)), params, hp) == [2, 5]
        state = step.init_train_state(jax.random.key(6), cfg, hp)
        carries = _scan_carries(
            lambda s: step.update_on_batch(s, hp, cfg, traj)[1], state
        )
        assert carries == [2, 3]


@pytest.mark.parametrize("reduction", ["separate", "window"])
@pytest.mark.parametrize("nonnegative", ["clip", "shift"])
def test_place_cross_entropy_matches_materialised_targets(nonnegative, reduction):
    with jax.enable_x64(True):
        if reduction == "window":  # 5 x 5, padded
            cfg = PlaceCellConfig(n_place=25, nonnegative=nonnegative)
            real = np.asarray(place_cell_centres(cfg), np.float64)
            centres = jnp.asarray(np.r_[real, np.full((11, 2), 1e3)])
            mask = jnp.asarray(np.r_[np.ones(25), np.zeros(11)], jnp.float64)
        else:  # any 30 of a 6 x 6 lattice
            cfg = PlaceCellConfig(n_place=36, nonnegative=nonnegative)
            centres = jnp.asarray(place_cell_centres(cfg), jnp.float64)
            mask = jnp.asarray(np.r_[np.ones(30), np.zeros(6)], jnp.float64)
        n_real = int(mask.sum())
        rng = np.random.default_rng(0)
        position = jnp.asarray(rng.uniform(-0.6, 0.6, (4, 5, 2)))
        logits = jnp.asarray(rng.normal(0, 3, (4, 5, 36)))
        logits = jnp.where(mask > 0, logits, -jnp.inf)

        def reference(z):
            return cross_entropy(z, encode(position, centres, cfg, mask), mask)

        def fast(z):
            return fused.place_cross_entropy(z, position, centres, mask, cfg, reduction)

        np.testing.assert_allclose(fast(logits), reference(logits), rtol=1e-12)
        # the dense backward rebuilds its code from inputs behind a barrier (the
        # "shift" code has no window and reduces as "separate")
        backward = str(jax.make_jaxpr(jax.grad(fast))(logits))
        dense = reduction == "separate" or nonnegative == "shift"
        assert ("optimization_barrier" in backward) == dense
        g_fast, g_ref = jax.grad(fast)(logits), jax.grad(reference)(logits)
        np.testing.assert_allclose(g_fast, g_ref, rtol=1e-10, atol=1e-15)
        assert not np.any(np.asarray(g_fast)[..., n_real:])
        # the fused loss masks padded cells itself: large raw values there change
        # nothing (the training step passes unmasked logits)
        raw = jnp.where(mask > 0, logits, 50.0)
        np.testing.assert_allclose(fast(raw), reference(logits), rtol=1e-12)
        g_raw = jax.grad(fast)(raw)
        np.testing.assert_allclose(g_raw, g_ref, rtol=1e-10, atol=1e-15)
        assert not np.any(np.asarray(g_raw)[..., n_real:])


def test_bfloat16_decoder_stores_bf16_logits_and_trains_like_float32():
    """decoder_dtype bfloat16: logits (the largest arrays) are bf16, the loss is
    float32 arithmetic on them (fused and autodiff agree to float32 rounding), the
    parameter gradients stay float32 and near the float32 decoder's, and 30 steps
    train like float32; the fused float32 chunk trains like autodiff's."""
    traj = sample_trajectories(jax.random.key(4), TrajectoryConfig(n_steps=T), 16)
    results = {}
    for dtype, gradient in (
        ("float32", "fused"),
        ("bfloat16", "fused"),
        ("bfloat16", "autodiff"),
    ):
        cfg = dataclasses.replace(FUSED, decoder_dtype=dtype, gradient=gradient)
        hp = model.hparams_for_variant("brain", cfg)
        params = model.init(jax.random.key(3), cfg, hp)
        (loss, aux), grads = jax.jit(
            jax.value_and_grad(step.loss_fn, has_aux=True), static_argnums=2
        )(params, hp, cfg, traj)
        results[dtype, gradient] = (float(loss), aux["logits"].dtype, grads)
    assert results["bfloat16", "fused"][1] == jnp.bfloat16
    assert results["float32", "fused"][1] == jnp.float32
    np.testing.assert_allclose(
        results["bfloat16", "fused"][0], results["bfloat16", "autodiff"][0], rtol=1e-5
    )
    np.testing.assert_allclose(
        results["bfloat16", "fused"][0], results["float32", "fused"][0], rtol=1e-2
    )
    for g16, g32 in zip(
        jax.tree_util.tree_leaves(results["bfloat16", "fused"][2]),
        jax.tree_util.tree_leaves(results["float32", "fused"][2]),
        strict=True,
    ):
        assert g16.dtype == jnp.float32
        a, b = np.ravel(g16), np.ravel(g32)
        if np.linalg.norm(b) > 0:
            cosine = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
            assert cosine > 0.99, cosine
    losses = {}
    for name, cfg in (
        ("float32", FUSED),
        ("autodiff", AUTODIFF),
        ("bfloat16", dataclasses.replace(FUSED, decoder_dtype="bfloat16")),
    ):
        hp = model.hparams_for_variant("brain", cfg)
        state = step.init_train_state(jax.random.key(0), cfg, hp)
        metrics = jax.jit(step.batch_metrics, static_argnums=2)
        first = metrics(state.params, hp, cfg, traj)["loss"]
        chunk = step.make_train_chunk(cfg, TrajectoryConfig(n_steps=T), 16, 30)
        state, metrics = chunk(state, jax.random.key(1), hp)
        losses[name] = (float(first), float(metrics["loss"]))
    # the fused float32 training step trains as autodiff's (to float32 rounding)
    np.testing.assert_allclose(losses["float32"][1], losses["autodiff"][1], rtol=2e-3)
    assert losses["bfloat16"][1] < losses["bfloat16"][0]
    np.testing.assert_allclose(losses["bfloat16"][1], losses["float32"][1], rtol=2e-2)


def _scan_dot_counts(cfg):
    """``dot_general`` count in each scan body of the training gradient's jaxpr."""
    hp = model.hparams_for_variant("brain", cfg)
    params = model.init(jax.random.key(0), cfg, hp)
    traj = sample_trajectories(jax.random.key(1), TrajectoryConfig(n_steps=T), B)
    jaxpr = jax.make_jaxpr(jax.grad(lambda p: step.loss_fn(p, hp, cfg, traj)[0]))(
        params
    )
    return sorted(
        sum(e.primitive.name == "dot_general" for e in eqn.params["jaxpr"].jaxpr.eqns)
        for eqn in _equations(jaxpr.jaxpr)
        if eqn.primitive.name == "scan"
    )


def test_fused_backward_does_one_matmul_per_step():
    """The point of the fused VJP: the backward scan carries only the state
    cotangent (one matmul per step); autodiff also accumulates dW_rec per step."""
    assert _scan_dot_counts(FUSED) == [1, 1]  # forward: g W_rec; backward: dI W_rec^T
    assert _scan_dot_counts(AUTODIFF) == [1, 2]  # backward: dI W_rec^T and g^T dI
