"""mpjax.pc.evaluate: the probes of every state (final checkpoint and snapshots, of one
or several runs) trained in one batched program give the per-state numbers."""

import dataclasses
import json
import shutil

import pytest
from pc_synthetic import tiny_train_config

from mpjax.metrics import probe as probe_lib
from mpjax.pc import evaluate, fit, train

ECFG = dataclasses.replace(
    evaluate.smoke_config(),
    ks=(2, 4, 8),
    probe_steps=30,
    figures=False,
    baselines=False,  # scored per run, not batched (tests/pc/test_pc_pixels.py)
    map_epochs=2,
    position_epochs=2,
)
PER_STATE = dataclasses.replace(ECFG, probe_batch=1)


@pytest.fixture(scope="module")
def two_runs(tiny_dataset, tiny_dataset_other, tmp_path_factory):
    """A tiny run with snapshots of its last two epochs, and a copy of it evaluated on
    a second dataset of the same size (other trajectories, so other latents)."""
    root = tmp_path_factory.mktemp("pceval")
    cfg = tiny_train_config(epochs=2, snapshot_epochs=2)
    train.train(cfg, tiny_dataset, root / "a", progress=False)
    shutil.copytree(root / "a", root / "b")
    return [root / "a", root / "b"], [tiny_dataset, tiny_dataset_other]


def read(run):
    return (
        json.loads((run / "eval.json").read_text()),
        json.loads((run / "epoch_metrics.json").read_text()),
    )


def assert_same(batched, per_state, path="eval.json"):
    """Same keys in the same order, same strings and lists, numbers within 1e-5."""
    assert type(batched) is type(per_state), path
    if isinstance(per_state, dict):
        assert list(batched) == list(per_state), path
        for key in per_state:
            assert_same(batched[key], per_state[key], f"{path}/{key}")
    elif isinstance(per_state, list):
        assert len(batched) == len(per_state), path
        for i, (a, b) in enumerate(zip(batched, per_state, strict=True)):
            assert_same(a, b, f"{path}[{i}]")
    elif isinstance(per_state, float):
        assert batched == pytest.approx(per_state, rel=1e-5, abs=1e-7), path
    else:
        assert batched == per_state, path


def test_batched_evaluation_equals_per_state(two_runs, monkeypatch):
    runs, datasets = two_runs
    expected = []
    for run, data in zip(runs, datasets, strict=True):
        evaluate.evaluate(run, data, cfg=PER_STATE, progress=False)
        expected.append(read(run))
    calls = []
    batched_probes = probe_lib.evaluate_probes

    def counted(keys, *args, **kwargs):
        calls.append(len(keys))
        return batched_probes(keys, *args, **kwargs)

    monkeypatch.setattr(probe_lib, "evaluate_probes", counted)
    figures = dataclasses.replace(ECFG, figures=True)
    summaries = evaluate.evaluate_runs(runs, datasets, figures, progress=False)
    assert calls == [6]  # 2 runs x (final checkpoint + 2 snapshots): one program
    for run, summary, (summary_1, epochs_1) in zip(
        runs, summaries, expected, strict=True
    ):
        summary_b, epochs_b = read(run)
        assert summary_b == json.loads(json.dumps(summary))
        assert summary_b["final_epochs"]["position_epochs"] == [1, 2]
        assert_same(summary_b, summary_1)
        assert_same(epochs_b, epochs_1, "epoch_metrics.json")
        for name in ("neighborhood", "predictions", "probe", "latent_pca"):
            assert (run / "figures" / f"{name}.png").stat().st_size > 1000
    # two datasets: different latents, not one state evaluated twice
    assert summaries[0]["H"] != summaries[1]["H"]
    # current eval.json files are reused, not rewritten
    stamps = [(run / "eval.json").stat().st_mtime_ns for run in runs]
    reported = fit.evaluate_all(runs, datasets, [ECFG, ECFG], progress=False)
    assert [(run / "eval.json").stat().st_mtime_ns for run in runs] == stamps
    for again, summary in zip(reported, summaries, strict=True):
        assert again == json.loads(json.dumps(evaluate.reported_metrics(summary)))
