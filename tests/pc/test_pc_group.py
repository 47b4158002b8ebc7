"""Many PC models in one program: each equals the same model trained alone, one
compile for every chunk, the loss-balance terms and the place-cell reduction."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pc_synthetic import tiny_train_config

from mpjax import motion
from mpjax.pc import constraint, group, losses, step
from mpjax.pc import data as data_lib
from mpjax.pi import model as pi_model

STEPS = 3  # the chunk: three updates of every model


def _pi(seed: int, variant: str):
    cfg = pi_model.PIConfig(n_hidden=32, n_place=64)
    hparams = pi_model.hparams_for_variant(variant, cfg)
    params = pi_model.init(jax.random.key(seed), cfg, hparams)
    start = motion.encode(jnp.zeros((2,)), hparams.centres, cfg.place_cell_config())
    return constraint.PISource(params, hparams, start), cfg


MODELS = [  # (constraint, geo loss, lambda, reduction, seed, which PI)
    ("none", "kl", 0.2, "sum", 0, None),
    ("brain-pi", "kl", 0.2, "sum", 1, "brain"),
    ("rate-pi", "mse-grid", 0.3, "sum", 2, "rate"),
    ("oracle", "mse", 0.5, "mean", 3, None),
]


@pytest.fixture(scope="module")
def setting(tiny_dataset):
    """Per model: its config, single-model Setup, source; the group's pieces."""
    pis = {"brain": _pi(10, "brain"), "rate": _pi(11, "rate")}
    pi_cfg = pis["brain"][1]
    traj = data_lib.open_trajectories(tiny_dataset)
    base = tiny_train_config()
    length = base.model.seq_len
    windows = data_lib.split_windows(traj, length, "train", base.val_fraction)
    total = base.epochs * (windows.robot.size // base.batch_size)
    singles = []
    for kind, geo, lam, reduction, seed, which in MODELS:
        cfg = tiny_train_config(
            constraint=constraint.ConstraintConfig(kind=kind, pi_run="unused"),
            geo_loss=geo,
            lambda_geo=lam,
            geo_reduction=reduction,
            seed=seed,
            grid_weight=0.7,
        )
        if kind == "oracle":
            ccfg = dataclasses.replace(cfg.constraint, n_place=64, n_latent=32)
            source, place_cfg = constraint.make_oracle_source(ccfg)
            cfg = dataclasses.replace(cfg, constraint=ccfg)
            setup = step.Setup(cfg, total, None, place_cfg)
        elif which is not None:
            source = pis[which][0]
            setup = step.Setup(cfg, total, pi_cfg, pi_cfg.place_cell_config())
        else:
            source, setup = None, step.Setup(cfg, total)
        loader = data_lib.Loader(traj, windows, length, cfg.batch_size, seed=seed)
        singles.append((cfg, setup, source, loader))
    oracle_source, oracle_place = constraint.make_oracle_source(
        constraint.ConstraintConfig(kind="oracle", n_place=64)
    )
    return {
        "singles": singles,
        "pis": pis,
        "oracle": (oracle_source, oracle_place),
        "pi_cfg": pi_cfg,
        "total": total,
        "traj": traj,
    }


def _alone(cfg, setup, source, loader):
    """STEPS updates of one model by the single-model step, batches as train() reads
    them."""
    key = jax.random.key(cfg.seed, impl="rbg")
    hparams = step.hparams_from_config(cfg)
    state = step.make_init(cfg.model, cfg.optimizer)(key, hparams)
    fn = step.make_train_step(setup, jit=False)
    fn = jax.jit(fn)
    metrics = []
    order = loader.order(0)
    for b in range(STEPS):
        idx = order[b * cfg.batch_size : (b + 1) * cfg.batch_size]
        batch = data_lib.read_batch(loader.traj, loader.windows, idx, loader.length)
        state, m = fn(state, batch, source, hparams)
        metrics.append(m)
    return jax.device_get(state), metrics


def _group_inputs(setting, mesh):
    singles = setting["singles"]
    base = dataclasses.replace(
        singles[0][0],
        constraint=constraint.ConstraintConfig(),
        seed=0,
        lambda_geo=0.0,
    )
    gsetup = group.GroupSetup(
        step.Setup(base, setting["total"], setting["pi_cfg"], setting["oracle"][1]),
        has_pi=True,
        has_oracle=True,
        has_grid=True,
    )
    n_total = group.padded_count(len(singles), mesh)
    brain = setting["pis"]["brain"][0]
    pi_rows = [
        src if isinstance(src, constraint.PISource) else brain
        for _, _, src, _ in singles
    ]
    oracle_rows = [setting["oracle"][0]] * len(singles)
    sources = group.GroupSource(
        group.stack_trees(pi_rows, n_total), group.stack_trees(oracle_rows, n_total)
    )
    hparams = group.stack_trees(
        [group.model_hparams(cfg) for cfg, *_ in singles], n_total
    )
    states = []
    for cfg, *_ in singles:
        key = jax.random.key(cfg.seed, impl="rbg")
        init = step.make_init(cfg.model, cfg.optimizer)
        states.append(jax.device_get(init(key, step.hparams_from_config(cfg))))
    states = group.stack_trees(states, n_total)
    idx = [group.batch_indices(loader, range(STEPS)) for *_, loader in singles]
    idx += [idx[-1]] * (n_total - len(idx))
    robots = np.stack([i[0] for i in idx])
    starts = np.stack([i[1] for i in idx])
    data = group.load_window_data(setting["traj"])
    return gsetup, states, robots, starts, data, sources, hparams


def test_group_equals_models_trained_alone(setting):
    mesh = group.make_mesh(2)  # 2 simulated CPU devices, 2 vmapped models each
    gsetup, states, robots, starts, data, sources, hparams = _group_inputs(
        setting, mesh
    )
    program = group.make_group_chunk(gsetup, mesh)
    out, metrics = program(
        *group.place_inputs(mesh, states, robots, starts, data, sources, hparams)
    )
    out, metrics = jax.device_get(out), jax.device_get(metrics)
    assert metrics["loss"].shape == (group.padded_count(4, mesh), STEPS)
    for j, (cfg, setup, source, loader) in enumerate(setting["singles"]):
        alone, alone_metrics = _alone(cfg, setup, source, loader)
        mine = group.unstack_tree(out, j)
        assert int(mine.step) == STEPS
        flat_a = jax.tree_util.tree_leaves(alone.params)
        flat_g = jax.tree_util.tree_leaves(mine.params)
        flat_0 = jax.tree_util.tree_leaves(group.unstack_tree(states, j).params)
        diff = max(
            float(np.max(np.abs(a - g))) for a, g in zip(flat_a, flat_g, strict=True)
        )
        moved = max(
            float(np.max(np.abs(a - a0))) for a, a0 in zip(flat_a, flat_0, strict=True)
        )
        # stated tolerance: float32 sums reordered by vmap; measured at most 3.3e-6
        # after updates of up to 1e-2 (the rate-PI mse-grid model)
        assert diff < 2e-5 and diff < 0.01 * moved, (cfg.constraint.kind, diff, moved)
        for name in ("loss", "img", "geo", "head_error"):
            got = metrics[name][j]
            want = np.array([float(m[name]) for m in alone_metrics])
            # the MSE place term (~0.04) is a sum of squared differences of nearly
            # equal probabilities: float32 reordering moves it by up to ~2e-6
            np.testing.assert_allclose(got, want, rtol=2e-5, atol=5e-6, err_msg=name)
        # the loss balance: L_img + lambda L_geo is the total loss
        np.testing.assert_allclose(
            metrics["img_term"][j] + metrics["geo_term"][j],
            metrics["loss"][j],
            rtol=1e-6,
        )
    # the unconstrained model carries no geometric term
    assert float(np.abs(metrics["geo_term"][0]).max()) == 0.0


def test_one_compile_for_every_chunk(setting):
    mesh = group.make_mesh(2)
    gsetup, states, robots, starts, data, sources, hparams = _group_inputs(
        setting, mesh
    )
    gsetup = dataclasses.replace(gsetup, has_grid=False)  # a fresh program
    shard = group.model_sharding(mesh)
    program = group.make_group_chunk(gsetup, mesh)
    before = group.TRACE_COUNTS["train"]
    states = jax.device_put(states, shard)
    data = jax.device_put(data, group.replicated(mesh))
    sources = jax.device_put(sources, shard)
    hparams = jax.device_put(hparams, shard)
    for _ in range(3):
        states, _ = program(
            states,
            jax.device_put(robots, shard),
            jax.device_put(starts, shard),
            data,
            sources,
            hparams,
        )
    assert int(jax.device_get(states.step)[0]) == 3 * STEPS
    assert group.TRACE_COUNTS["train"] - before == 1


def test_mean_reduction_divides_the_place_term_by_the_cells():
    logits = jax.random.normal(jax.random.key(0), (4, 64))
    code = jax.nn.softmax(jax.random.normal(jax.random.key(1), (4, 64)))
    target = losses.GeoTarget(jnp.log(code), jnp.zeros((4, 8)))
    hidden = jnp.ones((4, 8))
    for kind in ("kl", "mse"):
        total = losses.geo_loss(kind, logits, hidden, target)
        scale = losses.place_scale("mean", 64)
        mean = losses.geo_loss(kind, logits, hidden, target, place_scale=scale)
        np.testing.assert_allclose(mean, total / 64, rtol=1e-6)
    # the grid term is not rescaled
    grid = losses.grid_alignment_loss(hidden, target.latent)
    mean = losses.geo_loss(
        "mse-grid", logits, hidden, target, 1.0, place_scale=1.0 / 64
    )
    place = losses.place_mse_loss(logits, target.log_prob)
    np.testing.assert_allclose(mean, place / 64 + grid, rtol=1e-6)
    with pytest.raises(Exception, match="geo_reduction"):
        tiny_train_config(geo_reduction="median").validate()


def test_model_hparams_encode_the_choices():
    cfg = tiny_train_config(
        constraint=constraint.ConstraintConfig(kind="rate-pi", pi_run="x"),
        geo_loss="mse-grid",
        lambda_geo=0.3,
        grid_weight=0.5,
        geo_reduction="mean",
    )
    hp = group.model_hparams(cfg)
    assert (float(hp.pi), float(hp.oracle), float(hp.kl), float(hp.mse)) == (
        1,
        0,
        0,
        1,
    )
    assert float(hp.grid_weight) == 0.5 and float(hp.lambda_geo) == pytest.approx(0.3)
    assert float(hp.place_scale) == pytest.approx(1 / 64)
    plain = group.model_hparams(tiny_train_config(lambda_geo=0.4))
    assert float(plain.lambda_geo) == 0.0 and float(plain.pi) == 0.0


def test_plan_rejects_mismatched_pi_and_dataset(tiny_dataset, monkeypatch):
    from mpjax.errors import UserError
    from mpjax.pc import group_train

    source, pi_cfg = _pi(10, "brain")  # 64 place cells

    def fake_load(ccfg):
        return source, pi_cfg, pi_cfg.place_cell_config()

    monkeypatch.setattr(constraint, "load_pi_source", fake_load)
    brain = constraint.ConstraintConfig(kind="brain-pi", pi_run="pi_brain")
    narrow = tiny_train_config(constraint=brain)
    narrow = dataclasses.replace(
        narrow, model=dataclasses.replace(narrow.model, n_place=49)
    )
    with pytest.raises(UserError, match="has 64 place cells but model b's position"):
        group_train.plan_group([group_train.Member("b", narrow)], tiny_dataset)
    wide = tiny_train_config()
    wide = dataclasses.replace(
        wide, model=dataclasses.replace(wide.model, image_size=32)
    )
    with pytest.raises(UserError, match="16x16 frames but model p takes 32x32"):
        group_train.plan_group([group_train.Member("p", wide)], tiny_dataset)
    plain = group_train.Member("p", tiny_train_config())
    faster = group_train.Member("q", tiny_train_config(batch_size=2))
    with pytest.raises(UserError, match="static setting batch_size"):
        group_train.plan_group([plain, faster], tiny_dataset)
    plan = group_train.plan_group(
        [plain, group_train.Member("b", tiny_train_config(constraint=brain))],
        tiny_dataset,
    )
    assert plan.gsetup.has_pi and not plan.gsetup.has_oracle
    assert plan.total_steps % plan.chunk == 0 and plan.per_epoch % plan.chunk == 0
