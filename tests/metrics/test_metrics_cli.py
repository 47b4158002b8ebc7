"""``mpjax metrics neighborhood``: table, files, and one-line errors for bad input."""

import json

import numpy as np

from mpjax.cli import main


def test_neighborhood_command_writes_table_and_plot(tmp_path, capsys):
    rng = np.random.default_rng(0)
    pos = rng.uniform(size=(80, 2))
    lat = np.concatenate([pos, 0.1 * rng.normal(size=(80, 3))], 1).reshape(80, 5, 1)
    np.save(tmp_path / "lat.npy", lat)
    np.savez(tmp_path / "pos.npz", position=pos, other=pos[:3])
    out = tmp_path / "out"
    status = main(
        ["metrics", "neighborhood", str(tmp_path / "lat.npy"),
         f"{tmp_path / 'pos.npz'}:position", "--k", "5,10", "--out", str(out)]
    )  # fmt: skip
    assert status == 0
    text = capsys.readouterr().out
    assert "| 5 |" in text and "| 10 |" in text and "LCMC" in text
    record = json.loads((out / "neighborhood.json").read_text())
    assert record["k"] == [5, 10] and record["n"] == 80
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
