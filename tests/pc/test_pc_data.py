"""Window loader: windows straddle shards, held-out robots, deterministic order."""

import numpy as np

from mpjax.pc import data


def test_windows_splits_and_straddling(tiny_dataset):
    traj = data.open_trajectories(tiny_dataset)
    train = data.split_windows(traj, 10, "train", 0.1, stride=7)
    val = data.split_windows(traj, 10, "val", 0.1)
    assert set(np.unique(train.robot)) == {0, 1, 2, 3, 4}
    assert set(np.unique(val.robot)) == {5}
    assert train.start.max() + 10 <= traj.n_steps
    # window 28..37 straddles the shard boundary at 30
    batch = data.read_batch(
        traj, data.Windows(np.array([2]), np.array([28])), np.array([0]), 10
    )
    whole = np.concatenate([np.asarray(s["frames"][2]) for s in traj.shards])
    np.testing.assert_array_equal(batch["frames"][0], whole[28:38])
    assert batch["velocity"].shape == (1, 10, 3) and batch["time"].dtype == np.float32


def test_loader_order_is_a_function_of_seed_and_epoch(tiny_dataset):
    traj = data.open_trajectories(tiny_dataset)
    windows = data.split_windows(traj, 5, "train", 0.1)
    loader = data.Loader(traj, windows, 5, batch_size=4, seed=3, prefetch=2)
    assert loader.batches_per_epoch == windows.robot.size // 4
    full = [b["position"] for b in loader.epoch(1)]
    again = [b["position"] for b in loader.epoch(1)]
    tail = [b["position"] for b in loader.epoch(1, start_batch=5)]
    other = [b["position"] for b in loader.epoch(2)]
    for a, b in zip(full, again, strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(full[5:], tail, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not all(np.array_equal(a, b) for a, b in zip(full, other, strict=True))
    # early exit from an epoch stops the reader thread cleanly
    for i, _ in enumerate(loader.epoch(0)):
        if i == 1:
            break
