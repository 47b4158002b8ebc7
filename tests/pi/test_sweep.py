"""PI sweeps: padded == unpadded (every variant), compile-once, sharding, resume.

Tiny sizes (hidden 4/6, 9/16 place cells, 5-step trajectories, batch 4) keep this file
within its CPU budget; the properties do not depend on size.
"""

import json
import operator

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.pi import model, step, sweep, train
from mpjax.pi.sweep.spec import build_spec

SMALL = {"n_hidden": 4, "n_place": 9}
BIG = {"n_hidden": 6, "n_place": 16}
TRAJ = {"n_steps": 5}


def _spec(configs, steps=30, chunk=10, **settings):
    return build_spec(
        {
            "settings": {
                "steps": steps,
                "chunk_steps": chunk,
                "batch_size": 4,
                "eval_trajectories": 6,
                "ratemap_bins": 6,
                "ratemap_samples_per_bin": 20,
                "trajectory": TRAJ,
                **settings,
            },
            "configs": configs,
        }
    )


def _reference_run(plan, index, n_chunks, dtype):
    """The same configuration trained UNPADDED with mpjax.pi.train's own chunk."""
    cfg, hp = plan.own_cfgs[index], plan.own_hparams[index]
    cfg = model.resolve(cfg, jax.default_backend(), plan.traj_cfg.arena_size)
    init_key, data_key = train.run_keys(plan.spec.configs[index]["seed"])
    state = sweep.cast_floats(step.init_train_state(init_key, cfg, hp), dtype)
    chunk = jax.jit(
        step.train_chunk,
        static_argnames=("cfg", "traj_cfg", "batch_size", "n_steps"),
    )
    losses = []
    for _ in range(n_chunks):
        state, metrics = chunk(
            state,
            data_key,
            hp,
            cfg=cfg,
            traj_cfg=plan.traj_cfg,
            batch_size=plan.spec.settings.batch_size,
            n_steps=plan.spec.settings.chunk_steps,
        )
        losses.append([metrics["loss"], metrics["loss_mean"]])
    return state, np.asarray(losses, np.float64)


def _padded_vs_unpadded(dtype):
    """Max relative differences (losses, params) of every variant padded vs unpadded."""
    configs = [{"variant": v, **SMALL} for v in model.VARIANTS]
    configs.append({"variant": "brain", "seed": 1, **BIG})  # forces the padding
    spec = _spec(configs, steps=50, chunk=10)
    plan = sweep.plan_sweep(spec, n_devices=1, dtype=dtype)
    assert (plan.cfg.n_hidden, plan.cfg.n_place) == (6, 16)
    carry = sweep.init_sweep_carry(plan)
    program = sweep.make_train_program(plan)
    losses = []
    for _ in range(5):
        carry, metrics = program(carry, plan.hparams)
        losses.append([metrics["loss"], metrics["loss_mean"]])
    losses = np.asarray(losses, np.float64)  # [chunk, 2, config]
    gaps = {}
    for i, variant in enumerate(model.VARIANTS):
        ref_state, ref_losses = _reference_run(plan, i, 5, dtype)
        got = jax.device_get(jax.tree_util.tree_map(lambda x, i=i: x[i], carry.state))
        like = jax.eval_shape(lambda r=ref_state: r)
        real = sweep.unpad_tree(got, like)
        # padded hidden units / place cells stayed exactly zero (all 50 steps)
        for leaf, ref in zip(
            jax.tree_util.tree_leaves(got.params),
            jax.tree_util.tree_leaves(ref_state.params),
            strict=True,
        ):
            outside = np.array(leaf)
            outside[tuple(slice(0, n) for n in ref.shape)] = 0.0
            assert not np.any(outside), "a padded weight moved away from zero"
        loss_gap = np.max(np.abs(losses[:, :, i] - ref_losses) / np.abs(ref_losses))
        param_gap = max(
            float(np.max(np.abs(a - b)) / (np.max(np.abs(b)) + 1e-30))
            for a, b in zip(
                jax.tree_util.tree_leaves(real.params),
                jax.tree_util.tree_leaves(ref_state.params),
                strict=True,
            )
        )
        assert int(real.step) == int(ref_state.step) == 50
        gaps[variant] = (float(loss_gap), param_gap)
    return gaps


