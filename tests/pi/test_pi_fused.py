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
from mpjax.pi import decoder_kernel, fused, model, train
from mpjax.pi.model import VARIANTS, PIConfig

FUSED = PIConfig(n_hidden=16, n_place=25, gradient="fused")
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
            return train.loss_fn(params, hp, cfg, traj)[0]

        def grads(cfg):
            value_and_grad = jax.value_and_grad(loss, argnums=(0, 1))
            return jax.jit(jax.vmap(lambda p, h: value_and_grad(p, h, cfg)))(
                params, hps
            )

        value_f, (grads_f, hgrads_f) = grads(FUSED)
        value_a, (grads_a, hgrads_a) = grads(AUTODIFF)
        np.testing.assert_allclose(value_f, value_a, rtol=1e-12)
        # the online (one variadic reduction) loss, vmapped over the same configs
        online = dataclasses.replace(FUSED, loss_reduction="online")
        value_o, (grads_o, _) = grads(online)
        np.testing.assert_allclose(value_o, value_a, rtol=1e-12)
        _close(grads_o, grads_a)
        # normalisers in closed form from each config's own lattice (the padded
        # configs have a smaller one), the backward NOT fenced (the default fences
        # it, as in every other case here)
        assert FUSED.loss_fence
        lattice = dataclasses.replace(FUSED, loss_reduction="lattice", loss_fence=False)
        value_l, (grads_l, _) = grads(lattice)
        np.testing.assert_allclose(value_l, value_a, rtol=1e-12)
        _close(grads_l, grads_a)
        # the code on each position's window of cells (gathered forward, scattered
        # backward), each config's own lattice
        window = dataclasses.replace(FUSED, loss_reduction="window")
        value_w, (grads_w, _) = grads(window)
        np.testing.assert_allclose(value_w, value_a, rtol=1e-12)
        _close(grads_w, grads_a)
        # ("window-two-pass" differs from "window" only in the log-sum-exp: checked,
        # values and gradients, padded, in the materialised-targets test below)
        # the loss on the recurrence's time-major states (no transposes), with the
        # window loss a GPU's "auto" runs
        assert not FUSED.time_major
        time_major = dataclasses.replace(
            FUSED, time_major=True, loss_reduction="window"
        )
        value_t, (grads_t, _) = grads(time_major)
        np.testing.assert_allclose(value_t, value_a, rtol=1e-12)
        _close(grads_t, grads_a)
        # the unrolled scan with each step behind an optimization barrier
        barrier = dataclasses.replace(FUSED, recurrence="scan-barrier", unroll=3)
        value_b, (grads_b, hgrads_b) = grads(barrier)
        np.testing.assert_allclose(value_b, value_a, rtol=1e-12)
        _close(grads_b, grads_a)
        _close((hgrads_b.alpha, hgrads_b.tau_s), (hgrads_a.alpha, hgrads_a.tau_s))
        # the recurrence as persistent Pallas kernels (Pallas' interpreter on CPU),
        # vmapped over the same configs (pallas_call's batching rule)
        pallas = dataclasses.replace(FUSED, recurrence="pallas")
        value_p, (grads_p, hgrads_p) = grads(pallas)
        np.testing.assert_allclose(value_p, value_a, rtol=1e-12)
        _close(grads_p, grads_a)
        _close((hgrads_p.alpha, hgrads_p.tau_s), (hgrads_a.alpha, hgrads_a.tau_s))
        # decoder + cross-entropy as Pallas kernels (logits never stored)
        kernel_loss = dataclasses.replace(FUSED, loss_kernel="pallas")
        value_k, (grads_k, _) = grads(kernel_loss)
        np.testing.assert_allclose(value_k, value_a, rtol=1e-12)
        _close(grads_k, grads_a)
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
        start = train.batch_targets(hp, FUSED, traj.position[:, 0])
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

        ref = jax.grad(loss)(params, AUTODIFF, True)
        _close(jax.grad(loss)(params, FUSED, True), ref)
        _close(jax.grad(loss)(params, FUSED, False), ref)
        pallas = dataclasses.replace(FUSED, recurrence="pallas")
        _close(jax.grad(loss)(params, pallas, True), ref)
        barrier = dataclasses.replace(FUSED, recurrence="scan-barrier", unroll=3)
        _close(jax.grad(loss)(params, barrier, True), ref)


