"""experiments/pc_study.py: the paper's union deduplicated, bad input as one line and
exit 2 with nothing written, a study stopped by its time budget and re-run ending with
the parameters of an uninterrupted run, the zero-shot error of the study's PI on its
dataset in the report (computed once), and a figure script reporting from the study
(``--from``, one seed or every seed with t intervals) without training."""

import csv
import importlib
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from mpjax.errors import run_script
from mpjax.io import load_npz
from mpjax.pc import study
from mpjax.pc.evaluate import reported_metrics

ROOT = Path(__file__).resolve().parents[2]
MODELS = "aliased/none,aliased/oracle/kl/0.2"  # two of Fig. 5's models


def _script():
    return importlib.import_module("experiments.pc_study")


def _write_dataset(path: Path, robots: int, steps: int) -> Path:
    """The PC tests' synthetic dataset (16 px) in the generator's layout."""
    sys.path.insert(0, str(ROOT / "tests" / "pc"))
    try:
        spec = importlib.util.spec_from_file_location(
            "pc_conftest", ROOT / "tests" / "pc" / "conftest.py"
        )
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.write_dataset(path, robots=robots, steps=steps, shards=2)
    finally:
        sys.path.remove(str(ROOT / "tests" / "pc"))


def _run(argv) -> int:
    script = _script()
    return run_script(lambda: script.main(argv), "pc_study")


def test_paper_union_is_deduplicated():
    union = study.paper_union()
    names = [m.name for m in union]
    assert len(names) == len(set(names)) == 15
    per_figure = study.figure_models()
    assert set(union) == {m for ms in per_figure.values() for m in ms}
    groups = study.groups(union)
    assert [len(g) for g in groups.values()] == [8, 2, 2, 2, 1]
    assert groups["aliased-velocity"][0].source == "velocity"
    # a source without L_geo carries no loss or lambda
    assert study.model("aliased", "velocity", "mse", 3.0) == study.ModelSpec(
        "aliased", "velocity"
    )
    assert len(study.paper_union((0, 1))) == 30


