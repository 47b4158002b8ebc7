"""A PC run deployed online: the embedder's last latent is exactly the evaluation's
last-step latent (``mpjax.pc.latents.collect``), and the memory bank keeps the
labelled training latents of ``latents.npz``."""

import numpy as np
import pytest
from pc_synthetic import tiny_train_config

from mpjax.errors import UserError
from mpjax.io import atomic_save_npz
from mpjax.pc import data as data_lib
from mpjax.pc import latents as latents_lib
from mpjax.pc import online as pc_online
from mpjax.pc import step, train


@pytest.fixture(scope="module")
def run(tiny_dataset, tmp_path_factory):
    cfg = tiny_train_config(epochs=1)
    out = tmp_path_factory.mktemp("pc_online") / "run"
    train.train(cfg, tiny_dataset, out, progress=False)
    return out


def test_embedder_matches_the_evaluation_latents(run, tiny_dataset):
    tcfg, state, record = train.load_run(run)
    _, source, pi_cfg, place_cfg = train.prepare_source(tcfg)
    setup = step.program_setup(tcfg, int(record["total_steps"]), pi_cfg, place_cfg)
    traj = data_lib.open_trajectories(tiny_dataset)
    length = tcfg.model.seq_len
    windows = data_lib.split_windows(traj, length, "val", tcfg.val_fraction)
    std = tcfg.model.pixel_std
    ref = latents_lib.collect(setup, state, source, traj, windows, 4, std, True)
    batch = data_lib.read_batch(traj, windows, np.arange(windows.robot.size), length)
    embed, model_cfg = pc_online.embedder(run)
    assert model_cfg.seq_len == length
    latents = embed(batch)  # [N, T, D]
    assert latents.shape == (windows.robot.size, length, ref["latent"].shape[1])
    np.testing.assert_allclose(latents[:, -1], ref["latent"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ref["position"], batch["position"][:, -1])
    bad = dict(batch, frames=batch["frames"][:, :, :8, :8])
    with pytest.raises(UserError, match="image size"):
        embed(bad)


def test_memory_bank_keeps_the_landmark_latents(tmp_path):
    rng = np.random.default_rng(0)
    position = rng.uniform(0, 10, (200, 2))
    latent = rng.normal(size=(200, 6)).astype(np.float32)
    atomic_save_npz(
        tmp_path / "latents.npz", train_latent=latent, train_position=position
    )
    marks = np.asarray([[2.0, 2.0], [8.0, 8.0]])
    bank = pc_online.memory_bank(tmp_path, marks, 1.5)
    near = np.linalg.norm(position[:, None] - marks[None], axis=-1)
    keep = near.min(axis=1) <= 1.5
    np.testing.assert_array_equal(np.asarray(bank.embeddings), latent[keep])
    np.testing.assert_array_equal(np.asarray(bank.labels), near[keep].argmin(axis=1))
    with pytest.raises(UserError, match="latents.npz not found"):
        pc_online.memory_bank(tmp_path / "nothing", marks, 1.5)
