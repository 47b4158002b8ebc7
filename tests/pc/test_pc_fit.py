"""mpjax.pc.fit: one model from a dataset to its reported metrics, reused when done."""

import dataclasses
import json

from mpjax.pc import fit, train


def test_fit_trains_once_and_reuses_the_evaluation(tiny_dataset, tmp_path):
    cfg = fit.train_config(tiny_dataset, smoke=True, epochs=2, max_steps=4)
    assert cfg.model.image_size == 16 and cfg.model.encoder.stem == "cifar"
    assert cfg.snapshot_epochs == 0  # under 20 epochs: the final checkpoint
    # the baselines are tested in tests/pc/test_pc_pixels.py
    ecfg = dataclasses.replace(fit.eval_config(cfg, smoke=True), baselines=False)
    run = tmp_path / "run"
    first = fit.fit(cfg, tiny_dataset, run, ecfg, progress=False)
    assert train.is_finished(run)
    assert 0.0 < first["H_mean"] <= 1.0 and first["next_image_error"] > 0
    stamps = {p: (run / p).stat().st_mtime_ns for p in ("checkpoint.npz", "eval.json")}
    again = fit.fit(cfg, tiny_dataset, run, ecfg, progress=False)
    assert again == json.loads(json.dumps(first))  # read back, not recomputed
    for name, stamp in stamps.items():
        assert (run / name).stat().st_mtime_ns == stamp, f"{name} was rewritten"


def test_is_finished_needs_a_checkpoint_at_the_last_step(tmp_path):
    assert not train.is_finished(tmp_path)
    (tmp_path / "checkpoint.npz").write_bytes(b"")
    (tmp_path / "config.json").write_text(json.dumps({"total_steps": 8}))
    (tmp_path / "metrics.csv").write_text("epoch,step\n1,4\n")
    assert not train.is_finished(tmp_path)
    (tmp_path / "metrics.csv").write_text("epoch,step\n1,4\n2,8\n")
    assert train.is_finished(tmp_path)
