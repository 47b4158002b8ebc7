"""The rate PI model on the Sorscher et al. (2019) task vs their PyTorch model: the
same ``nn.RNN(relu, bias=False)`` between ``Linear`` encoder and decoder, the softmax
difference-of-Gaussians code shifted by its minimum, cross-entropy plus
``wd ||W_hh||^2``. Loss and every gradient agree in float64."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mpjax.motion import TrajectoryConfig, sample_trajectories  # noqa: E402
from mpjax.pi import model, step  # noqa: E402
from mpjax.pi.model import PIConfig  # noqa: E402

N, NP, T, B, SIGMA, WD = 32, 64, 12, 6, 0.12, 1e-4


def reference_code(pos, centres):
    """Sorscher et al.'s ``PlaceCells.get_activation`` (DoG, surround_scale 2)."""
    d2 = ((pos[..., None, :] - centres) ** 2).sum(-1)
    out = torch.softmax(-d2 / (2 * SIGMA**2), -1)
    out = out - torch.softmax(-d2 / (2 * 2 * SIGMA**2), -1)
    out = out + torch.abs(out.min(-1, keepdim=True).values)
    return out / out.sum(-1, keepdim=True)


def reference_loss(w, velocity, position, centres):
    """Their ``RNN.compute_loss`` (time-major ``nn.RNN``) for weights ``w``."""
    rnn = torch.nn.RNN(2, N, nonlinearity="relu", bias=False).double()
    with torch.no_grad():
        rnn.weight_ih_l0.copy_(w["w_in"].T)
        rnn.weight_hh_l0.copy_(w["w_rec"].T)
    h0 = (reference_code(position[:, 0], centres) @ w["encoder"])[None]
    g, _ = rnn(velocity.transpose(0, 1), h0)
    y = reference_code(position[:, 1:].transpose(0, 1), centres)
    log_yhat = torch.log(torch.softmax(g @ w["decoder"], -1))
    loss = -(y * log_yhat).sum(-1).mean() + WD * (rnn.weight_hh_l0**2).sum()
    loss.backward()
    grads = {k: w[k].grad for k in ("encoder", "decoder")}
    grads["w_in"] = rnn.weight_ih_l0.grad.T
    grads["w_rec"] = rnn.weight_hh_l0.grad.T
    return loss, grads


@pytest.mark.parametrize("gradient", ["fused", "autodiff"])
def test_rate_model_matches_the_reference_pytorch_model(gradient):
    jax.config.update("jax_enable_x64", True)
    try:
        cfg = PIConfig(
            n_hidden=N, n_place=NP, sigma1=SIGMA, sigma2=SIGMA * math.sqrt(2),
            place_nonnegative="shift", place_layout="random", gradient=gradient,
            loss_reduction="separate",
        )  # fmt: skip
        hp = model.hparams_for_variant("rate", cfg, arena_size=2.2, weight_decay=WD)
        f64 = lambda tree: jax.tree_util.tree_map(  # noqa: E731
            lambda x: jnp.asarray(x, jnp.float64), tree
        )
        hp = f64(hp)
        params = f64(model.init(jax.random.key(0), cfg, hp))
        params["recurrent"]["w_in"] = params["recurrent"]["w_in"] * 30.0  # mixed ReLU
        traj_cfg = TrajectoryConfig(
            arena_size=2.2, dt=0.02, speed_scale=0.13 * 2 * math.pi, turn_std=11.52,
            n_steps=T, wall_rule="step_first",
        )  # fmt: skip
        traj = f64(sample_trajectories(jax.random.key(1), traj_cfg, B))
        (loss, _), grads = jax.value_and_grad(step.loss_fn, has_aux=True)(
            params, hp, cfg, traj
        )
    finally:
        jax.config.update("jax_enable_x64", False)
    t = lambda x: torch.tensor(np.asarray(x), dtype=torch.float64)  # noqa: E731
    w = {
        "encoder": t(params["encoder"]["w"]).requires_grad_(),
        "w_in": t(params["recurrent"]["w_in"]),
        "w_rec": t(params["recurrent"]["w_rec"]),
        "decoder": t(params["decoder"]["w"]).requires_grad_(),
    }
    ref_loss, ref_grads = reference_loss(
        w, t(traj.velocity), t(traj.position), t(hp.centres)
    )
    assert abs(float(loss) - float(ref_loss)) < 1e-9
    ours = {
        "encoder": grads["encoder"]["w"],
        "decoder": grads["decoder"]["w"],
        "w_in": grads["recurrent"]["w_in"],
        "w_rec": grads["recurrent"]["w_rec"],
    }
    for name, want in ref_grads.items():
        want = want.numpy()
        err = np.max(np.abs(np.asarray(ours[name]) - want)) / np.max(np.abs(want))
        assert err < 1e-9, (name, err)
