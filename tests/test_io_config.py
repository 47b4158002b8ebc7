"""Atomic I/O, checkpoints and config loading: round trips and clear errors."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpjax import config, io
from mpjax.errors import UserError


def test_atomic_write_leaves_no_temp_and_replaces(tmp_path):
    target = tmp_path / "sub" / "a.json"
    io.atomic_write_json(target, {"x": np.float32(1.5), "y": np.arange(3)})
    io.atomic_write_json(target, {"x": 2})
    assert target.read_text().strip().startswith("{")
    assert os.listdir(target.parent) == ["a.json"]


def test_failed_write_keeps_old_file(tmp_path):
    target = tmp_path / "a.json"
    io.atomic_write_json(target, {"ok": True})
    with pytest.raises(TypeError):
        io.atomic_write_json(target, {"bad": object()})
    assert '"ok": true' in target.read_text()
    assert os.listdir(tmp_path) == ["a.json"]


def test_csv_table_fills_missing_fields_and_drops_others(tmp_path):
    import csv

    target = tmp_path / "metrics.csv"
    rows = [{"step": 1, "loss": 0.5, "extra": "x"}, {"step": 2}]
    io.atomic_write_csv(target, ("step", "loss"), rows)
    assert target.read_bytes() == b"step,loss\r\n1,0.5\r\n2,\r\n"
    with open(target, newline="") as f:
        assert list(csv.DictReader(f)) == [
            {"step": "1", "loss": "0.5"},
            {"step": "2", "loss": ""},
        ]


def test_figure_is_the_png_savefig_renders(tmp_path):
    import io as bytes_io

    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 1.5))
    fig.subplots().plot([0, 1, 4])
    for options in ({"dpi": 110, "bbox_inches": "tight"}, {"dpi": 60}):
        buffer = bytes_io.BytesIO()
        fig.savefig(buffer, format="png", **options)
        path = io.atomic_write_figure(
            tmp_path / "fig.png",
            fig,
            options["dpi"],
            options.get("bbox_inches"),
        )
        assert path.read_bytes() == buffer.getvalue()
    assert os.listdir(tmp_path) == ["fig.png"]


def test_read_json_names_a_missing_or_corrupt_file(tmp_path):
    target = tmp_path / "config.json"
    with pytest.raises(UserError, match="no config.json in RUN"):
        io.read_json(target, "no config.json in RUN")
    with pytest.raises(UserError, match="file not found"):
        io.read_json(target)
    target.write_text("{not json")
    with pytest.raises(UserError, match="corrupt .*config.json"):
        io.read_json(target)
    target.write_bytes(b"\xff\xfe")
    with pytest.raises(UserError, match="corrupt"):
        io.read_json(target)
    io.atomic_write_json(target, {"a": [1, 2]})
    assert io.read_json(target) == {"a": [1, 2]}


def test_checkpoint_round_trip_with_keys_and_namedtuples(tmp_path):
    from mpjax import optim

    params = {"enc": {"w": jnp.arange(6.0).reshape(2, 3)}, "b": jnp.ones(3)}
    opt = optim.adam(1e-3)
    tree = {"params": params, "opt": opt.init(params), "key": jax.random.key(3)}
    path = io.save_checkpoint(tmp_path / "ckpt.npz", tree, step=np.int64(7))
    restored, extra = io.load_checkpoint(path, tree)
    assert int(extra["step"]) == 7
    np.testing.assert_array_equal(restored["params"]["enc"]["w"], params["enc"]["w"])
    assert isinstance(restored["opt"], optim.AdamState)
    assert jnp.array_equal(
        jax.random.key_data(restored["key"]), jax.random.key_data(tree["key"])
    )


def test_corrupt_and_mismatched_checkpoints_are_user_errors(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(UserError, match="corrupt"):
        io.load_checkpoint(bad, {"w": jnp.zeros(2)})
    with pytest.raises(UserError, match="not found"):
        io.load_checkpoint(tmp_path / "missing.npz", {"w": jnp.zeros(2)})
    good = io.save_checkpoint(tmp_path / "good.npz", {"w": jnp.zeros(2)})
    with pytest.raises(UserError, match="shape"):
        io.load_checkpoint(good, {"w": jnp.zeros(3)})
    with pytest.raises(UserError, match="missing entry 'v'"):
        io.load_checkpoint(good, {"v": jnp.zeros(2)})


@dataclasses.dataclass(frozen=True)
class _Inner:
    sigma: float = 0.1


@dataclasses.dataclass(frozen=True)
class _Cfg:
    steps: int = 10
    name: str = "a"
    flag: bool = False
    sizes: tuple[int, ...] = (1, 2)
    inner: _Inner = _Inner()


def test_config_from_toml_and_errors(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("steps = 5\nsizes = [3, 4]\n[inner]\nsigma = 0.5\n")
    cfg = config.from_dict(_Cfg, config.read_toml(path))
    assert cfg == _Cfg(steps=5, sizes=(3, 4), inner=_Inner(0.5))
    assert config.to_dict(cfg)["sizes"] == [3, 4]
    with pytest.raises(UserError, match="unknown config key 'stepz'"):
        config.from_dict(_Cfg, {"stepz": 1})
    with pytest.raises(UserError, match="inner.sigmaa"):
        config.from_dict(_Cfg, {"inner": {"sigmaa": 1}})
    with pytest.raises(UserError, match="'steps' must be int"):
        config.from_dict(_Cfg, {"steps": "many"})
    path.write_text("steps = = 3")
    with pytest.raises(UserError, match="malformed TOML"):
        config.read_toml(path)


def test_cli_help_lists_commands(capsys):
    from mpjax import cli

    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    assert "COMMAND" in capsys.readouterr().out
