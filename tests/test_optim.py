"""Optimizers and schedules vs float64 NumPy references of PyTorch's update rules."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax import optim

STEPS = 25


def _problem(seed=0):
    rng = np.random.default_rng(seed)
    params = {"w": rng.normal(size=(4, 3)), "b": rng.normal(size=(3,))}
    grads = [
        {"w": rng.normal(size=(4, 3)), "b": rng.normal(size=(3,))} for _ in range(STEPS)
    ]
    return params, grads


def _run(opt, params, grads):
    with jax.enable_x64(True):
        p = jax.tree_util.tree_map(jnp.asarray, params)
        state = opt.init(p)
        update = jax.jit(opt.update)
        for g in grads:
            # gradient depends on params, so decay and momentum shape the path
            g = jax.tree_util.tree_map(lambda gi, pi: jnp.asarray(gi) + 0.3 * pi, g, p)
            u, state = update(g, state, p)
            p = optim.apply_updates(p, u)
        return jax.tree_util.tree_map(np.asarray, p)


def _ref_adam(params, grads, lr, b1, b2, eps, wd, decoupled, lr_at=None):
    p = {k: v.copy() for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in p.items()}
    v = {k: np.zeros_like(x) for k, x in p.items()}
    for t, g in enumerate(grads, start=1):
        a = lr_at(t - 1) if lr_at else lr
        for k in p:
            gk = g[k] + 0.3 * p[k]
            if not decoupled:
                gk = gk + wd * p[k]
            else:
                p[k] = p[k] * (1 - a * wd)
            m[k] = b1 * m[k] + (1 - b1) * gk
            v[k] = b2 * v[k] + (1 - b2) * gk * gk
            mhat = m[k] / (1 - b1**t)
            denom = np.sqrt(v[k]) / math.sqrt(1 - b2**t) + eps
            p[k] = (
                p[k] - a * mhat / denom
            )  # torch: lr/bc1 * m / (sqrt(v)/sqrt(bc2) + eps)
    return p


def _ref_sgd(params, grads, lr, mu, nesterov, wd, dampening):
    p = {k: v.copy() for k, v in params.items()}
    buf = {}
    for g in grads:
        for k in p:
            gk = g[k] + 0.3 * p[k] + wd * p[k]
            if k not in buf:
                buf[k] = gk.copy()
            else:
                buf[k] = mu * buf[k] + (1 - dampening) * gk
            d = gk + mu * buf[k] if nesterov else buf[k]
            p[k] = p[k] - lr * d
    return p


def _close(a, b):
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("wd", [0.0, 1e-2])
def test_adam_matches_reference(wd):
    params, grads = _problem()
    got = _run(optim.adam(1e-2, weight_decay=wd), params, grads)
    _close(got, _ref_adam(params, grads, 1e-2, 0.9, 0.999, 1e-8, wd, False))


def test_adamw_matches_reference():
    params, grads = _problem(1)
    got = _run(optim.adamw(3e-2, weight_decay=0.1), params, grads)
    _close(got, _ref_adam(params, grads, 3e-2, 0.9, 0.999, 1e-8, 0.1, True))


@pytest.mark.parametrize(
    "mu,nesterov,wd,dampening",
    [(0.0, False, 0.0, 0.0), (0.9, False, 1e-3, 0.1), (0.9, True, 5e-6, 0.0)],
)
def test_sgd_matches_reference(mu, nesterov, wd, dampening):
    params, grads = _problem(2)
    opt = optim.sgd(
        0.05, momentum=mu, nesterov=nesterov, weight_decay=wd, dampening=dampening
    )
    got = _run(opt, params, grads)
    _close(got, _ref_sgd(params, grads, 0.05, mu, nesterov, wd, dampening))


def _ref_onecycle(step, max_lr, total, pct, div, final_div):
    initial = max_lr / div
    minimum = initial / final_div
    peak = float(pct * total) - 1
    last = total - 1

    def anneal(start, end, frac):
        return end + (start - end) / 2.0 * (math.cos(math.pi * frac) + 1)

    if step <= peak:
        return anneal(initial, max_lr, step / peak)
    return anneal(max_lr, minimum, (step - peak) / (last - peak))


def test_onecycle_matches_torch_formula():
    total = 100
    sched = optim.onecycle(
        0.1, total, pct_start=0.3, div_factor=25.0, final_div_factor=1e4
    )
    got = np.array([float(sched(s)) for s in range(total)])
    want = np.array(
        [_ref_onecycle(s, 0.1, total, 0.3, 25.0, 1e4) for s in range(total)]
    )
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-9)  # float32 schedule
    assert got.argmax() == 29 and math.isclose(got[0], 0.1 / 25, rel_tol=1e-6)
    assert math.isclose(got[-1], 0.1 / 25 / 1e4, rel_tol=1e-4)
    mom = optim.onecycle_momentum(total)
    assert math.isclose(float(mom(0)), 0.95, rel_tol=1e-6)
    assert math.isclose(float(mom(29)), 0.85, rel_tol=1e-6)
    assert math.isclose(float(mom(99)), 0.95, rel_tol=1e-6)


def test_adam_with_schedule_matches_reference():
    params, grads = _problem(3)
    sched = optim.onecycle(1e-2, STEPS)
    got = _run(optim.adam(sched), params, grads)
    want = _ref_adam(
        params,
        grads,
        None,
        0.9,
        0.999,
        1e-8,
        0.0,
        False,
        lr_at=lambda s: _ref_onecycle(s, 1e-2, STEPS, 0.3, 25.0, 1e4),
    )
    for k in got:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-6, atol=1e-9)


def test_weight_decay_mask_skips_leaves():
    params, grads = _problem(4)
    mask = {"w": True, "b": False}
    got = _run(optim.sgd(0.05, weight_decay=0.5, mask=mask), params, grads)
    ref_w = _ref_sgd(
        {"w": params["w"]}, [{"w": g["w"]} for g in grads], 0.05, 0.0, False, 0.5, 0.0
    )
    ref_b = _ref_sgd(
        {"b": params["b"]}, [{"b": g["b"]} for g in grads], 0.05, 0.0, False, 0.0, 0.0
    )
    _close({"w": got["w"]}, ref_w)
    _close({"b": got["b"]}, ref_b)


def test_clip_by_global_norm():
    grads = {"a": jnp.full((3,), 3.0), "b": jnp.full((1,), 4.0 * math.sqrt(3.0))}
    norm = float(optim.global_norm(grads))
    assert math.isclose(norm, math.sqrt(27 + 48), rel_tol=1e-6)
    clipped = optim.clip_by_global_norm(grads, 1.0)
    assert math.isclose(float(optim.global_norm(clipped)), 1.0, rel_tol=1e-5)
    same = optim.clip_by_global_norm(grads, 100.0)
    np.testing.assert_allclose(np.asarray(same["a"]), 3.0)


def test_learning_rate_is_vmappable():
    """A swept learning rate (array under vmap) gives each config its own update."""
    params = {"w": jnp.ones((2,))}
    grads = {"w": jnp.ones((2,))}

    def one(lr):
        opt = optim.adam(lr)
        u, _ = opt.update(grads, opt.init(params), params)
        return u["w"]

    out = jax.vmap(one)(jnp.array([1e-3, 1e-2]))
    np.testing.assert_allclose(np.asarray(out[:, 0]), [-1e-3, -1e-2], rtol=1e-4)
