"""The grid-cell control on the reference code: Sorscher et al.'s own PyTorch RNN,
trained by their code and scored by mpjax's ratemaps and gridness.

``--reference-code`` is a checkout of ganguli-lab/grid-pattern-formation; its
``model.py``, ``place_cells.py`` and ``trajectory_generator.py`` are imported unchanged
and trained with ``main.py``'s defaults (4096 ReLU units, 512 random place cells, sigma
0.12 m, surround scale 2, weight decay 1e-4, Adam 1e-4, batch 200, 20 steps, 2.2 m box,
100 x 1000 steps) by the loop of its ``trainer.py``. The trained weights are then
evaluated exactly as an mpjax run (:func:`mpjax.pi.evaluate.evaluate_params`: test
error, ratemaps of ``g_2 .. g_{T+1}``, disc-support gridness), with the reference's 512
centres as the real cells of a padded 529-cell code. So a difference between this run
and ``python -m experiments.grids --only control-rate-reference`` is in the training,
not in the measurement.

    python -m experiments.grids_reference --reference-code PATH               # GPU
    python -m experiments.grids_reference --reference-code PATH --time-budget 500
    python -m experiments.grids_reference --reference-code PATH --cpu    # 512 units
    python -m experiments.grids_reference --reference-code PATH --smoke       # CPU

``--trainer mpjax --centres-seed N`` trains mpjax on 512 centres drawn as the reference
draws them but with NumPy seed ``N``: whether grids need the reference's own sample.

Needs torch (the ``bench`` extra). Re-running the same command resumes from
``--out``'s checkpoint.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np

from experiments import _common as C
from experiments.grids import configurations, weight_stats
from mpjax.errors import UserError, require
from mpjax.io import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    load_checkpoint,
    save_checkpoint,
)
from mpjax.motion import TrajectoryConfig
from mpjax.pi import model
from mpjax.pi.evaluate import EvalSettings, evaluate_params
from mpjax.pi.step import init_train_state, make_train_chunk
from mpjax.pi.train import run_keys

NAME = "grids_reference"
N_PLACE = 512  # the reference's place cells; mpjax pads them to 23 x 23 = 529 slots
FULL = dict(hidden=4096, batch=200, steps=100_000, log_every=500)
CPU = dict(hidden=512, batch=100, steps=20_000, log_every=1000)  # grids.py --cpu's size
SMOKE = dict(hidden=64, batch=20, steps=200, log_every=50)


def reference_options(hidden: int, batch: int, device: str) -> SimpleNamespace:
    """``main.py``'s argument defaults (with ``Ng`` and ``batch_size`` as given)."""
    return SimpleNamespace(
        n_epochs=100,
        n_steps=1000,
        batch_size=batch,
        sequence_length=20,
        learning_rate=1e-4,
        Np=N_PLACE,
        Ng=hidden,
        place_cell_rf=0.12,
        surround_scale=2,
        RNN_type="RNN",
        activation="relu",
        weight_decay=1e-4,
        DoG=True,
        periodic=False,
        box_width=2.2,
        box_height=2.2,
        device=device,
    )


def import_reference(path: Path):
    """The reference's ``(PlaceCells, TrajectoryGenerator, RNN)``."""
    for f in ("model.py", "place_cells.py", "trajectory_generator.py"):
        require((path / f).is_file(), f"--reference-code {path}: no {f} there")
    sys.path.insert(0, str(path))
    from model import RNN
    from place_cells import PlaceCells
    from trajectory_generator import TrajectoryGenerator

    return PlaceCells, TrajectoryGenerator, RNN


def reference_commit(path: Path) -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"


