"""Grid cells: a published grid-emergence control, then the paper's PI one choice
at a time.

Every configuration is one `mpjax pi train` run (resumable) followed by `mpjax pi eval`
(test error, ratemaps, hexagonal and square gridness). The report tabulates the
gridness distribution and test error per configuration, draws gridness histograms and
the most hexagonal ratemaps, and shows ground-truth vs predicted place-cell activity on
a held-out trajectory (paper Fig. 3a-b) for the paper's brain-inspired PI.

Configurations (one choice changed at a time from the paper's defaults):

* ``control-rate``: the rate RNN of Sorscher et al. (NeurIPS 2019; settings from the
  defaults of their public code, ganguli-lab/grid-pattern-formation: 2.2 m box,
  dt 0.02 s, Rayleigh speed scale 0.13*2*pi m/s, turn std 11.52 rad/s, 4096 ReLU units
  without bias, 512 place cells of sigma 0.12 m with surround variance ratio 2, the
  difference of softmaxes shifted by its minimum and L1-normalised, CE loss, Adam
  lr 1e-4, weight decay 1e-4 on W_rec, batch 200, 20 steps, PyTorch's default uniform
  initialisation, i.e. std 1/sqrt(3 fan_in)). mpjax's differences: a 23 x 23 lattice
  of 529 centres instead of 512 random ones, weights drawn from a normal of that std
  rather than uniform, the walk's step order (``wall_rule``; mpjax's default steps
  along the wall-turned heading) and float32 matmuls at JAX's default GPU precision.
* ``control-rate-random``: the control with 529 random centres (uniform over the box).
* ``control-rate-reference-walk``: and the reference generator's step order
  (``wall_rule = "step_first"``: no step runs exactly along a wall).
* ``control-rate-reference``: and uniform initial weights and float32 matmuls at full
  precision (``JAX_DEFAULT_MATMUL_PRECISION=highest``; JAX's GPU default is TF32): the
  reference code's settings in every respect that mpjax has a choice for.
* ``control-brain``: the same task and place code with the brain-inspired cell.
* ``paper-brain`` / ``paper-rate``: Supp. Table 4 (3600 cells, 256 hidden, clip code).
* ``brain-shift`` / ``rate-shift``: the code shifted by its minimum instead of clipped.
* ``brain-shift-surround2``: shift, and sigma2 = sqrt(2) sigma1 (Sorscher's ratio).
* ``brain-shift-lowwd``: shift, and Sorscher et al.'s weight decay 1e-4 instead of 1e-3.
* ``brain-nowd``: no weight decay on W_rec.
* ``brain-random`` / ``brain-shift-lowwd-random``: random place-cell centres instead
  of the lattice (on the control's lattice the velocity inputs turn axis-aligned).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import _common as C
from mpjax.io import atomic_save_npz, atomic_write_json
from mpjax.metrics.gridness import GridScoreConfig
from mpjax.motion.place_cells import encode
from mpjax.motion.trajectory import sample_trajectories
from mpjax.pi import model
from mpjax.pi.evaluate import RATEMAP_STATES, gridness_summary
from mpjax.pi.train import load_run_full

CLI = "import sys; from mpjax.cli import main; sys.exit(main(sys.argv[1:]))"
TOP_UNITS = 64
UNIFORM_STD = 1 / math.sqrt(3)  # PyTorch's default init: U(-1/sqrt(fan_in), ...)
SORSCHER_TASK = {
    "model": {
        "n_place": 529,
        "sigma1": 0.12,
        "sigma2": 0.12 * math.sqrt(2),
        "place_nonnegative": "shift",
    },
    "trajectory": {
        "arena_size": 2.2,
        "dt": 0.02,
        "speed_scale": 0.13 * 2 * math.pi,
        "turn_std": 11.52,
        "n_steps": 20,
    },
}
# (baseline, changed) pairs that differ in one choice, for the report
COMPARISONS = (
    ("paper-brain", "brain-shift"),
    ("paper-rate", "rate-shift"),
    ("brain-shift", "brain-shift-surround2"),
    ("brain-shift", "brain-shift-lowwd"),
    ("paper-brain", "brain-nowd"),
    ("paper-brain", "brain-random"),
    ("brain-shift-lowwd", "brain-shift-lowwd-random"),
    ("control-rate", "control-brain"),
    ("control-rate", "control-rate-random"),
    ("control-rate-random", "control-rate-reference-walk"),
    ("control-rate-reference-walk", "control-rate-reference"),
)
# environment of a configuration's `mpjax` processes (its training and evaluation)
CONFIG_ENV = {"control-rate-reference": {"JAX_DEFAULT_MATMUL_PRECISION": "highest"}}
RATE = {"variant": "rate", "learning_rate": 1e-4, "weight_decay": 1e-4}
BRAIN = {"variant": "brain", "learning_rate": 1e-3, "weight_decay": 1e-3}


def _merge(*tables: dict) -> dict:
    out: dict = {}
    for table in tables:
        for section, values in table.items():
            out.setdefault(section, {}).update(values)
    return out


def configurations(n_control_hidden: int) -> dict[str, tuple[str, dict]]:
    """``name -> (what changes, config tables)``; sizes are set by :func:`sized`."""
    torch_init = {  # PyTorch's default initialisation of Sorscher et al.'s RNN
        "encoder_scale": UNIFORM_STD,
        "recurrent_scale": UNIFORM_STD,
        "decoder_scale": UNIFORM_STD,
        "input_scale": UNIFORM_STD / math.sqrt(n_control_hidden),
    }
    control_model = {"n_hidden": n_control_hidden}
    paper = {"model": {"n_hidden": 256, "n_place": 3600}}
    return {
        "control-rate": (
            "Sorscher et al. rate RNN and task",
            _merge(
                SORSCHER_TASK, {"model": {**control_model, **torch_init}, "train": RATE}
            ),
        ),
        "control-rate-random": (
            "control with random place-cell centres (Sorscher et al.'s layout)",
            _merge(
                SORSCHER_TASK,
                {
                    "model": {**control_model, **torch_init, "place_layout": "random"},
                    "train": RATE,
                },
            ),
        ),
        "control-rate-reference-walk": (
            "control with random centres and the reference walk's step order",
            _merge(
                SORSCHER_TASK,
                {
                    "model": {**control_model, **torch_init, "place_layout": "random"},
                    "trajectory": {"wall_rule": "step_first"},
                    "train": RATE,
                },
            ),
        ),
        "control-rate-reference": (
            "the reference walk, uniform initial weights, float32 matmuls at full "
            "precision",
            _merge(
                SORSCHER_TASK,
                {
                    "model": {
                        **control_model,
                        **torch_init,
                        "place_layout": "random",
                        "init_distribution": "uniform",
                    },
                    "trajectory": {"wall_rule": "step_first"},
                    "train": RATE,
                },
            ),
        ),
        "control-brain": (
            "Sorscher task, brain-inspired cell (its own init)",
            _merge(SORSCHER_TASK, {"model": control_model, "train": BRAIN}),
        ),
        "paper-brain": (
            "paper defaults (Supp. Table 4)",
            _merge(paper, {"train": BRAIN}),
        ),
        "paper-rate": ("paper defaults, rate cell", _merge(paper, {"train": RATE})),
        "brain-shift": (
            "place code shifted by its minimum, not clipped",
            _merge(paper, {"train": BRAIN, "model": {"place_nonnegative": "shift"}}),
        ),
        "rate-shift": (
            "rate cell, shifted code",
            _merge(paper, {"train": RATE, "model": {"place_nonnegative": "shift"}}),
        ),
        "brain-shift-surround2": (
            "shifted code, sigma2 = sqrt(2) sigma1",
            _merge(
                paper,
                {
                    "train": BRAIN,
                    "model": {
                        "place_nonnegative": "shift",
                        "sigma2": 0.06 * math.sqrt(2),
                    },
                },
            ),
        ),
        "brain-shift-lowwd": (
            "shifted code, weight decay 1e-4 (Sorscher et al.'s)",
            _merge(
                paper,
                {
                    "train": {**BRAIN, "weight_decay": 1e-4},
                    "model": {"place_nonnegative": "shift"},
                },
            ),
        ),
        "brain-nowd": (
            "no weight decay on W_rec",
            _merge(paper, {"train": {**BRAIN, "weight_decay": 0.0}}),
        ),
        "brain-random": (
            "random place-cell centres instead of the lattice",
            _merge(paper, {"train": BRAIN, "model": {"place_layout": "random"}}),
        ),
        "brain-shift-lowwd-random": (
            "shifted code, weight decay 1e-4, random centres",
            _merge(
                paper,
                {
                    "train": {**BRAIN, "weight_decay": 1e-4},
                    "model": {"place_nonnegative": "shift", "place_layout": "random"},
                },
            ),
        ),
    }


@dataclasses.dataclass(frozen=True)
class Size:
    label: str
    steps: int
    control_steps: int
    control_hidden: int
    batch: int
    shrink: bool  # smoke/CPU: fewer hidden units and place cells in the paper configs
    eval_args: tuple[str, ...]


SIZES = {
    "full": Size("full", 50_000, 100_000, 4096, 200, False, ()),
    "cpu": Size("CPU reduced size", 4000, 4000, 512, 100, True, ()),
    "smoke": Size("smoke", 60, 60, 32, 16, True, ("--smoke",)),
}


def sized(tables: dict, size: Size, control: bool) -> dict:
    tables = json.loads(json.dumps(tables))
    train = tables.setdefault("train", {})
    train.update(
        steps=size.control_steps if control else size.steps,
        batch_size=size.batch,
        chunk_steps=min(500, size.steps),
        checkpoint_every=1,
    )
    if size.shrink and not control:
        tables["model"].update(n_hidden=min(128, tables["model"]["n_hidden"]))
        tables["model"].update(n_place=900)
    if size.label == "smoke":
        tables["model"].update(n_place=144)
        tables["model"].update(n_hidden=min(32, tables["model"]["n_hidden"]))
    return tables


def with_random_centres(
    tables: dict, place_seed: int | None, place_cells: int | None
) -> dict:
    """``tables`` with the centres' seed and count set where they are random (a
    lattice configuration is returned unchanged; None keeps a value)."""
    if tables["model"].get("place_layout") != "random":
        return tables
    given = {"place_seed": place_seed, "n_place": place_cells}
    model = {**tables["model"], **{k: v for k, v in given.items() if v is not None}}
    return {**tables, "model": model}


def with_seed(tables: dict, seed: int | None) -> dict:
    """``tables`` with the training run's seed (weights and trajectories) set; None
    keeps the configuration's (0)."""
    if seed is None:
        return tables
    return {**tables, "train": {**tables.get("train", {}), "seed": seed}}


