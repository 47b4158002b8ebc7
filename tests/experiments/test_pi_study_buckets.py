"""pi_study.py --buckets under a time budget: how the budget is shared between the
per-shape programs (the sweeps themselves replaced by a recorder: no training)."""

import importlib

import pytest


@pytest.fixture()
def pi_study():
    return importlib.import_module("experiments.pi_study")


def test_buckets_share_the_budget_by_work_and_cap_steps(
    pi_study, monkeypatch, tmp_path
):
    """The largest shape runs first with its share of the budget by work (less room
    for the other compiles); every later shape is capped at the steps the first
    reached, so each figure compares its configurations at one step count."""
    from experiments import _common as C

    configs = pi_study.union_configs()
    calls = []

    def recorded_run(name, group, sub, eval_steps=()):
        shapes = {(c["n_hidden"], c["n_place"]) for c in group}
        assert len(shapes) == 1, "one program per (hidden, cells) shape"
        calls.append(
            dict(
                shape=shapes.pop(),
                n=len(group),
                steps=sub.steps,
                budget=sub.time_budget,
            )
        )
        reached = 120 if len(calls) == 1 else sub.steps  # the first stops early
        meta = dict(n_configs=len(group), steps_run=reached, steps_evaluated=reached)
        return None, [], meta

    monkeypatch.setattr(C, "run", recorded_run)
    monkeypatch.setattr(pi_study, "union_configs", lambda: configs)
    monkeypatch.setattr(pi_study, "EXPERIMENTS", ())  # no reports from no results
    args = ["--smoke", "--buckets", "--steps", "400", "--time-budget", "100"]
    assert pi_study.main([*args, "--out", str(tmp_path)]) == 0

    assert calls[0]["shape"] == (256, 3600), "the largest shape first"
    work = [c["n"] * c["shape"][0] * c["shape"][1] for c in calls]
    share = 100 * 0.85 * work[0] / sum(work)
    assert calls[0]["budget"] == pytest.approx(share, rel=0.01)
    assert calls[0]["steps"] == 400
    assert len(calls) == 8 and all(c["steps"] == 120 for c in calls[1:])
    assert all(c["budget"] <= 100 for c in calls[1:])
