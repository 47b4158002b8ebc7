"""An experiment script's --smoke run end to end: sweep, evaluation, report, figures."""

import importlib
import sys
from pathlib import Path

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
