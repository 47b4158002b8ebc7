"""The benchmark scripts' sweep paths build their sweep specs (`--smoke` sizes, CPU):
each names every option `pi_sweep.study_spec` reads, so a new one cannot break them
unseen (`profile_pi.py --sweep` once failed on `leak_grads` only on a GPU lease)."""

import importlib
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_profile_pi_sweep_smoke(monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    profile_pi = importlib.import_module("profile_pi")
    argv = ["--sweep", "2", "--chunk", "2", "--chunks", "1", "--top", "2", "--smoke"]
    assert profile_pi.main(argv) == 0
    assert "sweep of 2 configs" in capsys.readouterr().out