def train(args, size: dict, work: Path) -> dict:
    """Train with the reference's loop until ``size["steps"]`` or the time budget;
    checkpoint (model, Adam, both RNG states, log) to ``work/checkpoint.pt``."""
    import torch

    PlaceCells, TrajectoryGenerator, RNN = import_reference(args.reference_code)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    opts = reference_options(size["hidden"], size["batch"], device)
    torch.manual_seed(args.seed)
    place_cells = PlaceCells(opts)  # seeds NumPy with 0, as the reference does
    require(
        np.allclose(place_cells.us.cpu().numpy(), reference_centres(), atol=1e-6),
        "the reference code's place-cell centres differ from reference_centres()",
    )
    net = RNN(opts, place_cells).to(device)
    optimizer = torch.optim.Adam(net.parameters(), lr=opts.learning_rate)
    checkpoint = work / "checkpoint.pt"
    rows, step = [], 0
    if checkpoint.exists():
        state = torch.load(checkpoint, weights_only=False)
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        np.random.set_state(state["numpy_rng"])
        torch.set_rng_state(state["torch_rng"])
        rows, step = state["rows"], state["step"]
        print(f"resumed at step {step}", flush=True)
    batches = TrajectoryGenerator(opts, place_cells).get_generator()
    start, loss_sum, err_sum, n = time.monotonic(), 0.0, 0.0, 0
    while step < size["steps"]:
        if args.time_budget and time.monotonic() - start > args.time_budget:
            break
        inputs, pc_outputs, pos = next(batches)
        net.zero_grad()
        loss, err = net.compute_loss(inputs, pc_outputs, pos)
        loss.backward()
        optimizer.step()
        step, loss_sum, err_sum, n = (
            step + 1,
            loss_sum + loss.item(),
            err_sum + err.item(),
            n + 1,
        )
        if step % size["log_every"] == 0:
            l2 = float((net.RNN.weight_hh_l0.detach() ** 2).sum())
            rows.append(
                dict(
                    step=step,
                    loss=loss_sum / n,
                    err_cm=100 * err_sum / n,
                    l2_w_rec=l2,
                    seconds=time.monotonic() - start,
                )
            )
            print(json.dumps(rows[-1]), flush=True)
            loss_sum, err_sum, n = 0.0, 0.0, 0
    tmp = checkpoint.with_suffix(".tmp")
    torch.save(
        dict(
            model=net.state_dict(),
            optimizer=optimizer.state_dict(),
            numpy_rng=np.random.get_state(),
            torch_rng=torch.get_rng_state(),
            rows=rows,
            step=step,
        ),
        tmp,
    )
    tmp.replace(checkpoint)
    weights = {k: v.detach().cpu().numpy() for k, v in net.state_dict().items()}
    return dict(
        step=step,
        rows=rows,
        weights=weights,
        centres=place_cells.us.cpu().numpy(),
        torch=torch.__version__,
        device=torch.cuda.get_device_name() if device == "cuda" else "cpu",
        tf32=dict(
            matmul=torch.backends.cuda.matmul.allow_tf32,
            cudnn=torch.backends.cudnn.allow_tf32,
        ),
    )


def reference_centres(seed: int = 0) -> np.ndarray:
    """The reference's ``PlaceCells`` centres: ``np.random.seed(seed)`` (the
    reference's is 0), then 512 x and 512 y coordinates uniform over the 2.2 m box."""
    rng = np.random.RandomState(seed)
    x = rng.uniform(-1.1, 1.1, (N_PLACE,))
    y = rng.uniform(-1.1, 1.1, (N_PLACE,))
    return np.stack([x, y], axis=-1).astype(np.float32)


def mpjax_task(centres: np.ndarray, hidden: int, unroll: int = 1):
    """``(hparams, cfg, trajectory config)`` of the reference task in mpjax's rate
    model: ``grids.py``'s ``control-rate-reference`` (PyTorch's default initialisation,
    the reference walk) with ``centres [512, 2]`` the real cells of its 529-cell
    code."""
    tables = configurations(hidden)["control-rate-reference"][1]
    cfg = model.PIConfig(**tables["model"], loss_reduction="separate", unroll=unroll)
    require(cfg.n_place >= N_PLACE, f"{cfg.n_place} place cells hold no {N_PLACE}")
    padded = np.zeros((cfg.n_place, 2), np.float32)
    padded[:N_PLACE] = centres
    mask = (np.arange(cfg.n_place) < N_PLACE).astype(np.float32)
    train = tables["train"]
    hp = model.hparams_for_variant(
        train["variant"], cfg, arena_size=2.2, place_mask=mask, centres=padded,
        learning_rate=train["learning_rate"], weight_decay=train["weight_decay"],
    )  # fmt: skip
    return hp, cfg, TrajectoryConfig(**tables["trajectory"])


