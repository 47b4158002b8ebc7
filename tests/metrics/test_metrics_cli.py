"""``mpjax metrics neighborhood``: table, files, and one-line errors for bad input."""

import json

import numpy as np

from mpjax.cli import main


def test_neighborhood_command_writes_table_and_plot(tmp_path, capsys):
    # Shapes, k and block size as in test_jit_and_compile_once: one shared compile.
    rng = np.random.default_rng(0)
    pos = rng.uniform(size=(64, 2))
    lat = np.concatenate([pos, 0.1 * rng.normal(size=(64, 7))], 1).reshape(64, 9, 1)
    np.save(tmp_path / "lat.npy", lat)
    np.savez(tmp_path / "pos.npz", position=pos, other=pos[:3])
    out = tmp_path / "out"
    status = main(
        ["metrics", "neighborhood", str(tmp_path / "lat.npy"),
         f"{tmp_path / 'pos.npz'}:position", "--k", "3,8", "--block-size", "16",
         "--out", str(out)]
    )  # fmt: skip
    assert status == 0
    text = capsys.readouterr().out
    assert "| 3 |" in text and "| 8 |" in text and "LCMC" in text
    record = json.loads((out / "neighborhood.json").read_text())
    assert record["k"] == [3, 8] and record["n"] == 64
    assert all(0.8 < h <= 1.0 for h in record["H"])
    assert (out / "neighborhood.png").stat().st_size > 1000
    assert (out / "neighborhood.csv").read_text().startswith("k,T,C,H,LCMC")


def test_neighborhood_command_bad_input(tmp_path, capsys):
    np.save(tmp_path / "a.npy", np.zeros((10, 3)))
    np.save(tmp_path / "b.npy", np.zeros((12, 2)))
    (tmp_path / "junk.npy").write_bytes(b"not an array")
    cases = [
        ([str(tmp_path / "missing.npy"), str(tmp_path / "b.npy")], "not found"),
        ([str(tmp_path / "junk.npy"), str(tmp_path / "b.npy")], "cannot read"),
        ([str(tmp_path / "a.npy"), str(tmp_path / "b.npy")], "10 samples"),
        ([str(tmp_path / "a.npy"), str(tmp_path / "a.npy"), "--k", "5"], "n/2"),
        ([str(tmp_path / "a.npy"), str(tmp_path / "a.npy"), "--k", "x"], "--k"),
    ]
    for argv, message in cases:
        status = main(["metrics", "neighborhood", *argv, "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err.strip().splitlines()
        assert status == 2 and len(err) == 1, (argv, err)
        assert err[0].startswith("mpjax: error:") and message in err[0], err


def test_gridness_command_finds_the_grid_unit(tmp_path, capsys):
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 1, size=(6000, 2))
    th = np.deg2rad([0, 60, 120])
    k = 2 * np.pi / 0.3 * np.stack([np.cos(th), np.sin(th)])  # [2, 3]
    hex_unit = np.cos(pos @ k + 0.3).sum(1)
    noise = rng.normal(size=(6000, 3))
    act = np.stack([noise[:, 0], hex_unit, noise[:, 1], noise[:, 2]], 1)  # 4 units
    np.save(tmp_path / "pos.npy", pos)
    np.save(tmp_path / "act.npy", act)
    status = main(
        ["metrics", "gridness", str(tmp_path / "pos.npy"), str(tmp_path / "act.npy"),
         "--bounds", "0,1,0,1", "--bins", "20", "--out", str(tmp_path / "o")]
    )  # fmt: skip
    assert status == 0
    record = json.loads((tmp_path / "o" / "gridness.json").read_text())
    assert int(np.argmax(record["hexagonal"])) == 1 and record["hexagonal"][1] > 0.5
    assert "| 1 |" in capsys.readouterr().out
    status = main(
        ["metrics", "gridness", str(tmp_path / "pos.npy"), str(tmp_path / "act.npy"),
         "--bounds", "1,0,0,1"]
    )  # fmt: skip
    assert status == 2 and "--bounds" in capsys.readouterr().err
