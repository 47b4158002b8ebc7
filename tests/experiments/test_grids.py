"""experiments/grids.py: the smoke report comes from real runs; bad names exit 2."""

import importlib
import json
import math

import numpy as np
import pytest


def _grids():
    return importlib.import_module("experiments.grids")


def test_control_uses_the_published_task():
    grids = _grids()
    tables = grids.configurations(4096)["control-rate"][1]
    model, traj = tables["model"], tables["trajectory"]
    assert math.isclose(model["sigma2"] ** 2 / model["sigma1"] ** 2, 2.0)
    assert model["place_nonnegative"] == "shift"
    assert traj["arena_size"] == 2.2 and traj["dt"] == 0.02
    assert tables["train"]["variant"] == "rate"
    reference = grids.configurations(4096)["control-rate-reference"][1]
    assert reference["model"]["init_distribution"] == "uniform"
    assert reference["model"]["place_layout"] == "random"
    assert reference["trajectory"]["wall_rule"] == "step_first"
    assert grids.CONFIG_ENV["control-rate-reference"] == {
        "JAX_DEFAULT_MATMUL_PRECISION": "highest"
    }
    # the brain control keeps the brain cell's own initialisation
    assert (
        "recurrent_scale" not in grids.configurations(4096)["control-brain"][1]["model"]
    )


def test_unknown_configuration_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _grids().main(["--smoke", "--only", "nope", "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "grids: error: unknown configuration 'nope'" in capsys.readouterr().err


def test_negative_place_seed_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _grids().main(["--smoke", "--place-seed", "-1", "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "--place-seed must be >= 0, got -1" in capsys.readouterr().err


def test_place_cells_below_1_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _grids().main(["--smoke", "--place-cells", "0", "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "--place-cells must be >= 1, got 0" in capsys.readouterr().err


def test_random_centre_settings_reach_only_random_configurations():
    grids = _grids()
    configs = grids.configurations(512)
    random = grids.with_random_centres(configs["control-rate-reference"][1], 3, 512)
    assert random["model"]["n_place"] == 512 and random["model"]["place_seed"] == 3
    assert random["trajectory"] == configs["control-rate-reference"][1]["trajectory"]
    kept = grids.with_random_centres(configs["control-rate-reference"][1], None, None)
    assert kept["model"]["n_place"] == 529 and "place_seed" not in kept["model"]
    lattice = configs["paper-brain"][1]
    assert grids.with_random_centres(lattice, 3, 512) == lattice


def test_the_training_seed_reaches_every_configuration(capsys):
    grids = _grids()
    from mpjax.config import from_dict
    from mpjax.pi.train import TrainSettings

    for name, (_, tables) in grids.configurations(512).items():
        seeded = grids.with_seed(grids.sized(tables, grids.SIZES["cpu"], True), 4)
        assert from_dict(TrainSettings, seeded["train"]).seed == 4, name
        assert grids.with_seed(tables, None) == tables
    with pytest.raises(SystemExit) as stop:
        grids.main(["--smoke", "--seed", "-1"])
    assert stop.value.code == 2
    assert "--seed must be >= 0, got -1" in capsys.readouterr().err


def test_smoke_report(tmp_path):
    work, report = tmp_path / "work", tmp_path / "report"
    grids = _grids()
    argv = [
        "--smoke",
        "--only",
        "paper-brain",
        "--out",
        str(work),
        "--report",
        str(report),
    ]
    assert grids.main(argv) == 0
    result = json.loads((work / "paper-brain" / "eval.json").read_text())
    assert result["step"] == 60
    assert len(result["gridness_hexagonal"]) == 32  # one score per hidden unit
    text = (report / "report.md").read_text()
    assert "| paper-brain |" in text
    for name in ("gridness_histograms.png", "ratemaps.png", "place_codes.png"):
        assert (report / name).stat().st_size > 0
    # a second run trains nothing more and gives the same numbers
    assert grids.main(argv) == 0
    assert json.loads((work / "paper-brain" / "eval.json").read_text()) == result
    assert result["grid_support"] == "disc"
    assert 0.0 <= result["input_axis_fraction"] <= 1.0 and result["w_rec_norm"] > 0.0
    # an eval.json from the box scorer is re-scored from the kept ratemaps
    stale = dict(result, gridness_hexagonal_mean=99.0)
    del stale["grid_support"]
    (work / "paper-brain" / "eval.json").write_text(json.dumps(stale))
    assert grids.rescored(work / "paper-brain", stale) == result
    assert json.loads((work / "paper-brain" / "eval.json").read_text()) == result
    # an evaluation whose ratemaps also binned the start state is evaluated again
    older = dict(result)
    del older["ratemap_states"]
    (work / "paper-brain" / "eval.json").write_text(json.dumps(older))
    assert grids.main(argv) == 0
    again = json.loads((work / "paper-brain" / "eval.json").read_text())
    assert again["ratemap_states"] == "after_each_step" and again["step"] == 60
    # re-scoring kept ratemaps leaves their states as recorded (here: unknown)
    boxed = dict(older, grid_support="box")
    assert "ratemap_states" not in grids.rescored(work / "paper-brain", boxed)


def test_gridness_scorer_smoke(tmp_path):
    """The scorer's synthetic report: grids pass on both supports, a single centred
    field passes square only on the box."""
    script = importlib.import_module("experiments.gridness_scorer")
    assert script.main(["--smoke", "--report", str(tmp_path)]) == 0
    rows = {
        line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:]
        for line in (tmp_path / "report.md").read_text().splitlines()
        if line.startswith("| ") and " | " in line
    }
    box_hex, box_sq, disc_hex, disc_sq = (
        float(v.split()[0].rstrip("|"))
        for v in rows["one field, sigma 1.5 bins, box centre"]
    )
    assert box_sq > 1.0 and abs(disc_sq) < 0.2
    hexagonal = rows["hexagonal grid + noise: 20 maps"]
    assert all(float(hexagonal[i].split()[0]) > 1.0 for i in (0, 2))


def test_weight_diagnostics_count_axis_aligned_inputs(tmp_path):
    angles = np.deg2rad([0.0, 5.0, 45.0, 90.0, 130.0, 178.0, 263.0, 30.0])
    w_in = np.stack([np.cos(angles), np.sin(angles)]) * 0.3
    np.savez(
        tmp_path / "checkpoint.npz",
        **{"params/recurrent/w_in": w_in, "params/recurrent/w_rec": np.eye(8) * 0.5},
    )
    got = _grids().weight_diagnostics(tmp_path)
    assert got["input_axis_fraction"] == pytest.approx(5 / 8)  # 0, 5, 90, 178, 263
    assert got["w_rec_norm"] == pytest.approx(0.5 * np.sqrt(8))