def mpjax_model(weights: dict, centres: np.ndarray, hidden: int):
    """``(params, hparams, cfg, trajectory config)``: the reference's weights
    (PyTorch layout) in :func:`mpjax_task`'s model."""
    hp, cfg, traj_cfg = mpjax_task(centres, hidden)
    pad = cfg.n_place - N_PLACE
    params = model.init(jax.random.key(0), cfg, hp)
    params["encoder"]["w"] = jnp.asarray(
        np.pad(weights["encoder.weight"].T, ((0, pad), (0, 0)))
    )
    params["recurrent"]["w_in"] = jnp.asarray(weights["RNN.weight_ih_l0"].T)
    params["recurrent"]["w_rec"] = jnp.asarray(weights["RNN.weight_hh_l0"].T)
    params["decoder"]["w"] = jnp.asarray(
        np.pad(weights["decoder.weight"].T, ((0, 0), (0, pad)))
    )
    return params, hp, cfg, traj_cfg


def train_mpjax(args, size: dict, work: Path) -> dict:
    """The same task trained by mpjax's PI step (:func:`mpjax.pi.step.
    make_train_chunk`, one chunk per log row) on mpjax's trajectory sampler; resumes
    from ``work/checkpoint.npz``."""
    checkpoint, log_path = work / "checkpoint.npz", work / "log.json"
    task = work / "centres.json"  # a checkpoint resumes only on its own centres
    if checkpoint.exists() and task.exists():
        drawn = json.loads(task.read_text())["centres_seed"]
        require(
            drawn == args.centres_seed,
            f"--out {work} holds a run on centres seed {drawn}, not "
            f"--centres-seed {args.centres_seed}",
        )
    atomic_write_json(task, {"centres_seed": args.centres_seed})
    centres = reference_centres(args.centres_seed)
    hp, cfg, traj_cfg = mpjax_task(centres, size["hidden"], args.unroll)
    init_key, data_key = run_keys(args.seed)
    state = init_train_state(init_key, cfg, hp)
    rows = []
    if checkpoint.exists():
        state, _ = load_checkpoint(checkpoint, state)
        rows = [r for r in json.loads(log_path.read_text()) if r["step"] <= state.step]
        print(f"resumed at step {int(state.step)}", flush=True)
    chunk = make_train_chunk(cfg, traj_cfg, size["batch"], size["log_every"])
    start = time.monotonic()
    while int(state.step) < size["steps"]:
        if args.time_budget and time.monotonic() - start > args.time_budget:
            break
        state, metrics = chunk(state, data_key, hp)
        metrics = jax.device_get(metrics)
        rows.append(
            dict(step=int(state.step), loss=float(metrics["loss_mean"]),
                 err_cm=float(metrics["error_cm"]), l2_w_rec=float(metrics["l2"]),
                 seconds=time.monotonic() - start)
        )  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    save_checkpoint(checkpoint, state)
    atomic_write_json(log_path, rows)
    return dict(
        step=int(state.step), rows=rows, params=state.params, task=(hp, cfg, traj_cfg)
    )