def test_padded_training_equals_unpadded_for_every_variant_float64():
    with jax.enable_x64(True):
        gaps = _padded_vs_unpadded(jnp.float64)
    print("float64 padded-vs-unpadded max rel. gap (loss, params):", gaps)
    for variant, (loss_gap, param_gap) in gaps.items():
        assert loss_gap < 1e-6, (variant, loss_gap)
        assert param_gap < 1e-6, (variant, param_gap)


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """One sweep run three ways: 4 devices, 1 device, and stopped + resumed."""
    configs = [
        {"variant": "rate", **SMALL},
        {"variant": "brain", **SMALL, "alpha": 0.3},
        {"variant": "spike-lt", **BIG, "seed": 2},
    ]
    spec = _spec(configs, steps=30, chunk=10, eval_steps=[10])
    root = tmp_path_factory.mktemp("sweeps")
    before = dict(sweep.TRACE_COUNTS)
    full = sweep.run_sweep(spec, root / "full", progress=False)
    traces = {k: sweep.TRACE_COUNTS[k] - before[k] for k in before}
    single = sweep.run_sweep(  # one device, in groups of 2 configurations per call
        spec,
        root / "single",
        n_devices=1,
        progress=False,
        evaluate=False,
        config_group=2,
    )
    stopped = sweep.run_sweep(
        spec, root / "resumed", stop_after_chunks=1, progress=False
    )
    before_resume = dict(sweep.TRACE_COUNTS)
    resumed = sweep.run_sweep(spec, root / "resumed", resume=True, progress=False)
    resume_traces = {k: sweep.TRACE_COUNTS[k] - before_resume[k] for k in before}
    return dict(
        spec=spec,
        root=root,
        full=full,
        single=single,
        stopped=stopped,
        resumed=resumed,
        traces=traces,
        resume_traces=resume_traces,
    )


def test_whole_sweep_compiles_once(sweeps):
    full = sweeps["full"]
    assert jax.device_count() == 4 and full.plan.n_total == 4  # 3 configs + 1 copy
    assert full.steps == 30 and len(full.history["step"]) == 3
    assert sweeps["traces"] == {"train": 1, "eval": 1}  # 3 chunks, 2 evaluations
    assert sweeps["resume_traces"] == {"train": 0, "eval": 0}  # cached program reused
    assert [s for s, _ in full.evals] == [10, 30]
    # the 4-device run shares batches/targets per (seed, n_place): 2 groups for 4 rows
    assert sweep.batch_groups(full.plan) == ((0, 0, 1, 1), (0, 2))
    assert full.carry.state.params["decoder"]["w"].sharding.spec[0] == "config"


def test_padded_training_stays_close_in_float32(sweeps):
    """float32: padded configs (4->6 units, 9->16 cells) vs unpadded over 30 steps."""
    full = sweeps["full"]
    for i in (0, 1):  # rate and brain at the small size, padded in the sweep
        ref_state, ref_losses = _reference_run(full.plan, i, 3, None)
        got = sweep.config_state(full, i)
        loss = np.stack(
            [full.history["loss"][:, i], full.history["loss_mean"][:, i]], 1
        )
        loss_gap = np.max(np.abs(loss - ref_losses) / np.abs(ref_losses))
        param_gap = max(
            float(np.max(np.abs(a - b)) / (np.max(np.abs(b)) + 1e-30))
            for a, b in zip(
                jax.tree_util.tree_leaves(got.params),
                jax.tree_util.tree_leaves(ref_state.params),
                strict=True,
            )
        )
        print(
            f"float32 gap {full.names[i]}: loss {loss_gap:.2e}, params {param_gap:.2e}"
        )
        assert loss_gap < 1e-4 and param_gap < 1e-3


def _leaves(result):
    return jax.tree_util.tree_leaves(jax.device_get(result.carry.state))


