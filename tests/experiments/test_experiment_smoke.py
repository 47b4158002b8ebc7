"""An experiment script's --smoke run end to end: sweep, evaluation, report, figures;
bad sizes rejected with one line."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_figS1_smoke_writes_report(tmp_path, capsys):
    sys.path.insert(0, str(ROOT))
    try:
        script = importlib.import_module("experiments.figS1_convergence")
    finally:
        sys.path.remove(str(ROOT))
    report_dir = tmp_path / "report"
    args = ["--smoke", "--out", str(tmp_path / "sweep"), "--report", str(report_dir)]
    assert script.main(args) == 0
    report = (report_dir / "report.md").read_text()
    assert "smoke" in report.lower()
    pngs = sorted(p.name for p in report_dir.glob("*.png"))
    assert pngs, "the report has figures"
    for name in pngs:  # every figure the report embeds exists
        assert name in report
    assert "error" in capsys.readouterr().out.lower()


@pytest.mark.parametrize(
    "script, argv, words",
    [
        (
            "fig3_pi_variants",
            ["--smoke", "--seeds", "0"],
            "--seeds must be >= 1, got 0",
        ),
        ("fig5_constraints", ["--epochs", "0"], "--epochs must be >= 1, got 0"),
    ],
)
def test_scripts_reject_bad_sizes_with_one_line(tmp_path, script, argv, words):
    """Experiment scripts turn a UserError into one stderr line and exit status 2,
    before any work (nothing written)."""
    out = tmp_path / "work"
    result = subprocess.run(
        [sys.executable, f"experiments/{script}.py", *argv, "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert result.stderr.strip() == f"{script}: error: {words}"
    assert not out.exists()