def size_line(size: Size) -> str:
    paper = "256 hidden / 3600 cells" if not size.shrink else "128 hidden / 900 cells"
    if size.label == "smoke":
        paper = "32 hidden / 144 cells"
    return (
        f"paper configurations {paper}, {size.steps} steps; controls "
        f"{size.control_hidden} hidden, {size.control_steps} steps; batch {size.batch}"
    )


def _toml(tables: dict) -> str:
    lines = []
    for section, values in tables.items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            text = json.dumps(value) if isinstance(value, str) else repr(value)
            lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"


def _mpjax(argv: list[str], seconds: float | None = None, env=None) -> int:
    """Run ``mpjax ARGV`` in a child process (``env``: extra environment); SIGINT it
    after ``seconds`` (the PI trainer then keeps its last chunk's checkpoint)."""
    print("+ mpjax " + shlex.join(argv), flush=True)
    child = subprocess.Popen(
        [sys.executable, "-c", CLI, *argv], env={**os.environ, **(env or {})}
    )
    try:
        return child.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        child.send_signal(signal.SIGINT)
        return child.wait()


def run_configuration(
    work: Path, name: str, tables: dict, eval_args, seconds: float | None
) -> dict | None:
    """Train (or resume) for at most ``seconds``, then evaluate the last checkpoint;
    ``eval.json`` or None."""
    run_dir = work / name
    config = work / f"{name}.toml"
    steps = tables["train"]["steps"]
    eval_path = run_dir / "eval.json"
    checkpoint = run_dir / "checkpoint.npz"
    if eval_path.exists():
        result = json.loads(eval_path.read_text())
        if result["step"] >= steps:
            current = result.get("ratemap_states") == RATEMAP_STATES
            if current or not checkpoint.exists():
                return rescored(run_dir, result)
            return evaluate(run_dir, eval_args, steps)  # ratemaps of other states
    work.mkdir(parents=True, exist_ok=True)
    config.write_text(_toml(tables))
    argv = ["pi", "train", "--config", str(config), "--out", str(run_dir)]
    if checkpoint.exists():
        argv.append("--resume")
    _mpjax(argv + ["--no-progress"], seconds, CONFIG_ENV.get(name))
    if not checkpoint.exists():
        return None
    return evaluate(run_dir, eval_args, steps)


