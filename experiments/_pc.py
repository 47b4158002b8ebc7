"""The PC stages of the experiment harness: datasets, PI pretraining and PC models,
each resumable and reused when complete, by direct library calls
(:mod:`mpjax.sim.generate`, :mod:`mpjax.pi.train`, :mod:`mpjax.pc.fit`).

Sizes: full runs use the paper's recipe (SGD 0.1 Nesterov, OneCycle, batch 16, 10-frame
windows, 200 epochs; EDEN: Adam 1e-3, 50 epochs) on datasets of ``--robots`` x
``--frames`` frames at 64 x 64 and PIs pretrained for ``--pi-steps`` (paper: 500k)
with 256 units and 3600 place cells. ``--smoke`` shrinks everything to finish in
minutes on CPU (tiny datasets and models; the report says its numbers are not results).
``--cpu`` is the CPU reduced size (:data:`CPU_SIZES`): 32 x 32 frames, the narrowed
model of :func:`mpjax.pc.model.cpu_config`, PIs of 128 units and 900 place cells, so
that the whole study trains in about two hours on two cores.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

from experiments import _common as C
from mpjax.errors import require

PAPER_PI_STEPS = 500_000
#: ``pi train --smoke`` sizes: 32 hidden units, 144 place cells, batch 32.
SMOKE_PI = dict(n_hidden=32, n_place=144, batch_size=32, chunk_steps=50)
#: the CPU reduced size's PIs: 128 hidden units, 900 place cells, batch 100.
CPU_PI = dict(n_hidden=128, n_place=900, batch_size=100, chunk_steps=500)


@dataclasses.dataclass(frozen=True)
class Sizes:
    """Dataset, PI and PC sizes of a PC experiment."""

    robots: int
    frames: int
    resolution: int
    pi_steps: int
    epochs: int
    max_steps: int
    scale: str = "paper"  # "paper", "cpu" (CPU reduced size) or "smoke"


def paper_sizes(real: bool = False) -> Sizes:
    """The paper's sizes (``real``: the EDEN recipe's 50 epochs)."""
    return Sizes(
        robots=64,
        frames=2000,
        resolution=64,
        pi_steps=PAPER_PI_STEPS,
        epochs=50 if real else 200,
        max_steps=0,
    )


CPU_SIZES = Sizes(
    robots=12,
    frames=500,
    resolution=32,
    pi_steps=6000,
    epochs=8,
    max_steps=0,
    scale="cpu",
)


def sizes(args, real: bool = False) -> Sizes:
    """The sizes of parsed ``args`` (paper sizes, or tiny ones with ``--smoke``)."""
    if args.smoke:
        base = Sizes(
            robots=3,
            frames=40,
            resolution=16,
            pi_steps=200,
            epochs=2,
            max_steps=12,
            scale="smoke",
        )
    elif getattr(args, "cpu", False):
        base = CPU_SIZES  # the EDEN recipe trains as long at this size
    else:
        base = paper_sizes(real)
    changes = {
        k: getattr(args, k)
        for k in ("robots", "frames", "pi_steps", "epochs", "max_steps")
        if getattr(args, k, None) is not None
    }
    out = dataclasses.replace(base, **changes)
    require(out.robots >= 1, f"--robots must be >= 1, got {out.robots}")
    require(out.frames >= 12, f"--frames must be >= 12, got {out.frames}")
    require(out.epochs >= 1, f"--epochs must be >= 1, got {out.epochs}")
    require(out.max_steps >= 0, f"--max-steps must be >= 0, got {out.max_steps}")
    require(out.pi_steps >= 1, f"--pi-steps must be >= 1, got {out.pi_steps}")
    return out


def seeds(args) -> list[int]:
    """The PC models' seeds of ``args``: ``--seed .. --seed + --seeds - 1``."""
    n = getattr(args, "seeds", 1)
    require(n >= 1, f"--seeds must be >= 1, got {n}")
    return [args.seed + i for i in range(n)]