@pytest.mark.parametrize("barrier", [False, True])
def test_without_leak_grads_the_other_gradients_are_unchanged(barrier):
    """``leak_grads=False`` (the training step's): the same gradients for the
    params (the threshold included) as with them, zeros for ``tau_s`` and
    ``alpha``, and a backward scan with three carries instead of five."""
    with jax.enable_x64(True):
        hp, params, traj = _setup("brain", padded=True)
        start = train.batch_targets(hp, FUSED, traj.position[:, 0])
        cfg = dataclasses.replace(FUSED, recurrence="scan", unroll=3)
        if barrier:
            cfg = dataclasses.replace(cfg, recurrence="scan-barrier")
        weights = jax.random.normal(jax.random.key(5), (B, T + 1, 16), jnp.float64)

        def loss(params, hp, cfg):
            out = model.apply(params, hp, cfg, traj.velocity, start)
            return jnp.sum(weights * out.latent) + jnp.sum(out.membrane**2)

        grad = jax.grad(loss, argnums=(0, 1))
        with_leak = grad(params, hp, cfg)
        lean_cfg = dataclasses.replace(cfg, leak_grads=False)
        lean = grad(params, hp, lean_cfg)
        _close(lean[0], with_leak[0])
        assert float(jnp.max(jnp.abs(with_leak[1].alpha))) > 0
        assert float(jnp.max(jnp.abs(with_leak[1].tau_s))) > 0
        assert float(lean[1].alpha) == 0.0 and float(lean[1].tau_s) == 0.0

        def carries(cfg):
            return _scan_carries(lambda p: jax.grad(loss)(p, hp, cfg), params)

        assert carries(cfg) == [2, 5]  # forward (membrane, latent), backward
        assert carries(lean_cfg) == [2, 3]
        # the training step skips them by default (leak_grads None), not when asked
        state = train.init_train_state(jax.random.key(6), FUSED, hp)

        def step_carries(cfg):
            return _scan_carries(
                lambda s: train.update_on_batch(s, hp, cfg, traj)[1], state
            )

        assert step_carries(cfg) == [2, 3]
        assert step_carries(dataclasses.replace(cfg, leak_grads=True)) == [2, 5]


def test_window_two_pass_runs_its_own_log_sum_exp():
    """The fused loss's "window-two-pass" takes the log-sum-exp as a maximum and a
    sum (a plain ``reduce_max``), "window" as one online variadic reduction (none):
    the named reduction reaches the forward (the sweep once ran "window" for both)."""
    cfg = PlaceCellConfig(n_place=25)
    centres = place_cell_centres(cfg)
    mask = jnp.ones(25)
    position = jnp.zeros((2, 3, 2))
    logits = jnp.zeros((2, 3, 25))

    def primitives(reduction):
        jaxpr = jax.make_jaxpr(
            lambda z: fused.place_cross_entropy(
                z, position, centres, mask, cfg, reduction
            )
        )(logits)
        return {e.primitive.name for e in _equations(jaxpr.jaxpr)}

    assert "reduce_max" in primitives("window-two-pass")
    assert "reduce_max" not in primitives("window")


@pytest.mark.parametrize(
    ("reduction", "fence"),
    [
        ("separate", False),
        ("online", False),
        ("online", True),
        ("lattice", False),
        ("lattice", True),
        ("window", False),
        ("window-two-pass", False),
    ],
)
@pytest.mark.parametrize("nonnegative", ["clip", "shift"])
def test_place_cross_entropy_matches_materialised_targets(
    nonnegative, reduction, fence
):
    with jax.enable_x64(True):
        if reduction in ("lattice", "window", "window-two-pass"):  # 5 x 5, padded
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
            return train.cross_entropy(z, encode(position, centres, cfg, mask), mask)

        def fast(z):
            return fused.place_cross_entropy(
                z, position, centres, mask, cfg, reduction, fence
            )

        np.testing.assert_allclose(fast(logits), reference(logits), rtol=1e-12)
        # fence: the backward's code is rebuilt from inputs behind a barrier
        backward = str(jax.make_jaxpr(jax.grad(fast))(logits))
        assert ("optimization_barrier" in backward) == fence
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