def evaluate(run_dir: Path, eval_args, steps: int) -> dict | None:
    """``mpjax pi eval`` of the last checkpoint, with :func:`weight_diagnostics`;
    ``eval.json`` or None."""
    env = CONFIG_ENV.get(run_dir.name)
    if _mpjax(["pi", "eval", str(run_dir), *eval_args], env=env) != 0:
        return None
    eval_path = run_dir / "eval.json"
    result = json.loads(eval_path.read_text())
    result["target_steps"] = steps
    result.update(weight_diagnostics(run_dir))
    atomic_write_json(eval_path, result)
    _keep_top_ratemaps(run_dir, result, TOP_UNITS)
    return result


def weight_stats(w_in: np.ndarray, w_rec: np.ndarray) -> dict:
    """The fraction of units whose velocity input ``w_in [2, N]`` points within 10
    degrees of the x or y axis (0.22 for isotropic weights) and the Frobenius norm of
    ``w_rec``."""
    angle = np.degrees(np.arctan2(w_in[1], w_in[0])) % 90.0
    return {
        "input_axis_fraction": float(np.mean((angle < 10.0) | (angle > 80.0))),
        "w_rec_norm": float(np.linalg.norm(w_rec)),
    }


def weight_diagnostics(run_dir: Path) -> dict:
    """:func:`weight_stats` of the checkpoint's weights."""
    weights = np.load(run_dir / "checkpoint.npz")
    return weight_stats(
        weights["params/recurrent/w_in"], weights["params/recurrent/w_rec"]
    )


