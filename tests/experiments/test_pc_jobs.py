"""experiments/pc_study.py as jobs: two smoke jobs run in separate work folders (as
on two machines) leave one record each, with the same dataset hash; the report
aggregates the records, names no missing job, and refuses a record of another
recipe; Fig. 5's script reports from the same records."""

import json
import shutil

import numpy as np
from test_pc_study import MODELS, _run, _write_dataset

from experiments import _jobs as J
from mpjax.errors import run_script


def test_dataset_hash_ignores_the_generator_timings(tmp_path):
    data = _write_dataset(tmp_path / "a", robots=2, steps=20)
    other = tmp_path / "b"
    shutil.copytree(data, other)
    meta = json.loads((other / "meta.json").read_text())
    meta["stats"] = {"simulate_s": 12.3, "frames_per_s": 591}
    (other / "meta.json").write_text(json.dumps(meta, indent=2))
    assert J.dataset_hash(data) == J.dataset_hash(other)
    shard = sorted(other.rglob("*.npy"))[0]
    array = np.load(shard)
    array.flat[0] += 1
    np.save(shard, array)
    assert J.dataset_hash(data) != J.dataset_hash(other)


def test_two_jobs_aggregate_into_one_report(tmp_path, capsys):
    report = tmp_path / "records"
    common = ["--smoke", "--frames", "80", "--models", MODELS, "--no-progress"]
    common += ["--report", str(report)]
    assert _run([*common, "--list"]) == 0
    ids = capsys.readouterr().out.split()
    assert len(ids) == 2 and ids[0].endswith("-aliased-none-s0"), ids  # priority
    for i, job in enumerate(ids):
        work = tmp_path / f"machine_{i}"
        _write_dataset(work / "data_aliased", robots=3, steps=80)
        assert _run([*common, "--out", str(work), "--job", job]) == 0
        assert len(list((work / "runs").iterdir())) == 1  # exactly that job
    paths = sorted((report / "jobs").glob("*.json"))
    assert [p.stem for p in paths] == sorted(ids)
    records = [json.loads(p.read_text()) for p in paths]
    assert records[0]["inputs"]["dataset"] == records[1]["inputs"]["dataset"]
    assert len(records[0]["inputs"]["dataset"]["aliased"]) == 64
    for rec in records:
        assert rec["device"] and rec["date"] and "--job" in rec["command"]
        assert set(rec["versions"]) == {"python", "jax", "jaxlib", "numpy", "mujoco"}
        assert rec["timing"]["train_s"] > 0 and rec["timing"]["eval_s"] > 0
        assert {"H_mean", "LCMC_mean", "baselines", "all_steps"} <= set(rec["metrics"])
    capsys.readouterr()
    assert _run([*common, "--list"]) == 0
    assert capsys.readouterr().out.strip() == ""
    assert _run([*common, "--next", "1"]) == 0  # nothing left: trains nothing
    assert _run([*common, "--from-records", str(report)]) == 0
    text = (report / "report.md").read_text()
    assert "Missing jobs (0): none." in text
    assert "baselines on the same held-out frames" in text
    both = tmp_path / "both"
    assert _run([*common[:-1], str(both), "--from-records", f"{report},{report}"]) == 0
    assert (both / "report.md").read_text().count("# Recipe std1 (standardised") == 2
    fig5 = tmp_path / "fig5"
    assert _fig5(["--from", str(report), "--report", str(fig5)]) == 0
    text = (fig5 / "report.md").read_text()
    assert "| PC | 1 |" in text and "| PC + oracle place code | 1 |" in text
    assert "From 2 job records" in text and "PC + velocity input seed 0" in text
    assert (fig5 / "metrics.png").stat().st_size > 1000
    other = dict(records[0], id="unit0-other")
    other["recipe"] = dict(records[0]["recipe"], pixels="unit", version="unit0")
    (report / "jobs" / "unit0-other.json").write_text(json.dumps(other))
    capsys.readouterr()
    assert _run([*common, "--from-records", str(report)]) == 2
    err = capsys.readouterr().err.strip()
    assert "job records of two recipes" in err and "\n" not in err
    assert _fig5(["--from", str(report), "--report", str(fig5)]) == 2
    err = capsys.readouterr().err.strip()
    assert "job records of two recipes" in err and "\n" not in err


def _fig5(argv) -> int:
    from experiments import fig5_constraints

    return run_script(lambda: fig5_constraints.main(argv), "fig5_constraints")
