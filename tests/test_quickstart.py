"""The README's main job, `mpjax quickstart --smoke`: PI -> data -> PC -> metrics."""

import json

from mpjax import cli


def test_quickstart_smoke_runs_both_stages(tmp_path, capsys):
    out = tmp_path / "qs"
    assert cli.main(["quickstart", "--smoke", "--no-progress", "--out", str(out)]) == 0
    record = json.loads((out / "eval.json").read_text())
    for variant in ("brain", "rate"):
        assert record["pi"][variant]["test_error_cm"] > 0
    for model in ("none", "brain-pi"):
        scores = record["map"][model]
        assert 0.0 < scores["H_mean"] <= 1.0
        assert scores["next_image_error"] > 0
    assert (out / "pi_comparison.png").is_file() and (
        out / "map_comparison.png"
    ).is_file()
    printed = capsys.readouterr().out
    assert "PC + brain-inspired PI" in printed and "| brain |" in printed