def rescored(run_dir: Path, result: dict) -> dict:
    """``result`` with its gridness from the current scorer and its
    :func:`weight_diagnostics`: an ``eval.json`` scored with another ``grid_support``
    is re-scored from ``ratemaps.npz``, one without the diagnostics gets them from the
    checkpoint (and is rewritten), where those files were kept; else it is returned as
    it is, its support on record."""
    current = GridScoreConfig().support
    result.setdefault("grid_support", "box")  # eval.json before the support existed
    maps = run_dir / "ratemaps.npz"
    stale_weights = "w_rec_norm" not in result and (run_dir / "checkpoint.npz").exists()
    stale_scores = result["grid_support"] != current and maps.exists()
    if not (stale_weights or stale_scores):
        return result
    if stale_weights:
        result.update(weight_diagnostics(run_dir))
    if stale_scores:
        result.update(gridness_summary(np.load(maps)["ratemaps"]))
    atomic_write_json(run_dir / "eval.json", result)
    _keep_top_ratemaps(run_dir, result, TOP_UNITS)
    return result


def _keep_top_ratemaps(run_dir: Path, result: dict, k: int) -> None:
    """``ratemaps_top.npz``: the ``k`` most hexagonal units' maps (small enough to keep
    when the full ``ratemaps.npz`` of thousands of units is not)."""

    maps = np.load(run_dir / "ratemaps.npz")["ratemaps"]
    hexa = np.nan_to_num(np.asarray(result["gridness_hexagonal"]), nan=-9.0)
    order = np.argsort(-hexa)[:k]
    atomic_save_npz(run_dir / "ratemaps_top.npz", ratemaps=maps[order], units=order)


