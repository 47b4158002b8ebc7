"""An experiment script's --smoke run end to end: sweep, evaluation, report, figures;
bad sizes rejected with one line; smoke reports never land in experiments/reports."""

import argparse
import importlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import _common as C

ROOT = Path(__file__).resolve().parents[2]


def test_smoke_reports_go_under_runs():
    smoke = argparse.Namespace(smoke=True, report=None, out=None)
    full = argparse.Namespace(smoke=False, report=None, out=None)
    assert (
        C.report_dir("fig2_pc_maps", smoke) == C.RUNS / "fig2_pc_maps-smoke" / "report"
    )
    assert C.work_dir("fig2_pc_maps", smoke) == C.RUNS / "fig2_pc_maps-smoke"
    assert C.report_dir("fig2_pc_maps", full) == C.REPORTS / "fig2_pc_maps"
    given = argparse.Namespace(smoke=True, report="/tmp/r", out="/tmp/w")
    assert C.report_dir("x", given) == Path("/tmp/r")
    assert C.work_dir("x", given) == Path("/tmp/w")


def test_one_parser_records_the_command_and_rejects_bad_flags(capsys):
    p = C.parser("fig5_constraints", "PC sources", "pc")
    args = p.parse_args(["--smoke", "--frames", "20"])
    assert args.command == "python -m experiments.fig5_constraints --smoke --frames 20"
    with pytest.raises(SystemExit) as exit_info:
        p.parse_args(["--no-such-flag"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fig5_constraints: error: ") and "\n" not in err
    meta = C.provenance("fig5_constraints", args, "smoke", [("seed", "0")])
    head = C.header("Figure 5", meta)
    assert head.startswith(C.SMOKE_NOTE)
    for field in ("command", "device", "date", "size", "seed"):
        assert f"| {field} |" in head


def test_pi_header_states_the_step_of_the_evaluation():
    """A PI report whose last evaluation is older than its training says so."""
    args = C.parser("fig4_capacity", "capacity", "pi").parse_args([])
    meta = C.pi_meta("fig4_capacity", args, 41_000, 500_000, 3, 72)
    assert "test evaluation" not in C.header("Figure 4", meta)
    head = C.header("Figure 4", dict(meta, steps_evaluated=10_000))
    assert "| test evaluation | at 10,000 steps |" in head
    assert "those of the evaluation at 10,000 steps" in head and "to 41,000" in head
    head = C.header("Figure 4", dict(meta, steps_evaluated=41_000))
    assert "| test evaluation | at 41,000 steps |" in head
    assert "those of the evaluation" not in head


def test_figS1_smoke_writes_report(tmp_path, capsys):
    script = importlib.import_module("experiments.figS1_convergence")
    report_dir = tmp_path / "report"
    args = ["--smoke", "--out", str(tmp_path / "sweep"), "--report", str(report_dir)]
    assert script.main(args) == 0
    report = (report_dir / "report.md").read_text()
    assert "smoke" in report.lower()
    assert "`python -m experiments.figS1_convergence --smoke --out" in report
    pngs = sorted(p.name for p in report_dir.glob("*.png"))
    assert pngs, "the report has figures"
    for name in pngs:  # every figure the report embeds exists
        assert name in report
    assert "error" in capsys.readouterr().out.lower()
    # --max-chunks 0: the same report from the checkpoint, nothing trained or saved
    state = tmp_path / "sweep" / "state.npz"
    before = state.stat().st_mtime_ns
    again = tmp_path / "again"
    args = ["--smoke", "--out", str(tmp_path / "sweep"), "--report", str(again)]
    assert script.main([*args, "--max-chunks", "0"]) == 0
    assert state.stat().st_mtime_ns == before
    table = report.split("## Figures")[0].split("| jax / python |")[1]
    assert table in (again / "report.md").read_text()


@pytest.mark.parametrize(
    "script, argv, words",
    [
        (
            "fig3_pi_variants",
            ["--smoke", "--seeds", "0"],
            "--seeds must be >= 1, got 0",
        ),
        (
            "pi_study",
            ["--smoke", "--max-chunks", "-1"],
            "the chunks to run (--max-chunks) must be >= 0, got -1",
        ),
        (
            "fig4_capacity",
            ["--smoke", "--time-budget", "-1"],
            "the time budget (--time-budget) must be >= 0 seconds, got -1.0",
        ),
        ("fig5_constraints", ["--epochs", "0"], "--epochs must be >= 1, got 0"),
        ("fig2_pc_maps", ["--frames", "5"], "--frames must be >= 12, got 5"),
    ],
)
def test_scripts_reject_bad_sizes_with_one_line(tmp_path, script, argv, words):
    """Experiment scripts turn a UserError into one stderr line and exit status 2,
    before any work (nothing written)."""
    out = tmp_path / "work"
    result = subprocess.run(
        [sys.executable, "-m", f"experiments.{script}", *argv, "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert result.stderr.strip() == f"{script}: error: {words}"
    assert not out.exists()


def test_pi_reports_give_95_percent_t_intervals_over_seeds():
    # mean 2, sd 1, n 3: half-width t_{0.975, 2} / sqrt(3) = 4.303 / 1.732 = 2.484
    assert C.fmt_interval(C.seed_interval([1.0, 2.0, 3.0])) == "2.00 [-0.48, 4.48]"
    assert C.fmt_interval(C.seed_interval([1.5, float("nan")])) == "1.50"  # one seed
    assert C.fmt_interval(C.seed_interval([])) == "n/a"


def test_pi_figure_reports_write_from_several_seeds(tmp_path):
    """Every PI figure's report is written from two seeds of its configurations
    (synthetic results, no training), and gives its test errors as intervals."""
    pi_study = importlib.import_module("experiments.pi_study")
    rng = np.random.default_rng(0)
    steps = np.array([1000, 2000])
    meta = dict(
        command="pi_study.py",
        device="cpu",
        date="2026-01-01 00:00 UTC",
        jax="0",
        python="3",
        size="full",
        steps_run=2000,
        steps_planned=2000,
        seeds=2,
        n_configs=4,
    )
    for exp in pi_study.EXPERIMENTS:
        results = []
        for i, config in enumerate(
            {**c, "seed": s} for c in exp.configs() for s in (0, 1)
        ):
            values = dict(
                error_cm=np.float32(1.0 + 0.1 * i),
                ratemaps=rng.random((8, 6, 6), np.float32),
                hex=rng.uniform(-0.5, 0.8, 8).astype(np.float32),
                square=rng.uniform(-0.5, 0.8, 8).astype(np.float32),
            )
            history = {k: rng.random(2) for k in ("error_cm", "loss_mean")}
            evals = [(int(s), values) for s in steps]
            results.append(C.ConfigResult(i, f"c{i}", config, steps, history, evals))
        text = exp.report(results, meta, tmp_path / exp.NAME)
        assert (tmp_path / exp.NAME / "report.md").read_text() == text
        assert re.search(r"\d\.\d\d \[-?\d+\.\d\d, \d+\.\d\d\]", text), exp.NAME