def test_fused_training_step_lowers_loss_like_autodiff():
    """A few float32 training steps: both paths give the same losses (to rounding)."""
    traj_cfg = TrajectoryConfig(n_steps=T)
    losses = {}
    for cfg in (FUSED, AUTODIFF):
        hp = model.hparams_for_variant("brain", cfg)
        state = train.init_train_state(jax.random.key(0), cfg, hp)
        chunk = train.make_train_chunk(cfg, traj_cfg, 16, 30)
        state, metrics = chunk(state, jax.random.key(1), hp)
        losses[cfg.gradient] = float(metrics["loss"])
    np.testing.assert_allclose(losses["fused"], losses["autodiff"], rtol=2e-3)


def test_bfloat16_decoder_stores_bf16_logits_and_trains_like_float32():
    """decoder_dtype bfloat16: logits (the largest arrays) are bf16, the loss is
    float32 arithmetic on them (fused and autodiff agree to float32 rounding), the
    parameter gradients stay float32 and near the float32 decoder's, and 30 steps
    train like float32."""
    traj = sample_trajectories(jax.random.key(4), TrajectoryConfig(n_steps=T), 16)
    results = {}
    for dtype in ("float32", "bfloat16"):
        for gradient in ("fused", "autodiff"):
            cfg = dataclasses.replace(FUSED, decoder_dtype=dtype, gradient=gradient)
            hp = model.hparams_for_variant("brain", cfg)
            params = model.init(jax.random.key(3), cfg, hp)
            (loss, aux), grads = jax.value_and_grad(train.loss_fn, has_aux=True)(
                params, hp, cfg, traj
            )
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
    for dtype in ("float32", "bfloat16"):
        cfg = dataclasses.replace(FUSED, decoder_dtype=dtype)
        hp = model.hparams_for_variant("brain", cfg)
        state = train.init_train_state(jax.random.key(0), cfg, hp)
        first = train.batch_metrics(state.params, hp, cfg, traj)["loss"]
        chunk = train.make_train_chunk(cfg, TrajectoryConfig(n_steps=T), 16, 30)
        state, metrics = chunk(state, jax.random.key(1), hp)
        losses[dtype] = (float(first), float(metrics["loss"]))
    assert losses["bfloat16"][1] < losses["bfloat16"][0]
    np.testing.assert_allclose(losses["bfloat16"][1], losses["float32"][1], rtol=2e-2)


def _scan_dot_counts(cfg):
    """``dot_general`` count in each scan body of the training gradient's jaxpr."""
    hp = model.hparams_for_variant("brain", cfg)
    params = model.init(jax.random.key(0), cfg, hp)
    traj = sample_trajectories(jax.random.key(1), TrajectoryConfig(n_steps=T), B)
    jaxpr = jax.make_jaxpr(jax.grad(lambda p: train.loss_fn(p, hp, cfg, traj)[0]))(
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


def _live_primitives(fn, *args):
    """``Counter`` of (primitive, output shapes) over the equations of ``fn``'s jaxpr
    that JAX's dead-code elimination keeps (nested jaxprs included)."""
    from collections import Counter

    from jax._src.interpreters import partial_eval as pe

    jax.clear_caches()  # trace afresh (tracing caches do not see a monkeypatch)
    closed = jax.make_jaxpr(fn)(*args)
    live, _ = pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars))
    return Counter(
        (
            eqn.primitive.name,
            tuple(tuple(getattr(v.aval, "shape", ())) for v in eqn.outvars),
        )
        for eqn in _equations(live)
    )