def place_code_figure(run_dir: Path, path: Path, seed: int = 7) -> None:
    """Fig. 3a-b: true vs predicted place-cell activity along a held-out trajectory."""
    plt = C.pyplot()

    cfg, hparams, state, run = load_run_full(run_dir)
    traj_cfg = run.trajectory
    traj = sample_trajectories(jax.random.key(seed), traj_cfg, 1)
    centres = jnp.asarray(hparams.centres)
    pc_cfg = cfg.place_cell_config(traj_cfg.arena_size)
    truth = encode(traj.position[0], centres, pc_cfg)  # [T+1, n_p]
    out = model.apply(state.params, hparams, cfg, traj.velocity[0], truth[0])
    predicted = jax.nn.softmax(out.logits, axis=-1)  # [T, n_p]
    side = int(round(math.sqrt(cfg.n_place)))
    steps = np.linspace(0, traj_cfg.n_steps - 1, 5).astype(int)
    fig, axes = plt.subplots(2, len(steps), figsize=(2.2 * len(steps), 4.6))
    for col, t in enumerate(steps):
        for row, (name, code) in enumerate(
            (("ground truth", truth[t + 1]), ("PI prediction", predicted[t]))
        ):
            ax = axes[row, col]
            ax.imshow(
                np.asarray(code).reshape(side, side), origin="lower", cmap="viridis"
            )
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(name)
            if row == 0:
                ax.set_title(f"step {t + 1}")
    fig.tight_layout()
    C.save_figure(fig, path)


def _top_ratemaps(run_dir: Path, result: dict, k: int):
    top = np.load(run_dir / "ratemaps_top.npz")
    hexa = np.nan_to_num(np.asarray(result["gridness_hexagonal"]), nan=-9.0)
    units = top["units"][:k]
    return top["ratemaps"][:k], hexa[units]


def figures(work: Path, report: Path, results: dict) -> list[str]:
    plt = C.pyplot()

    names = list(results)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    bins = np.linspace(-1.0, 1.5, 26)
    for name in names:
        for ax, key in zip(
            axes, ("gridness_hexagonal", "gridness_square"), strict=True
        ):
            values = np.asarray(results[name][key], float)
            ax.hist(
                values[np.isfinite(values)],
                bins=bins,
                histtype="step",
                density=True,
                label=name,
            )
    axes[0].set_title("hexagonal gridness")
    axes[1].set_title("square gridness")
    for ax in axes:
        ax.axvline(0.3, color="k", lw=0.6, ls=":")
        ax.set_xlabel("score")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    C.save_figure(fig, report / "gridness_histograms.png")
    k = 8
    fig, axes = plt.subplots(
        len(names), k, figsize=(1.4 * k, 1.5 * len(names)), squeeze=False
    )
    for row, name in enumerate(names):
        maps, scores = _top_ratemaps(work / name, results[name], k)
        for col in range(k):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            if col < len(maps):
                ax.imshow(maps[col], origin="lower", cmap="jet")
                ax.set_title(f"{scores[col]:.2f}", fontsize=7)
        axes[row, 0].set_ylabel(name, fontsize=7)
    fig.suptitle("most hexagonal units (hexagonal gridness above each map)", fontsize=9)
    fig.tight_layout()
    C.save_figure(fig, report / "ratemaps.png")
    made = ["gridness_histograms.png", "ratemaps.png"]
    if "paper-brain" in results:
        place_code_figure(work / "paper-brain", report / "place_codes.png")
        made.append("place_codes.png")
    return made