def seed_dir(work: Path, seed: int, args) -> Path:
    """The folder of one seed's PC runs in a figure script's work directory:
    ``work`` itself for one seed, else (and always with ``--from``)
    ``work/seed_<seed>`` (datasets and PIs stay in ``work``, shared by the seeds)."""
    if getattr(args, "seeds", 1) > 1 or getattr(args, "from_study", None):
        return work / f"seed_{seed}"
    return work


def seeds_detail(args) -> str:
    """The report's ``seeds`` row."""
    s = seeds(args)
    if len(s) == 1:
        return f"{s[0]} (one seed: no interval)"
    return f"{s[0]}..{s[-1]} ({len(s)} seeds, 95 % t intervals over seeds)"


def meta(name: str, args, sz: Sizes, real: bool = False) -> dict:
    """Report ``meta`` (:func:`experiments._common.provenance`) of a PC experiment."""
    paper = paper_sizes(real)
    size = "smoke" if args.smoke else "full"
    if sz.scale == "cpu":
        size = "CPU reduced size"
    elif not args.smoke and (
        sz.robots < paper.robots
        or sz.frames < paper.frames
        or sz.pi_steps < paper.pi_steps
        or sz.epochs < paper.epochs
        or sz.max_steps > 0
    ):
        size = "reduced"
    steps = f" (at most {sz.max_steps} steps)" if sz.max_steps else ""
    return C.provenance(
        name,
        args,
        size,
        [
            (
                "dataset per scene",
                f"{sz.robots} robots x {sz.frames} frames at {sz.resolution} px "
                f"(paper: {paper.robots} x {paper.frames} at {paper.resolution})",
            ),
            ("PC training", f"{sz.epochs} epochs{steps} (paper: {paper.epochs})"),
            ("PI pretraining", f"{sz.pi_steps:,} steps (paper: {paper.pi_steps:,})"),
            *(
                [
                    (
                        "models",
                        "PC: mpjax.pc.model.cpu_config (1 block per stage, 32/64 "
                        "channels); PI: 128 hidden, 900 place cells, batch 100 (paper: "
                        "64/128 channels, 2 blocks; 256 hidden, 3600 cells, batch 200)",
                    )
                ]
                if sz.scale == "cpu"
                else []
            ),
            ("seeds" if getattr(args, "seeds", 1) > 1 else "seed", seeds_detail(args)),
        ],
    )


def _complete_dataset(path: Path) -> bool:
    try:
        return bool(json.loads((path / "meta.json").read_text()).get("complete"))
    except (OSError, json.JSONDecodeError):
        return False