def report(out: Path, meta: dict, result: dict, trained: dict, size: dict) -> None:
    plt = C.pyplot()
    hexa = np.asarray(result["gridness_hexagonal"])
    square = np.asarray(result["gridness_square"])
    fig, axes = plt.subplots(1, 2, figsize=(8, 3))
    for ax, values, name in ((axes[0], hexa, "hexagonal"), (axes[1], square, "square")):
        ax.hist(values[np.isfinite(values)], bins=40, color="0.4")
        ax.axvline(0.3, color="r", lw=0.8)
        ax.set_xlabel(f"{name} gridness (disc)")
    axes[0].set_ylabel("units")
    C.save_figure(fig, out / "gridness.png")
    rows = trained["rows"]
    log = [
        "| step | loss | decoded error (cm) | ‖W_rec‖² | seconds |",
        "| --- | --- | --- | --- | --- |",
    ]
    stride = max(1, len(rows) // 20)
    for r in rows[::stride] + ([rows[-1]] if rows and (len(rows) - 1) % stride else []):
        log.append(
            f"| {r['step']} | {r['loss']:.5f} | {r['err_cm']:.1f} "
            f"| {r['l2_w_rec']:.3g} | {r['seconds']:.0f} |"
        )
    who = "the reference code" if result["trainer"] == "reference" else "mpjax"
    text = C.header(f"Grid-cell control: Sorscher et al.'s task trained by {who}", meta)
    text += "\n".join(
        [
            f"Training: {trained['step']:,} of {size['steps']:,} steps; "
            f"the uniform prediction's loss is ln {N_PLACE} = {math.log(N_PLACE):.5f}.",
            "",
            "## Scored by mpjax (test error, disc gridness of g_2..g_{T+1})",
            "",
            "| test error (cm) | decoding floor (cm) | hex mean | hex > 0.3 "
            "| square mean | square > 0.3 | W_in within 10 deg of an axis "
            "| norm of W_rec |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
            f"| {result['error_cm']:.2f} | {result['decoding_floor_cm']:.2f} "
            f"| {result['gridness_hexagonal_mean']:.3f} "
            f"| {100 * result['frac_hexagonal_gt_0_3']:.1f} % "
            f"| {result['gridness_square_mean']:.3f} "
            f"| {100 * result['frac_square_gt_0_3']:.1f} % "
            f"| {100 * result['input_axis_fraction']:.0f} % "
            f"| {result['w_rec_norm']:.3g} |",
            "",
            "![ratemaps](ratemaps.png)",
            "",
            "![gridness](gridness.png)",
            "",
            "## Training log (loss: mean over each logging interval)",
            "",
            *log,
            "",
        ]
    )
    atomic_write_text(out / "report.md", text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.grids_reference",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument(
        "--reference-code",
        type=Path,
        required=True,
        help="checkout of ganguli-lab/grid-pattern-formation",
    )
    parser.add_argument("--smoke", action="store_true", help="tiny CPU pipeline check")
    parser.add_argument(
        "--cpu", action="store_true", help="CPU reduced size: 512 units, batch 100"
    )
    parser.add_argument(
        "--out", type=Path, help="work folder (checkpoint, eval.json, ratemaps.npz)"
    )
    parser.add_argument("--report", type=Path, help="report folder")
    parser.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="seconds of training in this run (then evaluate)",
    )
    parser.add_argument(
        "--reference-commit",
        help="the code's commit, where --reference-code is not a git checkout",
    )
    parser.add_argument(
        "--trainer",
        choices=("reference", "mpjax"),
        default="reference",
        help="train with the reference code, or the same task with mpjax's PI step",
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="training steps (default: the size's)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the init")
    parser.add_argument(
        "--centres-seed",
        type=int,
        default=0,
        help="--trainer mpjax: draw the 512 centres as the reference does with this "
        "NumPy seed instead of its 0 (the default work and report folders are then "
        "their own)",
    )
    parser.add_argument(
        "--unroll", type=int, default=1, help="mpjax trainer's scan unroll (GPU: 20)"
    )
    parser.add_argument("--ratemap-trajectories", type=int, default=20_000)
    args = parser.parse_args(argv)
    try:
        require(
            args.time_budget is None or args.time_budget > 0,
            f"--time-budget must be positive, got {args.time_budget}",
        )
        require(args.unroll >= 1, f"--unroll must be >= 1, got {args.unroll}")
        require(
            args.centres_seed >= 0,
            f"--centres-seed must be >= 0, got {args.centres_seed}",
        )
        require(
            args.centres_seed == 0 or args.trainer == "mpjax",
            f"--centres-seed {args.centres_seed} needs --trainer mpjax (the reference "
            "code draws its centres with NumPy seed 0)",
        )
        require(
            args.ratemap_trajectories > 0,
            f"--ratemap-trajectories must be positive, got {args.ratemap_trajectories}",
        )
        size = SMOKE if args.smoke else CPU if args.cpu else FULL
        if args.steps is not None:
            require(args.steps >= 1, f"--steps must be >= 1, got {args.steps}")
            size = {**size, "steps": args.steps}
        trainer = "" if args.trainer == "reference" else "-mpjax"
        label = trainer + ("-smoke" if args.smoke else "-cpu" if args.cpu else "")
        if args.centres_seed:
            label += f"-centres-seed{args.centres_seed}"
        work = args.out or C.RUNS / (NAME + label)
        out = args.report or (
            work / "report"
            if args.smoke
            else C.REPORTS / "grids" / ("reference_code" + label.replace("-", "_"))
        )
        work.mkdir(parents=True, exist_ok=True)
        out.mkdir(parents=True, exist_ok=True)
        if args.trainer == "reference":
            trained = train(args, size, work)
            params, hp, cfg, traj_cfg = mpjax_model(
                trained["weights"], trained["centres"], size["hidden"]
            )
        else:
            trained = train_mpjax(args, size, work)
            params, (hp, cfg, traj_cfg) = trained["params"], trained["task"]
        settings = EvalSettings(
            ratemap_trajectories=200 if args.smoke else args.ratemap_trajectories,
            n_trajectories=100 if args.smoke else 2000,
            batch_size=100 if args.smoke else 500,
        )
        result = evaluate_params(
            params, hp, cfg, traj_cfg, settings, out_dir=work, title=args.trainer
        )
        atomic_write_bytes(out / "ratemaps.png", (work / "ratemaps.png").read_bytes())
    except UserError as e:
        print(f"{NAME}: {e}", file=sys.stderr)
        return 2
    commit = args.reference_commit or reference_commit(args.reference_code)
    result = dict(
        step=trained["step"],
        target_steps=size["steps"],
        trainer=args.trainer,
        centres_seed=args.centres_seed,
        reference_commit=commit,
        **{k: trained[k] for k in ("torch", "device", "tf32") if k in trained},
        log=trained["rows"],
        **weight_stats(
            np.asarray(params["recurrent"]["w_in"]),
            np.asarray(params["recurrent"]["w_rec"]),
        ),
        **result,
    )
    atomic_write_json(work / "eval.json", result)
    atomic_write_json(out / "eval.json", result)
    details = [("reference code", f"ganguli-lab/grid-pattern-formation @ {commit[:7]}")]
    if args.trainer == "reference":
        details.append(
            (
                "trained by",
                f"the reference code, torch {trained['torch']} on {trained['device']} "
                f"(TF32 matmul {trained['tf32']['matmul']}, cuDNN "
                f"{trained['tf32']['cudnn']})",
            )
        )
    else:
        centres = (
            "the reference's 512 centres"
            if args.centres_seed == 0
            else f"512 centres drawn as the reference draws them, NumPy seed "
            f"{args.centres_seed} (the reference's: 0)"
        )
        precision = jax.config.jax_default_matmul_precision or "default"
        details.append(
            (
                "trained by",
                f"mpjax's PI step and trajectory sampler (wall rule step_first) on "
                f"{centres}, uniform initial weights; float32 matmul precision "
                f"{precision}",
            )
        )
    meta = C.provenance(
        NAME,
        args,
        "smoke" if args.smoke else "reduced" if args.cpu else "full",
        details,
    )
    report(out, meta, result, trained, size)
    print(
        f"{args.trainer} step {trained['step']}: test error "
        f"{result['error_cm']:.2f} cm, "
        f"hex mean {result['gridness_hexagonal_mean']:.3f} "
        f"({100 * result['frac_hexagonal_gt_0_3']:.1f} % > 0.3), square mean "
        f"{result['gridness_square_mean']:.3f} -> {out / 'report.md'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