def write_report(report: Path, size: Size, configs, results, args) -> Path:
    rows = [
        "| configuration | change from the paper | steps | test error (cm) | "
        "hexagonal gridness mean | units > 0.3 hex | square mean | "
        "units > 0.3 square | W_in within 10 deg of an axis | norm of W_rec |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, result in results.items():
        rows.append(
            f"| {name} | {configs[name][0]} | {result['step']} | "
            f"{result['error_cm']:.2f} | {result['gridness_hexagonal_mean']:.3f} | "
            f"{100 * result['frac_hexagonal_gt_0_3']:.1f} % | "
            f"{result['gridness_square_mean']:.3f} | "
            f"{100 * result['frac_square_gt_0_3']:.1f} % | "
            + (
                f"{100 * result['input_axis_fraction']:.0f} % | "
                f"{result['w_rec_norm']:.3g} |"
                if "w_rec_norm" in result
                else "- | - |"
            )
        )
    missing = [name for name in configs if name not in results]
    support = GridScoreConfig().support
    on_box = [n for n, r in results.items() if r.get("grid_support", "box") != support]
    with_start = [
        n for n, r in results.items() if r.get("ratemap_states") != RATEMAP_STATES
    ]
    compared = [
        "| change | from -> to | test error (cm) | hexagonal mean | units > 0.3 hex |",
        "|---|---|---|---|---|",
    ]
    for base, other in COMPARISONS:
        if base in results and other in results:
            a, b = results[base], results[other]
            compared.append(
                f"| {configs[other][0]} | {base} -> {other} | "
                f"{a['error_cm']:.2f} -> {b['error_cm']:.2f} | "
                f"{a['gridness_hexagonal_mean']:.3f} -> "
                f"{b['gridness_hexagonal_mean']:.3f} | "
                f"{100 * a['frac_hexagonal_gt_0_3']:.1f} -> "
                f"{100 * b['frac_hexagonal_gt_0_3']:.1f} % |"
            )
    settings = next(iter(results.values()))["settings"]
    word = {"full": "full", "CPU reduced size": "reduced", "smoke": "smoke"}
    rows_meta = [("sizes", size_line(size)), ("training seed", str(args.seed or 0))]
    meta = C.provenance("grids", args, word[size.label], rows_meta)
    text = C.header(f"Grid cells: control and ablations ({size.label})", meta)
    text += "\n".join(
        [
            "Each row is one training run (one seed) evaluated by `mpjax pi eval` "
            f"({settings['n_trajectories']} test trajectories; ratemaps of the "
            "latent states after each velocity step, g_2 .. g_T+1, "
            f"over {settings['ratemap_trajectories']} trajectories, "
            f"{settings['bins']} x {settings['bins']} bins; hexagonal and square "
            "gridness of the ratemap's autocorrelogram over the bins inside the "
            "inscribed disc, `mpjax.metrics.gridness`). Steps are those actually run. "
            "The last two columns come from the final weights: the share of units "
            "whose velocity input W_in points within 10 degrees of the x or y axis "
            "(22 % for isotropic weights; a high share means x/y-aligned bands and "
            "square patterns), and the Frobenius norm of W_rec (near 0: the "
            "recurrence has collapsed under its weight decay).",
            "",
            (
                "Scored on the whole box (Banino et al.'s scorer; its square score "
                "is high for single fields), their full ratemaps not kept: "
                + ", ".join(on_box)
                + "."
            )
            if on_box
            else "",
            (
                "Ratemaps that also bin the start state g_1 (1 sample in T + 1), "
                "their checkpoints not kept: " + ", ".join(with_start) + "."
            )
            if with_start
            else "",
            "",
            *rows,
            "",
            *(
                ["## One choice at a time", "", *compared, ""]
                if len(compared) > 2
                else []
            ),
            ("Not in this run: " + ", ".join(missing)) if missing else "",
            "",
            "![gridness](gridness_histograms.png)",
            "",
            "![ratemaps](ratemaps.png)",
            "",
            "![place codes](place_codes.png)" if "paper-brain" in results else "",
            "",
        ]
    )
    return C.write_report(report, text)


def main(argv: list[str] | None = None) -> int:
    parser = C.parser("grids", __doc__.split("\n\n")[0].replace("\n", " "), None)
    parser.add_argument("--cpu", action="store_true", help="CPU reduced size")
    parser.add_argument("--only", help="comma-separated configuration names")
    parser.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="seconds for the whole run (training stops, keeping its "
        "last checkpoint, so that the evaluations fit)",
    )
    parser.add_argument(
        "--eval-reserve",
        type=float,
        default=60.0,
        help="seconds of --time-budget kept for one evaluation",
    )
    parser.add_argument(
        "--train-seconds",
        type=float,
        default=None,
        help="at most this long training per configuration per run",
    )
    parser.add_argument(
        "--unroll",
        type=int,
        default=0,
        help="scan unroll of recurrence and trajectories (GPU: 20)",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="training steps of the non-control configurations (default: the size's)",
    )
    parser.add_argument(
        "--control-steps",
        type=int,
        default=None,
        help="training steps of the control configurations (default: the size's)",
    )
    parser.add_argument(
        "--place-seed",
        type=int,
        default=None,
        help="seed of the random place-cell centres of the configurations that draw "
        "them (default 0); the default work folder is then its own",
    )
    parser.add_argument(
        "--place-cells",
        type=int,
        default=None,
        help="place cells of the configurations that draw random centres, any count "
        "(default: the configuration's; Sorscher et al.'s 512); the default work "
        "folder is then its own",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of every configuration's training run: initial weights and "
        "trajectories (default 0); the default work folder is then its own",
    )
    args = parser.parse_args(argv)
    if args.seed is not None and args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if args.place_seed is not None and args.place_seed < 0:
        parser.error(f"--place-seed must be >= 0, got {args.place_seed}")
    if args.place_cells is not None and args.place_cells < 1:
        parser.error(f"--place-cells must be >= 1, got {args.place_cells}")
    size = SIZES["smoke" if args.smoke else "cpu" if args.cpu else "full"]
    if args.steps is not None:
        if args.steps < 1:
            parser.error(f"--steps must be >= 1, got {args.steps}")
        size = dataclasses.replace(size, steps=args.steps)
    if args.control_steps is not None:
        if args.control_steps < 1:
            parser.error(f"--control-steps must be >= 1, got {args.control_steps}")
        size = dataclasses.replace(size, control_steps=args.control_steps)
    configs = configurations(size.control_hidden)
    names = list(configs)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        bad = [n for n in names if n not in configs]
        if bad:
            parser.error(
                f"unknown configuration {bad[0]!r} (known: {', '.join(configs)})"
            )
    key = size.label.split()[0].lower()
    if args.place_seed is not None:
        key += f"-place-seed{args.place_seed}"
    if args.place_cells is not None:
        key += f"-place-cells{args.place_cells}"
    if args.seed is not None:
        key += f"-seed{args.seed}"
    work = (
        Path(args.out)
        if args.out
        else C.RUNS / ("grids-smoke" if args.smoke else "grids") / key
    )
    report = C.report_dir("grids", args)
    if not (args.report or args.smoke or args.cpu):
        report = report / "full"
    report.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    results = {}
    for name in names:
        seconds = None
        if args.time_budget is not None:
            seconds = args.time_budget - args.eval_reserve - (time.monotonic() - start)
            if seconds <= 0:
                print(f"time budget spent: {name} not started", flush=True)
                break
        if args.train_seconds is not None:
            seconds = min(seconds or math.inf, args.train_seconds)
        tables = sized(configs[name][1], size, name.startswith("control"))
        if args.unroll:
            tables.setdefault("model", {})["unroll"] = args.unroll
            tables.setdefault("trajectory", {})["unroll"] = args.unroll
        tables = with_random_centres(tables, args.place_seed, args.place_cells)
        tables = with_seed(tables, args.seed)
        result = run_configuration(work, name, tables, size.eval_args, seconds)
        if result is not None:
            results[name] = result
    for name in configs:  # results of earlier runs count too
        path = work / name / "eval.json"
        if name not in results and path.exists():
            results[name] = json.loads(path.read_text())
    if not results:
        print("error: no configuration finished", file=sys.stderr)
        return 1
    results = {n: results[n] for n in configs if n in results}
    figures(work, report, results)
    path = write_report(report, size, configs, results, args)
    print(f"report -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