def ensure_dataset(
    scene: str,
    root: Path,
    sz: Sizes,
    seed: int,
    progress: bool,
    robots: int | None = None,
) -> Path:
    """The dataset of ``scene`` in ``root/data_<scene>`` (generated, resumed or
    reused when complete)."""
    from mpjax.sim import generate

    path = root / f"data_{scene}"
    if _complete_dataset(path):
        return path
    cfg = generate.GenerateConfig(
        scene=scene,
        robots=robots or sz.robots,
        steps=sz.frames,
        resolution=sz.resolution,
        seed=seed,
        chunk=min(100, max(10, sz.frames // 2)),
    )
    return generate.generate(cfg, path, progress=progress)


def pi_run_config(variant: str, sz: Sizes, smoke: bool):
    """The :class:`mpjax.pi.train.RunConfig` of a frozen PI: the paper's sizes, or
    :data:`SMOKE_PI` with ``smoke`` (:data:`CPU_PI` at the CPU size), trained for
    ``sz.pi_steps``."""
    from mpjax.pi.model import PIConfig
    from mpjax.pi.train import RunConfig, TrainSettings

    size = SMOKE_PI if smoke else CPU_PI if sz.scale == "cpu" else None
    if size is None:
        return RunConfig(train=TrainSettings(variant=variant, steps=sz.pi_steps))
    return RunConfig(
        train=TrainSettings(
            variant=variant,
            steps=sz.pi_steps,
            batch_size=size["batch_size"],
            chunk_steps=size["chunk_steps"],
            checkpoint_every=1,
        ),
        model=PIConfig(n_hidden=size["n_hidden"], n_place=size["n_place"]),
    )


def ensure_pi(
    variant: str,
    root: Path,
    sz: Sizes,
    smoke: bool,
    progress: bool,
    existing: str | None = None,
) -> Path:
    """A pretrained PI (``rate`` / ``brain``): ``existing``, or ``root/pi_<variant>``
    trained (or resumed) to ``sz.pi_steps``."""
    from mpjax.pi.train import read_metrics, train_run

    if existing:
        return Path(existing)
    path = root / f"pi_{variant}"
    checkpoint = (path / "checkpoint.npz").is_file()
    rows = read_metrics(path / "metrics.csv") if checkpoint else []
    if rows and rows[-1]["step"] >= sz.pi_steps:
        return path
    log = print if progress else (lambda *a, **k: None)
    train_run(
        pi_run_config(variant, sz, smoke),
        path,
        resume=checkpoint,
        progress=progress,
        log=log,
    )
    return path


def run_pc(
    data: Path,
    out: Path,
    *,
    constraint: str = "none",
    pi: Path | None = None,
    geo_loss: str = "kl",
    lambda_geo: float = 0.2,
    sz: Sizes,
    smoke: bool,
    recipe: str = "simulation",
    seed: int = 0,
    progress: bool = True,
    save_latents: bool = False,
    evaluated_only: bool = False,
) -> dict | None:
    """Train (or resume) and evaluate one PC model; returns its ``eval.json`` with the
    reported metrics averaged over the final epochs (:mod:`mpjax.pc.fit`).
    ``evaluated_only`` (``--from``): a run without ``eval.json`` is a UserError, never
    trained, unless its training loss went non-finite (None: a diverged run)."""
    from mpjax.pc import fit

    if evaluated_only and not (out / "eval.json").is_file() and diverged(out):
        return None
    require(
        not evaluated_only or (out / "eval.json").is_file(),
        f"--from: no evaluated model in {out} (run python -m experiments.pc_study with "
        "--seeds covering this seed, then re-run this command)",
    )
    cfg = fit.train_config(
        data,
        recipe=recipe,
        smoke=smoke,
        cpu=sz.scale == "cpu",
        constraint=constraint,
        pi=pi,
        geo_loss=geo_loss,
        lambda_geo=lambda_geo,
        epochs=sz.epochs,
        max_steps=sz.max_steps or None,
        seed=seed,
    )
    ecfg = fit.eval_config(cfg, smoke, save_latents, cpu=sz.scale == "cpu")
    return fit.fit(cfg, data, out, ecfg, progress=progress)


def diverged(run: Path) -> bool:
    """Whether the last epoch of ``run``'s ``metrics.csv`` has a non-finite training
    loss (the study leaves such runs unevaluated)."""
    try:
        with (run / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return False
    return bool(rows) and not math.isfinite(float(rows[-1]["train_loss"]))


def diverged_note(results: dict, args) -> str:
    """The report's line naming the ``(model, seed)`` pairs of ``results``
    (:func:`run_seeds`) that diverged; empty when none did."""
    missing = [
        f"{name} seed {seed}"
        for name, per_seed in results.items()
        for seed in seeds(args)
        if seed not in per_seed
    ]
    if not missing:
        return ""
    return (
        "\n\nDiverged (non-finite training loss, not evaluated; the row's mean is over "
        "the other seeds): " + ", ".join(missing) + ".\n"
    )


def run_seeds(args, work: Path, sz: Sizes, runs: dict, **shared) -> dict:
    """Every model of ``runs`` (``{path in a seed's folder: (dataset, run_pc
    keywords)}``) for every seed of ``args`` (:func:`seed_dir`), trained or resumed and
    evaluated, or, with ``--from``, read from the study; returns ``{path: {seed:
    eval summary}}`` (a seed whose study run diverged is absent)."""
    out = {name: {} for name in runs}
    for seed in seeds(args):
        root = seed_dir(work, seed, args)
        for name, (data, kw) in runs.items():
            result = run_pc(
                data,
                root / name,
                sz=sz,
                smoke=args.smoke,
                seed=seed,
                progress=not args.no_progress,
                evaluated_only=bool(getattr(args, "from_study", None)),
                **kw,
                **shared,
            )
            if result is not None:  # a diverged run of the study
                out[name][seed] = result
    return out