@pytest.mark.parametrize("leak_grads", [None, True])
def test_barriers_keep_no_dead_work_alive_in_the_training_step(monkeypatch, leak_grads):
    """The GPU default puts each scan step behind an optimization barrier; in the
    jaxpr, work whose results only a barrier reads stays live (XLA:GPU drops it
    later all the same, see ``benchmarks/gpu_hlo.py``). The training step's live
    equations must be the same with the barriers as with identities in their place,
    barriers aside. With the leak factors' gradients forced on (``leak_grads=True``,
    the step before session 11) the barriers kept the rebuilt drives' matmul and two
    carries alive in the jaxpr."""
    cfg = PIConfig(
        n_hidden=16,
        n_place=25,
        recurrence="scan-barrier",
        unroll=3,
        loss_reduction="window",
        leak_grads=leak_grads,
    )
    hp = model.hparams_for_variant("brain", cfg)
    state = train.init_train_state(jax.random.key(0), cfg, hp)
    traj = sample_trajectories(jax.random.key(1), TrajectoryConfig(n_steps=T), B)

    def step(state):
        return train.update_on_batch(state, hp, cfg, traj)[:2]

    fenced = _live_primitives(step, state)
    monkeypatch.setattr(fused, "_fence", lambda values, barrier: values)
    unfenced = _live_primitives(step, state)
    extra = fenced - unfenced
    assert any(k[0] == "optimization_barrier" for k in extra)  # fenced at all
    kept = {k: n for k, n in extra.items() if k[0] != "optimization_barrier"}
    if leak_grads is None:
        assert kept == {}, kept
    else:
        assert ("dot_general", ((T * B, 16),)) in kept, kept


@pytest.mark.parametrize(
    "nonnegative, blocks",
    [("clip", decoder_kernel.BLOCKS), ("shift", decoder_kernel.Blocks(32, 32, 16))],
)
def test_decoder_kernel_equals_decoder_then_fused_loss(nonnegative, blocks):
    """Value and gradients (latent, weights) of the Pallas decoder + cross-entropy
    against ``latent @ w`` then the fused loss, float64, with padded cells and a row
    count that is not a multiple of the kernels' row block."""
    with jax.enable_x64(True):
        cfg = PlaceCellConfig(n_place=144, nonnegative=nonnegative)
        centres = jnp.asarray(place_cell_centres(cfg), jnp.float64)
        mask = jnp.asarray(np.r_[np.ones(130), np.zeros(14)], jnp.float64)
        rng = np.random.default_rng(1)
        position = jnp.asarray(rng.uniform(-0.6, 0.6, (5, 7, 2)))
        latent = jnp.asarray(rng.normal(size=(5, 7, 40)))
        w = jnp.asarray(rng.normal(size=(40, 144)) * 0.3)

        def xla(latent, w):
            return fused.place_cross_entropy(latent @ w, position, centres, mask, cfg)

        def kernel(latent, w):
            return decoder_kernel.cross_entropy(
                latent, w, position, centres, mask, cfg, "float32", blocks
            )

        ref = jax.value_and_grad(xla, argnums=(0, 1))(latent, w)
        got = jax.value_and_grad(kernel, argnums=(0, 1))(latent, w)
        _close(got, ref, rtol=1e-12)


def test_decoder_kernel_bfloat16_operands_stay_close():
    """bf16 matmul operands (float32 accumulation): loss and gradients within bf16
    rounding of the float32 kernel."""
    cfg = PlaceCellConfig(n_place=64)
    centres = place_cell_centres(cfg)
    mask = jnp.ones(64)
    rng = np.random.default_rng(2)
    position = jnp.asarray(rng.uniform(-0.6, 0.6, (3, 6, 2)), jnp.float32)
    latent = jnp.asarray(rng.normal(size=(3, 6, 32)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(32, 64)) * 0.3, jnp.float32)

    def loss(dtype):
        return jax.value_and_grad(
            lambda lat, w: decoder_kernel.cross_entropy(
                lat, w, position, centres, mask, cfg, dtype
            ),
            argnums=(0, 1),
        )(latent, w)

    (v32, g32), (v16, g16) = loss("float32"), loss("bfloat16")
    assert abs(float(v16) - float(v32)) < 2e-2 * abs(float(v32))
    for a, b in zip(g16, g32, strict=True):
        assert float(jnp.max(jnp.abs(a - b))) < 3e-2 * float(jnp.max(jnp.abs(b)))
    assert float(jnp.max(jnp.abs(g16[1] - g32[1]))) > 0  # bf16 really was used