def test_sharded_equals_one_device_in_groups(sweeps):
    full, single = sweeps["full"], sweeps["single"]
    assert single.plan.mesh.devices.size == 1 and single.plan.group == 2
    assert single.plan.n_total == 4  # 3 configs + 1 copy, two calls of 2
    for a, b in zip(_leaves(full), _leaves(single), strict=True):
        np.testing.assert_allclose(a[:3], b[:3], rtol=1e-6, atol=1e-7)
    for key in full.history:
        np.testing.assert_allclose(full.history[key], single.history[key], rtol=1e-6)


def test_resume_continues_to_the_same_results(sweeps):
    full, stopped, resumed = sweeps["full"], sweeps["stopped"], sweeps["resumed"]
    assert stopped.steps == 10 and resumed.steps == 30
    for a, b in zip(_leaves(full), _leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)
    for key in full.history:
        np.testing.assert_array_equal(full.history[key], resumed.history[key])
    for (s1, v1), (s2, v2) in zip(full.evals, resumed.evals, strict=True):
        assert s1 == s2
        np.testing.assert_array_equal(v1["error_cm"], v2["error_cm"])


def test_run_dirs_load_unpadded_and_csv_summarises(sweeps):
    root, full = sweeps["root"], sweeps["full"]
    rows = (root / "full" / "sweep.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3 and rows[0].startswith("name,")
    for i, name in enumerate(full.names):
        run = root / "full" / "runs" / name
        cfg, hparams, params = train.load_run(run)
        own = full.plan.own_cfgs[i]
        assert (cfg.n_hidden, cfg.n_place) == (own.n_hidden, own.n_place)
        assert params["decoder"]["w"].shape == (own.n_hidden, own.n_place)
        np.testing.assert_array_equal(
            params["decoder"]["w"],
            np.asarray(full.carry.state.params["decoder"]["w"])[i][
                : own.n_hidden, : own.n_place
            ],
        )
        evals = json.loads((run / "eval.json").read_text())["evals"]
        assert [e["step"] for e in evals] == [10, 30]
        assert np.isfinite(evals[-1]["error_cm"])
        assert (run / "ratemaps_30.npz").is_file()
        assert len((run / "metrics.csv").read_text().strip().splitlines()) == 1 + 3


def test_existing_sweep_needs_resume_and_the_same_spec(sweeps):

    spec, root = sweeps["spec"], sweeps["root"]
    with pytest.raises(UserError, match="--resume"):
        sweep.run_sweep(spec, root / "full", progress=False)
    other = _spec([{"variant": "rate", **SMALL}], steps=30, chunk=10)
    with pytest.raises(UserError, match="different sweep"):
        sweep.run_sweep(other, root / "full", resume=True, progress=False)


def test_time_budget_stops_resumably(sweeps):
    spec, root, full = sweeps["spec"], sweeps["root"], sweeps["full"]
    out = root / "budget"
    first = sweep.run_sweep(spec, out, time_budget_s=0.0, progress=False)
    assert first.steps == 10 and [s for s, _ in first.evals] == [10]
    assert (out / "state.npz").is_file() and not (out / "sweep.csv").exists()
    rest = sweep.run_sweep(spec, out, resume=True, progress=False)
    assert rest.steps == 30 and (out / "sweep.csv").is_file()
    for a, b in zip(_leaves(full), _leaves(rest), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_stop_without_evaluation_only_checkpoints(sweeps):
    """``evaluate_on_stop=False`` (``pi_study.py --train-only``): a budget stop at a
    step that is not scheduled for evaluation checkpoints without evaluating it; the
    scheduled evaluations and the training itself are those of an uninterrupted run."""
    spec, root, full = sweeps["spec"], sweeps["root"], sweeps["full"]
    out = root / "train_only"
    sweep.run_sweep(spec, out, time_budget_s=0.0, progress=False)  # step 10
    second = sweep.run_sweep(
        spec,
        out,
        resume=True,
        time_budget_s=0.0,
        evaluate_on_stop=False,
        progress=False,
    )
    assert second.steps == 20 and [s for s, _ in second.evals] == [10]
    rest = sweep.run_sweep(spec, out, resume=True, progress=False)
    assert rest.steps == 30 and [s for s, _ in rest.evals] == [10, 30]
    for a, b in zip(_leaves(full), _leaves(rest), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_report_call_evaluates_the_step_reached(sweeps):
    """A call that trains nothing (``--max-chunks 0``) after training-only calls
    evaluates the step reached, once, and checkpoints it: a report never presents an
    older evaluation as the last one."""
    spec, root, full = sweeps["spec"], sweeps["root"], sweeps["full"]
    out, state = root / "report_call", root / "report_call" / "state.npz"
    first = sweep.run_sweep(
        spec, out, stop_after_chunks=2, evaluate_on_stop=False, progress=False
    )
    assert first.steps == 20 and [s for s, _ in first.evals] == [10]
    before = state.stat().st_mtime_ns
    report_only = dict(resume=True, stop_after_chunks=0, progress=False)
    report = sweep.run_sweep(spec, out, **report_only)
    assert report.steps == 20 and [s for s, _ in report.evals] == [10, 20]
    assert state.stat().st_mtime_ns != before
    before = state.stat().st_mtime_ns
    again = sweep.run_sweep(spec, out, **report_only)
    assert [s for s, _ in again.evals] == [10, 20]
    assert state.stat().st_mtime_ns == before  # evaluated already: nothing written
    np.testing.assert_array_equal(
        again.evals[1][1]["error_cm"], report.evals[1][1]["error_cm"]
    )
    rest = sweep.run_sweep(spec, out, resume=True, progress=False)
    assert rest.steps == 30 and [s for s, _ in rest.evals] == [10, 20, 30]
    for a, b in zip(_leaves(full), _leaves(rest), strict=True):
        np.testing.assert_array_equal(a, b)


def test_window_loss_over_a_smaller_arena_is_refused_at_planning():
    """The window loss's static window is sized for lattices over the code's 1.2 m
    arena: a sweep over a smaller one is rejected before anything compiles, naming
    the arena ("auto" runs the separate loss there instead, tests/pi/test_pi_model)."""

    spec = _spec(
        [{"variant": "rate", **SMALL}],
        model={"loss_reduction": "window"},
        trajectory={**TRAJ, "arena_size": 0.6},
    )
    with pytest.raises(UserError, match="arena_size is 0.6 m"):
        sweep.plan_sweep(spec, n_devices=1)


def test_a_diverging_configuration_is_named_once_and_the_others_train_on(
    tmp_path, capsys
):
    """A configuration whose loss stops being finite (here an absurd learning rate)
    is named once on stderr, its evaluation is NaN, and the one beside it in the
    same vmapped program trains as it does alone (to float32 rounding; bit-equal on
    this machine)."""
    good = {"variant": "rate", **SMALL}
    bad = {**good, "learning_rate": 1e30}
    both = sweep.run_sweep(
        _spec([good, bad], steps=20, chunk=10), tmp_path / "both", progress=False
    )
    err = capsys.readouterr().err
    assert err.count("diverged") == 1 and "learning_rate=1e+30" in err, err
    alone = sweep.run_sweep(
        _spec([good], steps=20, chunk=10), tmp_path / "alone", progress=False
    )
    loss_both, loss_alone = both.history["loss"], alone.history["loss"]
    assert not np.isfinite(loss_both[-1, 1])
    rows = (tmp_path / "both" / "sweep.csv").read_text().splitlines()
    header, bad_row = rows[0].split(","), rows[2].split(",")
    assert bad_row[header.index("error_cm")] == "nan"  # not a decoded error
    np.testing.assert_allclose(loss_both[:, 0], loss_alone[:, 0], rtol=1e-5)
    assert "diverged" not in capsys.readouterr().err
    assert sweep.newly_diverged(np.array([1.0, np.nan, np.inf]), {1}) == [2]


def test_decoded_positions_equal_each_configuration_alone(sweeps):
    """The report's decoded trajectories (padded parameters, one program for the
    sweep) equal each configuration's own unpadded model on the same trajectories."""
    from mpjax.motion.place_cells import decode
    from mpjax.motion.trajectory import sample_trajectories

    full = sweeps["full"]
    plan = full.plan
    trajs = sample_trajectories(
        jax.random.key(plan.spec.settings.eval_seed), plan.traj_cfg, 2
    )
    before = sweep.evaluation._decode_program.cache_info().misses
    for index in range(plan.n_configs):
        true, decoded = sweep.decoded_positions(full, index, 2)
        np.testing.assert_array_equal(true, trajs.position)
        cfg, hp = plan.own_cfgs[index], plan.own_hparams[index]
        state = sweep.config_state(full, index)
        start = step.batch_targets(hp, cfg, trajs.position[:, 0])
        out = jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
            state.params, hp, cfg, trajs.velocity, start
        )
        alone = decode(out.logits, hp.centres, cfg.decode_k)
        assert decoded.shape == (2, plan.traj_cfg.n_steps, 2)
        np.testing.assert_allclose(decoded, alone, atol=1e-5)
    assert sweep.evaluation._decode_program.cache_info().misses - before <= 1


def test_random_centres_sweep_any_cell_count_and_pad_exactly():
    """With random centres a sweep takes cell counts that are no square (10 and 13
    here), and the padded smaller configuration trains as it does alone (float64);
    a lattice spec with the same counts exits with one line."""
    configs = [{"variant": "rate", "n_hidden": 4, "n_place": n} for n in (10, 13)]
    with pytest.raises(UserError, match="perfect square on the lattice layout"):
        _spec(configs)
    with jax.enable_x64(True):
        spec = _spec(configs, steps=20, model={"place_layout": "random"})
        plan = sweep.plan_sweep(spec, n_devices=1, dtype=jnp.float64)
        assert plan.cfg.n_place == 13 and plan.own_hparams[0].centres.shape == (10, 2)
        carry = sweep.init_sweep_carry(plan)
        program = sweep.make_train_program(plan)
        for _ in range(2):
            carry, metrics = program(carry, plan.hparams)
        ref_state, ref_losses = _reference_run(plan, 0, 2, jnp.float64)
        np.testing.assert_allclose(metrics["loss"][0], ref_losses[-1, 0], rtol=1e-9)
        got = jax.device_get(jax.tree_util.tree_map(lambda x: x[0], carry.state))
        real = sweep.unpad_tree(got, jax.eval_shape(lambda: ref_state))
        for a, b in zip(
            jax.tree_util.tree_leaves(real.params),
            jax.tree_util.tree_leaves(ref_state.params),
            strict=True,
        ):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_ratemaps_average_the_samples_per_bin_asked(sweeps):
    """The evaluation bins ``ratemap_samples_per_bin`` positions a bin of fresh
    trajectories (chunks of ``batch_size``, the stream ``fold_in(fold_in(key(
    eval_seed), 1), chunk)``), states it in every record, and its ratemaps are those
    of each configuration's (padded) model binned over those trajectories, one
    trajectory at a time."""
    from mpjax.metrics import gridness

    full, root = sweeps["full"], sweeps["root"]
    plan, settings = full.plan, full.plan.spec.settings
    n_chunks = sweep.evaluation.ratemap_chunks(settings, plan.traj_cfg)
    asked = settings.ratemap_samples_per_bin * settings.ratemap_bins**2
    assert n_chunks == -(-asked // (settings.batch_size * plan.traj_cfg.n_steps))
    per_bin = n_chunks * settings.batch_size * plan.traj_cfg.n_steps / 36
    _, values = full.evals[-1]
    np.testing.assert_allclose(values["ratemap_samples_per_bin"], per_bin)
    assert per_bin >= settings.ratemap_samples_per_bin
    assert np.all((values["ratemap_empty_fraction"] >= 0) & (per_bin > 0))
    key = jax.random.fold_in(jax.random.key(settings.eval_seed), 1)
    trajs = [  # jitted as in the program: eager rounding can move a bin-edge sample
        sweep.evaluation._sample(jax.random.fold_in(key, c), plan.traj_cfg, 4)
        for c in range(n_chunks)
    ]
    velocity = jnp.concatenate([t.velocity for t in trajs])
    position = jnp.concatenate([t.position for t in trajs])
    half = plan.traj_cfg.arena_size / 2
    for index in range(plan.n_configs):
        row = operator.itemgetter(index)
        params = jax.tree_util.tree_map(row, full.carry.state.params)
        hp = jax.tree_util.tree_map(row, plan.hparams)
        start = step.batch_targets(hp, plan.cfg, position[:, 0])
        latent = jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
            params, hp, plan.cfg, velocity, start
        ).latent
        alone = gridness.ratemaps(
            position[:, 1:].reshape(-1, 2),
            latent[:, 1:].reshape(-1, plan.cfg.n_hidden),
            (-half, half, -half, half),
            settings.ratemap_bins,
        )
        real = np.asarray(hp.hidden_mask) > 0
        got = values["ratemaps"][index][real]
        np.testing.assert_allclose(got, np.asarray(alone)[real], rtol=1e-4, atol=1e-6)
    for name in full.names:
        evals = json.loads((root / "full" / "runs" / name / "eval.json").read_text())
        for entry in evals["evals"]:
            assert entry["ratemap_samples_per_bin"] == pytest.approx(per_bin)
            assert 0.0 <= entry["ratemap_empty_fraction"] <= 1.0
    header = (root / "full" / "sweep.csv").read_text().splitlines()[0].split(",")
    assert {"ratemap_samples_per_bin", "ratemap_empty_fraction"} <= set(header)


def test_no_ratemap_samples_bins_the_held_out_trajectories(sweeps):
    """``ratemap_samples_per_bin = 0`` is the evaluation before the setting: the
    ratemaps bin the held-out trajectories (about 1 a bin here); the error is the
    same either way."""
    from mpjax.metrics import gridness

    full = sweeps["full"]
    plan, settings = full.plan, full.plan.spec.settings
    trajs = sweep.eval_trajectories(settings, plan.traj_cfg)
    params = jax.tree_util.tree_map(lambda x: x[0], full.carry.state.params)
    hparams = jax.tree_util.tree_map(lambda x: x[0], plan.hparams)
    half = plan.traj_cfg.arena_size / 2

    def evaluate(n_chunks):
        return jax.jit(
            sweep.evaluation.evaluate_config,
            static_argnames=("cfg", "n_bins", "arena_size", "batch", "traj_cfg")
            + ("ratemap_chunks", "ratemap_chunk"),
        )(
            params,
            hparams,
            trajs.velocity,
            trajs.position,
            cfg=plan.cfg,
            n_bins=settings.ratemap_bins,
            arena_size=plan.traj_cfg.arena_size,
            batch=6,
            traj_cfg=plan.traj_cfg,
            ratemap_key=jax.random.key(0),
            ratemap_chunks=n_chunks,
            ratemap_chunk=settings.batch_size,
        )

    held_out, fresh = evaluate(0), evaluate(3)
    start = step.batch_targets(hparams, plan.cfg, trajs.position[:, 0])
    latent = jax.vmap(model.apply, in_axes=(None, None, None, 0, 0))(
        params, hparams, plan.cfg, trajs.velocity, start
    ).latent
    expected = gridness.ratemaps(
        trajs.position[:, 1:].reshape(-1, 2),
        latent[:, 1:].reshape(-1, plan.cfg.n_hidden),
        (-half, half, -half, half),
        settings.ratemap_bins,
    )
    np.testing.assert_allclose(held_out["ratemaps"], expected, rtol=1e-4, atol=1e-6)
    n_positions = trajs.position.shape[0] * plan.traj_cfg.n_steps
    per_bin = float(held_out["ratemap_samples_per_bin"])
    assert per_bin == pytest.approx(n_positions / 36, rel=1e-6)
    assert float(fresh["ratemap_samples_per_bin"]) == pytest.approx(60 / 36, rel=1e-6)
    assert float(held_out["error_cm"]) == float(fresh["error_cm"])
