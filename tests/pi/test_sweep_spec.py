"""Sweep specs: products, explicit lists, CLI axes and clear errors (no JAX)."""

import pytest

from mpjax.errors import UserError
from mpjax.pi.sweep.spec import build_spec, load_spec, parse_axis_arg, parse_set_arg


def test_product_crossed_with_explicit_list_and_base():
    spec = build_spec(
        {
            "settings": {"steps": 20, "chunk_steps": 10},
            "base": {"n_place": 16, "alpha": 0.7},
            "axes": {"variant": ["rate", "brain"], "seed": [0, 1, 2]},
            "configs": [{"n_hidden": 8}, {"n_hidden": 4, "lambda_pi": 0.01}],
        }
    )
    assert len(spec.configs) == 2 * 2 * 3
    assert {c["n_hidden"] for c in spec.configs} == {4, 8}
    assert all(c["n_place"] == 16 and c["alpha"] == 0.7 for c in spec.configs)
    assert sum(c.get("weight_decay") == 0.01 for c in spec.configs) == 6  # alias
    names = spec.names()
    assert len(set(names)) == len(names)
    assert names[0].startswith("000_") and "variant=rate" in names[0]


def test_cli_axes_and_sets_override_the_file(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(
        '[settings]\nsteps = 100\nchunk_steps = 50\n[axes]\nvariant = ["rate"]\n'
    )
    spec = load_spec(
        str(path),
        axes=[parse_axis_arg("variant=spike,brain"), parse_axis_arg("hidden=8,16")],
        sets=[parse_set_arg("steps=200"), parse_set_arg("tau_s=0.25")],
    )
    assert spec.settings.steps == 200
    assert [c["variant"] for c in spec.configs] == ["spike", "spike", "brain", "brain"]
    assert [c["n_hidden"] for c in spec.configs] == [8, 16, 8, 16]
    assert all(c["tau_s"] == 0.25 for c in spec.configs)
    assert spec.settings.all_eval_steps() == (200,)


@pytest.mark.parametrize(
    "data, match",
    [
        ({"axes": {"colour": [1]}}, "unknown sweep axis 'colour'"),
        ({"axes": {"n_place": [400, 401]}}, "perfect square"),
        ({"axes": {"alpha": [1.5]}}, "alpha must be in"),
        ({"axes": {"learning_rate": [0.0]}}, "learning_rate must be > 0"),
        ({"axes": {"seed": [0, 0]}}, "repeats a value"),
        ({"axes": {"n_hidden": [2.5]}}, "must be a finite int"),
        ({"settings": {"steps": 105, "chunk_steps": 10}}, "multiple of chunk_steps"),
        ({"settings": {"stepz": 1}}, "unknown config key 'settings.stepz'"),
        ({"grid": {}}, "unknown sweep spec table"),
        ({"configs": [{"n_hidden": 8}, {"n_hidden": 8}]}, "identical"),
        ({"axes": {"variant": ["rate", "lif"]}}, "unknown variant 'lif'"),
        ({"base": {"variant": "lif"}}, "unknown variant 'lif' in base"),
    ],
)
def test_bad_specs_name_the_bad_value(data, match):
    with pytest.raises(UserError, match=match):
        build_spec(data)


def test_command_line_errors_exit_2_with_one_line(capsys, tmp_path):
    from mpjax.cli import main

    out = str(tmp_path / "sweep")
    for argv, match in [
        (["--out", out, "--axis", "variant"], "NAME=V1,V2"),
        (["--out", out, "--axis", "nope=1"], "unknown sweep axis 'nope'"),
        ([str(tmp_path / "missing.toml"), "--out", out], "not found"),
        (["--out", out, "--steps", "0"], "--steps must be >= 1"),
        (["--out", out, "--axis", "n_place=400,401"], "perfect square"),
        (["--out", out, "--set", "chunk_steps=7"], "multiple of chunk_steps"),
    ]:
        assert main(["pi", "sweep", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("mpjax: error:") and match in err[0]
    with pytest.raises(SystemExit) as exit_info:
        main(["pi", "sweep"])  # --out is required
    assert exit_info.value.code == 2


def test_program_groups_pad_each_program_to_its_largest_shape():
    """Every grouping keeps each configuration exactly once, in order, and keys each
    program by the largest hidden size and cell count among its configurations."""
    from mpjax.pi.sweep.spec import PROGRAM_GROUPINGS, program_groups

    configs = [
        {"variant": v, "n_hidden": h, "n_place": p}
        for v in ("rate", "brain")
        for h in (128, 256)
        for p in (400, 900, 3600)
    ] + [{"variant": "spike"}]  # the defaults: 256 / 3600
    expected_programs = {"shape": 6, "one": 1}
    for by in PROGRAM_GROUPINGS:
        groups = program_groups(configs, by)
        assert len(groups) == expected_programs[by], by
        flat = [c for group in groups.values() for c in group]
        assert sorted(map(repr, flat)) == sorted(map(repr, configs)), by
        for (hidden, cells), group in groups.items():
            assert hidden == max(c.get("n_hidden", 256) for c in group), by
            assert cells == max(c.get("n_place", 3600) for c in group), by
    with pytest.raises(UserError, match="'pairs'"):
        program_groups(configs, "pairs")
