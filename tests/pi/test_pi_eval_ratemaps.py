"""``mpjax pi eval``'s ratemaps average ``ratemap_samples_per_bin`` positions a bin, and
``eval.json`` states the samples per bin and the fraction of empty bins."""

import dataclasses
import math

import jax
import numpy as np
import pytest

from mpjax.errors import UserError
from mpjax.metrics.ratemap import trajectories_for
from mpjax.motion import TrajectoryConfig
from mpjax.pi import model
from mpjax.pi.evaluate import EvalSettings, evaluate_params
from mpjax.pi.model import PIConfig

CFG = PIConfig(n_hidden=8, n_place=16)
TRAJ = TrajectoryConfig(n_steps=5)
SMALL = EvalSettings(
    n_trajectories=20, ratemap_samples_per_bin=30, batch_size=50, bins=6
)


def test_the_ratemap_trajectories_follow_the_samples_per_bin():
    default = EvalSettings().resolved(20)  # 500 a bin over 32 x 32 bins, T = 20
    assert default.ratemap_trajectories == 25_600
    assert default.resolved(20) == default
    fixed = dataclasses.replace(EvalSettings(), ratemap_trajectories=1000)
    assert fixed.resolved(20) == fixed  # a given count is kept
    with pytest.raises(UserError, match="ratemap_trajectories"):
        dataclasses.replace(EvalSettings(), ratemap_trajectories=-1).validate()
    with pytest.raises(UserError, match="ratemap_samples_per_bin"):
        dataclasses.replace(EvalSettings(), ratemap_samples_per_bin=0).validate()


@pytest.mark.parametrize("fixed", [0, 60])
def test_eval_states_the_samples_per_bin(tmp_path, fixed):
    hparams = model.hparams_for_variant("rate", CFG)
    params = model.init(jax.random.key(0), CFG, hparams)
    settings = dataclasses.replace(SMALL, ratemap_trajectories=fixed)
    result = evaluate_params(params, hparams, CFG, TRAJ, settings, out_dir=tmp_path)
    n_traj = fixed or trajectories_for(30, 6, TRAJ.n_steps)
    assert result["settings"]["ratemap_trajectories"] == n_traj
    binned = math.ceil(n_traj / 50) * 50 * TRAJ.n_steps  # whole batches of 50
    assert result["ratemap_samples_per_bin"] == pytest.approx(binned / 36)
    if not fixed:
        assert result["ratemap_samples_per_bin"] >= 30
    counts = np.load(tmp_path / "ratemaps.npz")["counts"]
    assert result["ratemap_empty_fraction"] == float(np.mean(counts == 0))
    for key in ("error_cm", "gridness_hexagonal", "frac_hexagonal_gt_0_3"):
        assert key in result  # the keys of before are all there