@pytest.mark.parametrize(
    "models, message",
    [
        ("moon/none", "unknown scene 'moon'"),
        ("aliased/gps", "unknown source 'gps'"),
        ("aliased/brain-pi/huber/0.2", "unknown geo loss 'huber'"),
        ("aliased/brain-pi/kl/0", "lambda must be in (0, 10], got 0"),
        ("aliased/brain-pi/kl/10.5", "lambda must be in (0, 10], got 10.5"),
        ("aliased/oracle/mse-grid/0.2", "needs a PI latent"),
        ("aliased/brain-pi/kl", "not scene/source[/loss/lambda]"),
    ],
)
def test_bad_spec_is_one_line_and_writes_nothing(tmp_path, capsys, models, message):
    out = tmp_path / "study"
    assert _run(["--smoke", "--out", str(out), "--models", models]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pc_study: error: ") and "\n" not in err, err
    assert message in err
    assert not out.exists()


def test_missing_pi_run_is_one_line(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["--smoke", "--out", str(out), "--models", "aliased/brain-pi/kl/0.2"]
    assert _run([*argv, "--pi-dir", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no brain PI run in" in err and "\n" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "recorded, flags, message",
    [
        ({}, [], "--kl-direction paper, not forward"),  # recorded before the choice
        ({"kl_direction": "forward"}, ["--geo-reduction", "mean"], "--geo-reduction"),
    ],
)
def test_study_trained_with_other_losses_is_refused(
    tmp_path, capsys, recorded, flags, message
):
    out = tmp_path / "study"
    out.mkdir()
    before = json.dumps({"models": [], **recorded})
    (out / "study.json").write_text(before)
    assert _run(["--smoke", "--out", str(out), "--models", MODELS, *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pc_study: error: ") and "\n" not in err, err
    assert message in err
    assert (out / "study.json").read_text() == before
    assert sorted(p.name for p in out.iterdir()) == ["study.json"]


def _checkpoints(work: Path) -> dict:
    out = {}
    for run in sorted((work / "runs").iterdir()):
        out[run.name] = load_npz(run / "checkpoint.npz")
        with (run / "metrics.csv").open() as f:
            rows = [
                {k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)
            ]
        out[run.name + "/metrics"] = rows
    return out


def test_budget_stop_and_rerun_equals_uninterrupted(tmp_path, capsys):
    common = ["--smoke", "--frames", "80", "--models", MODELS, "--no-progress"]
    common += ["--train-only", "--report", str(tmp_path / "report")]
    works = {}
    for name in ("straight", "resumed"):
        work = tmp_path / name
        _write_dataset(work / "data_aliased", robots=3, steps=80)
        works[name] = work
    assert _run([*common, "--out", str(works["straight"])]) == 0
    resumed = [*common, "--out", str(works["resumed"])]
    # a zero budget: one step of the first model, then the rest in one call
    assert _run([*resumed, "--time-budget", "0"]) == 0
    runs = sorted((works["resumed"] / "runs").iterdir())
    assert len(runs) == 1 and (runs[0] / "checkpoint.npz").is_file()
    assert _run(resumed) == 0
    text = capsys.readouterr().out
    assert "models x epochs done" in text
    straight, again = _checkpoints(works["straight"]), _checkpoints(works["resumed"])
    assert straight.keys() == again.keys() and len(straight) == 4
    for key, value in straight.items():
        if key.endswith("/metrics"):
            assert value == again[key]
            assert {"train_img_term", "train_geo_term", "geo_img_ratio"} <= set(
                value[0]
            )
            continue
        for leaf, array in value.items():
            np.testing.assert_array_equal(array, again[key][leaf], err_msg=leaf)
    # a re-run of a finished study trains nothing more
    states = sorted((works["resumed"] / "runs").glob("*/checkpoint.npz"))
    before = [p.stat().st_mtime for p in states]
    assert _run(resumed) == 0
    assert [p.stat().st_mtime for p in states] == before


def _figure(name: str):
    return importlib.import_module(f"experiments.{name}")


STUDY_MODELS = "aliased/none,aliased/brain-pi/kl/0.2"


@pytest.fixture(scope="module")
def smoke_study(tmp_path_factory):
    """A finished smoke study of two seeds of a plain and a brain-PI model:
    ``(argv, work, study report folder)``."""
    root = tmp_path_factory.mktemp("smoke_study")
    work = root / "study"
    _write_dataset(work / "data_aliased", robots=3, steps=80)
    argv = ["--smoke", "--frames", "80", "--models", STUDY_MODELS, "--no-progress"]
    argv += ["--pi-steps", "20", "--seeds", "2", "--out", str(work)]
    argv += ["--report", str(root / "study_report")]
    assert _run(argv) == 0
    return argv, work, root / "study_report"


def test_figure_reports_from_the_study_training_nothing(
    smoke_study, tmp_path, capsys, monkeypatch
):
    argv, work, study_report = smoke_study
    assert (work / "fig5_constraints" / "brain-pi").resolve() == (
        work / "runs" / "aliased-brain-pi-kl-0.2-s0"
    ).resolve()
    # the prior's quality: the PI's zero-shot error on the scene's dataset
    prior = json.loads((work / "zero_shot.json").read_text())
    assert [(e["scene"], e["pi"]) for e in prior["entries"]] == [("aliased", "brain")]
    windows = prior["entries"][0]["windows"]
    assert windows["pc"]["steps"] == 9 and windows["pretraining"]["steps"] == 20
    text = (study_report / "report.md").read_text()
    assert "## Prior quality: each PI's zero-shot error" in text
    assert "| aliased | brain | " in text
    before = {p: p.stat().st_mtime for p in work.rglob("*") if p.is_file()}
    assert _run(argv) == 0  # a re-run recomputes nothing
    assert (work / "zero_shot.json").stat().st_mtime == before[work / "zero_shot.json"]
    before = {p: p.stat().st_mtime for p in work.rglob("*") if p.is_file()}
    fig5 = _figure("fig5_constraints")
    report = tmp_path / "fig5"
    flags = ["--smoke", "--frames", "80", "--pi-steps", "20", "--from", str(work)]
    flags += ["--sources", "none,brain-pi", "--report", str(report), "--no-progress"]
    assert run_script(lambda: fig5.main(flags), "fig5_constraints") == 0
    assert (report / "report.md").is_file()
    after = {p: p.stat().st_mtime for p in work.rglob("*") if p.is_file()}
    assert after == before  # nothing trained, evaluated or written in the study
    capsys.readouterr()
    # the study's job records are a source too; smoke output stays out of the reports
    monkeypatch.setattr(fig5.C, "RUNS", tmp_path / "runs")
    from_records = ["--smoke", "--from", str(study_report), "--no-progress"]
    assert run_script(lambda: fig5.main(from_records), "fig5_constraints") == 0
    smoke_report = tmp_path / "runs" / "fig5_constraints-smoke" / "report" / "report.md"
    assert "job records (cards: " in smoke_report.read_text()
    capsys.readouterr()
    (tmp_path / "empty").mkdir()
    not_a_study = ["--smoke", "--from", str(tmp_path / "empty")]
    assert run_script(lambda: fig5.main(not_a_study), "fig5_constraints") == 2
    err = capsys.readouterr().err.strip()
    assert "not a PC study directory" in err and "\n" not in err


def test_figure_reports_every_seed_of_the_study(smoke_study, tmp_path, capsys):
    _, work, study_report = smoke_study
    fig_dir, brain = work / "fig5_constraints", "aliased-brain-pi-kl-0.2"
    for seed in (0, 1):
        assert (fig_dir / f"seed_{seed}" / "brain-pi").resolve() == (
            work / "runs" / f"{brain}-s{seed}"
        ).resolve()
    text = (study_report / "report.md").read_text()
    assert "2 seeds, 95 % t interval" in text
    section = text.split("## fig5_constraints: aliased")[1]
    assert "| aliased-none | 2 | " in section and f"| {brain} | 2 | " in section
    before = {p: p.stat().st_mtime for p in work.rglob("*") if p.is_file()}
    fig5 = _figure("fig5_constraints")
    report = tmp_path / "fig5"
    flags = ["--smoke", "--frames", "80", "--pi-steps", "20", "--from", str(work)]
    flags += ["--sources", "none,brain-pi", "--report", str(report), "--no-progress"]
    assert run_script(lambda: fig5.main([*flags, "--seeds", "2"]), "fig5") == 0
    after = {p: p.stat().st_mtime for p in work.rglob("*") if p.is_file()}
    assert after == before  # nothing trained, evaluated or written in the study
    fig_text = (report / "report.md").read_text()
    assert "2 seeds, 95 % t interval" in fig_text
    assert "| seeds | 0..1 (2 seeds" in fig_text
    rows = {
        line.split(" | ")[0]: line.split(" | ")
        for line in fig_text.splitlines()
        if line.startswith("| PC")
    }
    evals = [
        reported_metrics(
            json.loads((work / "runs" / f"{brain}-s{s}" / "eval.json").read_text())
        )
        for s in (0, 1)
    ]
    row = rows["| PC + brain-inspired PI"]
    assert row[1] == "2" and row[2].count("[") == 1  # H(k): mean [interval]
    assert row[2].startswith(f"{np.mean([e['H_mean'] for e in evals]):.4f} [")
    assert rows["| PC"][3] == "-" and "%" in row[3]
    capsys.readouterr()
    assert run_script(lambda: fig5.main([*flags, "--seeds", "3"]), "fig5") == 2
    err = capsys.readouterr().err.strip()
    assert "no evaluated model" in err and "seed_2" in err and "\n" not in err


def test_a_diverged_run_is_listed_not_evaluated(smoke_study, tmp_path, capsys):
    import shutil

    argv, work, _ = smoke_study
    copy = tmp_path / "study"
    shutil.copytree(work, copy, symlinks=True)
    run = copy / "runs" / "aliased-brain-pi-kl-0.2-s1"
    (run / "eval.json").unlink()
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    rows[-1]["train_loss"] = "nan"
    with (run / "metrics.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    report = tmp_path / "study_report"
    out = argv.index("--out")
    rerun = [*argv[:out], "--out", str(copy), "--report", str(report)]
    assert _run(rerun) == 0
    assert not (run / "eval.json").exists()  # never evaluated
    text = (report / "report.md").read_text()
    assert "## Diverged" in text and "- aliased-brain-pi-kl-0.2-s1" in text
    assert (copy / "fig5_constraints" / "seed_1" / "brain-pi").resolve() == run
    fig5 = _figure("fig5_constraints")
    flags = ["--smoke", "--frames", "80", "--pi-steps", "20", "--from", str(copy)]
    flags += ["--sources", "none,brain-pi", "--report", str(tmp_path / "fig5")]
    assert (
        run_script(lambda: fig5.main([*flags, "--no-progress", "--seeds", "2"]), "f")
        == 0
    )
    fig_text = (tmp_path / "fig5" / "report.md").read_text()
    assert "Diverged (non-finite training loss" in fig_text
    assert "brain-pi seed 1" in fig_text
    assert "| PC + brain-inspired PI | 1 | " in fig_text
