"""Figure 4c-d: zero-shot path integration of the pretrained PI on the quadruped.

For each simulated scene's robot dataset and each PI (brain-inspired, rate-based and
spike-based, each pretrained on the paper's rodent walk and on a walk matched to the
robot's measured speeds and turn rates), the PI is fed the velocity stream the PC
constraint feeds it (:mod:`mpjax.pi.zero_shot`: egocentric frame of the window's first
frame, ``pos_1 = (0, 0)``) and decoded at every step. Reported per scene and PI: the
decoded error (cm) against the true displacement per step since the start, 1..2T
(T = 20, the pretraining length), mean over windows with a 95 % percentile-bootstrap
interval, beside the error of the constant start estimate; reconstructed vs true
paths; the robot's speed and turn-rate histograms beside the pretraining walks'.

    python -m experiments.fig4cd_zero_shot            # study size (GPU): 256 / 3600
    python -m experiments.fig4cd_zero_shot --reduced  # CPU reduced size (< 20 min)
    python -m experiments.fig4cd_zero_shot --smoke    # CPU pipeline check

Existing runs and datasets: ``--pi brain=RUN_DIR``, ``--pi-matched brain=RUN_DIR``,
``--data aliased=DATA_DIR`` (repeatable); missing ones are trained or generated under
``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

REPO = Path(__file__).resolve().parent.parent
NAME = "fig4cd_zero_shot"
SCENES = ("aliased", "dynamic_indoor", "forest_cave_river", "eden")
VARIANTS = ("brain", "rate", "spike")
LABELS = {"brain": "brain-inspired", "rate": "rate-based", "spike": "spike-based"}
PC_WINDOW_STEPS = 9  # the PC study's 10-frame windows: 9 PI steps


@dataclasses.dataclass(frozen=True)
class Sizes:
    label: str
    hidden: int
    place: int
    pi_steps: int
    batch: int
    chunk: int
    robots: int
    frames: int
    window_steps: int
    resamples: int


class ZeroShotRun(NamedTuple):
    """What :func:`write_report` writes up: one evaluated run of this script."""

    report: Path  # the report directory
    args: argparse.Namespace  # the parsed command line
    sizes: Sizes
    size_key: str  # "study", "reduced" or "smoke"
    started: datetime.datetime  # UTC
    scenes: list[str]
    pis: dict[str, Path]  # PI name ("<variant> (paper walk)" ...) -> run directory
    results: dict[str, dict]  # scene -> PI name -> mpjax.pi.zero_shot.evaluate
    summaries: dict[str, dict]  # scene -> PI name -> mpjax.pi.zero_shot.summary
    motion_stats: dict[str, dict]  # "robot" and each walk -> motion statistics
    match_record: dict | None  # matched_trajectory's record (None: --no-match)
    arena: dict[str, float]  # PI name -> its arena side (metres)
    kinematics: tuple[Any, dict]  # (robot kinematics, {walk: pretraining kinematics})
    made: dict[str, int]  # datasets and PIs generated / trained / reused


SIZES = {
    "study": Sizes("study size", 256, 3600, 500_000, 200, 1000, 64, 2000, 40, 1000),
    "reduced": Sizes("CPU reduced size", 64, 400, 3000, 64, 500, 32, 400, 40, 1000),
    "smoke": Sizes("SMOKE", 32, 144, 300, 32, 100, 2, 60, 20, 200),
}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog=f"python -m experiments.{NAME}", description=__doc__.splitlines()[0]
    )
    size = p.add_mutually_exclusive_group()
    size.add_argument("--smoke", action="store_true", help="tiny CPU pipeline check")
    size.add_argument("--reduced", action="store_true", help="CPU reduced size")
    p.add_argument("--report", help="report directory")
    p.add_argument("--out", help=f"work directory (default runs/{NAME}/<size>)")
    p.add_argument("--scenes", nargs="+", choices=SCENES, help="scenes (all four)")
    p.add_argument("--variants", nargs="+", choices=VARIANTS, help="PI variants")
    p.add_argument("--data", action="append", default=[], metavar="SCENE=DIR")
    p.add_argument("--pi", action="append", default=[], metavar="VARIANT=RUN_DIR")
    p.add_argument(
        "--pi-matched", action="append", default=[], metavar="VARIANT=RUN_DIR"
    )
    p.add_argument("--no-match", action="store_true", help="no motion-matched PIs")
    p.add_argument("--pi-steps", type=int, help="pretraining steps of trained PIs")
    p.add_argument("--window-steps", type=int, help="steps per window (2T = 40)")
    p.add_argument("--windows", type=int, help="at most this many windows per scene")
    p.add_argument("--velocity-scale", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def _pairs(items, known, flag) -> dict[str, Path]:
    from mpjax.errors import require

    out = {}
    for item in items:
        require("=" in item, f"{flag} expects NAME=PATH, got {item!r}")
        name, path = item.split("=", 1)
        require(name in known, f"{flag}: unknown name {name!r} ({', '.join(known)})")
        out[name] = Path(path)
    return out


def ensure_dataset(scene: str, path: Path, sz: Sizes, seed: int, progress: bool):
    """A robot dataset of ``scene`` (generated when missing; frames are unused, so
    they are rendered at 8 x 8)."""
    from mpjax.sim import generate as sim_generate

    meta = path / "meta.json"
    if meta.is_file() and json.loads(meta.read_text()).get("complete"):
        return path, False
    cfg = sim_generate.GenerateConfig(
        scene=scene,
        robots=sz.robots,
        steps=sz.frames,
        resolution=8,
        seed=seed,
        chunk=min(200, sz.frames),
    )
    sim_generate.generate(cfg, path, progress=progress)
    return path, True


def ensure_pi(path: Path, variant: str, sz: Sizes, trajectory, args, record=None):
    """``(run_dir, trained)``: a PI pretrained for ``sz.pi_steps`` (trained or resumed
    when short)."""
    from mpjax.pi.model import PIConfig
    from mpjax.pi.motion_match import record_motion_match
    from mpjax.pi.train import RunConfig, TrainSettings, read_metrics, train_run

    steps = args.pi_steps or sz.pi_steps
    rows = read_metrics(path / "metrics.csv")
    if (path / "checkpoint.npz").is_file() and rows and rows[-1]["step"] >= steps:
        return path, False
    run = RunConfig(
        train=TrainSettings(
            variant=variant,
            steps=steps,
            batch_size=sz.batch,
            seed=args.seed,
            chunk_steps=min(sz.chunk, steps),
            checkpoint_every=10,
        ),
        model=PIConfig(n_hidden=sz.hidden, n_place=sz.place),
        trajectory=trajectory,
    )
    resume = (path / "checkpoint.npz").is_file()
    train_run(run, path, resume=resume, progress=not args.no_progress)
    if record is not None:
        record_motion_match(path, record)
    return path, True


def curves_figure(plt, results, scenes, pis, steps):
    fig, axes = plt.subplots(
        1, len(scenes), figsize=(4.2 * len(scenes), 3.4), squeeze=False
    )
    t = np.arange(1, steps + 1)
    for ax, scene in zip(axes[0], scenes, strict=True):
        for i, name in enumerate(pis):
            r = results[scene][name]
            ax.plot(t, r["mean_cm"], color=f"C{i}", label=name)
            ax.fill_between(t, r["low_cm"], r["high_cm"], color=f"C{i}", alpha=0.25)
        r = results[scene][pis[0]]
        ax.plot(t, r["zero_mean_cm"], "k--", label="constant start")
        ax.axvline(20, color="grey", lw=0.8)
        ax.axvline(PC_WINDOW_STEPS, color="grey", lw=0.8, ls=":")
        ax.set(title=scene, xlabel="steps since the start", ylabel="error (cm)")
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    return fig


def paths_figure(plt, results, scenes, pis, half, n_paths=3):
    fig, axes = plt.subplots(
        len(scenes), n_paths, figsize=(2.8 * n_paths, 2.8 * len(scenes)), squeeze=False
    )
    for row, scene in zip(axes, scenes, strict=True):
        first = results[scene][pis[0]]
        for j, ax in enumerate(row):
            if j >= first["target"].shape[0]:
                ax.axis("off")
                continue
            true = first["target"][j]
            ax.plot(true[:, 0], true[:, 1], "k.-", lw=1.2, ms=2, label="true")
            for i, name in enumerate(pis):
                path = results[scene][name]["decoded"][j]
                ax.plot(
                    path[:, 0],
                    path[:, 1],
                    ".-",
                    color=f"C{i}",
                    lw=0.8,
                    ms=2,
                    label=name,
                )
            ax.plot(
                [-half, half, half, -half, -half],
                [-half, -half, half, half, -half],
                color="grey",
                lw=0.6,
            )
            ax.plot(0, 0, "go", ms=4)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(scene, fontsize=8)
    axes[0, 0].legend(fontsize=5, loc="lower left")
    fig.tight_layout()
    return fig


def motion_figure(plt, robot, pretraining):
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    series = [("robot (all scenes)", robot, "k")] + [
        (name, kin, f"C{i}") for i, (name, kin) in enumerate(pretraining.items())
    ]
    for name, kin, color in series:
        speed = np.asarray(kin.speed).ravel()
        turn = np.asarray(kin.turn_rate).ravel()[np.asarray(kin.turn_valid).ravel() > 0]
        axes[0].hist(
            speed,
            bins=np.linspace(0, 1.2, 61),
            density=True,
            histtype="step",
            color=color,
            label=name,
        )
        axes[1].hist(
            np.clip(turn, -15, 15),
            bins=np.linspace(-15, 15, 61),
            density=True,
            histtype="step",
            color=color,
            label=name,
        )
    axes[0].set(xlabel="speed (m/s)", ylabel="density")
    axes[1].set(xlabel="turn rate (rad/s, clipped to ±15)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def turning_first(windows: dict, n: int, horizon: int) -> dict:
    """``windows`` with the ``n`` that turn most over their first ``horizon`` steps
    moved to the front (they are the ones drawn), the rest in order."""
    dt = np.diff(windows["time"][:, : horizon + 1], axis=1)
    turn = np.abs(np.sum(windows["velocity"][:, :horizon, 2] * dt, axis=1))
    front = np.argsort(-turn, kind="stable")[:n]
    order = np.concatenate([front, np.setdiff1d(np.arange(turn.size), front)])
    return {k: v[order] for k, v in windows.items()}


def _cell(r, t) -> str:
    i = t - 1
    return f"{r['mean_cm'][i]:.1f} [{r['low_cm'][i]:.1f}, {r['high_cm'][i]:.1f}]"


def _zero_cell(r, t) -> str:
    i = t - 1
    return (
        f"{r['zero_mean_cm'][i]:.1f} [{r['zero_low_cm'][i]:.1f}, "
        f"{r['zero_high_cm'][i]:.1f}]"
    )


def window_mean(r, steps: int) -> float:
    return float(np.mean(r["mean_cm"][:steps]))


def main(argv=None) -> int:
    args = parse_args(argv)
    key = "smoke" if args.smoke else "reduced" if args.reduced else "study"
    sz = SIZES[key]
    if args.window_steps is not None:
        sz = dataclasses.replace(sz, window_steps=args.window_steps)
    from mpjax.errors import require

    require(sz.window_steps >= 1, f"--window-steps must be >= 1, got {sz.window_steps}")
    require(args.pi_steps is None or args.pi_steps >= 1, "--pi-steps must be >= 1")
    require(args.windows is None or args.windows >= 1, "--windows must be >= 1")
    require(args.velocity_scale > 0, "--velocity-scale must be > 0")
    scenes = tuple(args.scenes or (("aliased",) if args.smoke else SCENES))
    variants = tuple(args.variants or (("brain", "rate") if args.smoke else VARIANTS))
    data = _pairs(args.data, SCENES, "--data")
    given = _pairs(args.pi, VARIANTS, "--pi")
    given_matched = _pairs(args.pi_matched, VARIANTS, "--pi-matched")
    work = Path(args.out) if args.out else REPO / "runs" / NAME / key
    if args.report:
        report = Path(args.report)
    elif args.smoke:
        report = work / "report"
    else:
        report = (
            REPO
            / "experiments"
            / "reports"
            / NAME
            / ("cpu_reduced" if args.reduced else "")
        )

    import jax

    from mpjax.motion import match
    from mpjax.motion.trajectory import TrajectoryConfig
    from mpjax.pi import zero_shot as Z
    from mpjax.pi.motion_match import dataset_kinematics, matched_trajectory
    from mpjax.sim.dataset import gather_windows, read_motion, window_index

    settings = Z.ZeroShotSettings(
        steps=sz.window_steps,
        max_windows=args.windows,
        velocity_scale=args.velocity_scale,
        n_resamples=sz.resamples,
        n_place=sz.place,
        seed=args.seed,
        n_plot=3,
    )
    settings.validate()
    # bad input first, before any generation or training
    for path in data.values():
        motion, _ = read_motion(path)
        window_index(*motion["velocity"].shape[:2], sz.window_steps)
    for path in (*given.values(), *given_matched.values()):
        Z.load_pi(path, settings)
    require(
        sz.frames >= sz.window_steps + 1 or all(s in data for s in scenes),
        f"--window-steps {sz.window_steps} needs {sz.window_steps + 1} frames, the "
        f"generated datasets have {sz.frames}",
    )
    started = datetime.datetime.now(datetime.UTC)
    progress = not args.no_progress
    made = {"datasets generated": 0, "datasets reused": 0}
    made.update({"PIs trained": 0, "PIs reused": 0})
    for scene in scenes:
        if scene not in data:
            data[scene], new = ensure_dataset(
                scene, work / f"data_{scene}", sz, args.seed, progress
            )
            made["datasets generated" if new else "datasets reused"] += 1
        else:
            made["datasets reused"] += 1

    def pi(given_dir, *train_args):
        if given_dir is not None:
            made["PIs reused"] += 1
            return given_dir
        path, new = ensure_pi(*train_args)
        made["PIs trained" if new else "PIs reused"] += 1
        return path

    paper = TrajectoryConfig()
    pis: dict[str, Path] = {}
    for v in variants:
        pis[f"{v} (paper walk)"] = pi(
            given.get(v), work / f"pi_{v}", v, sz, paper, args
        )
    matched_cfg, record = None, None
    if not args.no_match:
        matched_cfg, record = matched_trajectory(
            paper, [data[s] for s in scenes], args.velocity_scale
        )
        for v in variants:
            pis[f"{v} (matched walk)"] = pi(
                given_matched.get(v),
                work / f"pi_{v}_matched",
                v,
                sz,
                matched_cfg,
                args,
                record,
            )
    results: dict[str, dict] = {}
    summaries: dict[str, dict] = {}
    arena = {}
    for name, run_dir in pis.items():
        source, pi_cfg, run = Z.load_pi(run_dir, settings)
        arena[name] = run.trajectory.arena_size
        for scene in scenes:
            motion, _ = read_motion(data[scene])
            index = window_index(
                *motion["velocity"].shape[:2],
                settings.steps,
                settings.stride,
                settings.max_windows,
                settings.seed,
            )
            windows = turning_first(
                gather_windows(motion, index, settings.steps),
                settings.n_plot,
                min(20, settings.steps),
            )
            result = Z.evaluate(source, pi_cfg, windows, settings)
            results.setdefault(scene, {})[name] = result
            summary = Z.summary(result, run.trajectory.arena_size, args.velocity_scale)
            summaries.setdefault(scene, {})[name] = {**summary, "run": str(run_dir)}

    # motion statistics: robot (pooled) beside the pretraining walks
    robot_kin, robot_dt = dataset_kinematics(
        [data[s] for s in scenes], args.velocity_scale
    )
    walks = {"paper walk": paper}
    if matched_cfg is not None:
        walks["matched walk"] = matched_cfg
    pre_kin = {
        name: match.pretraining_kinematics(jax.random.key(args.seed + i), cfg)
        for i, (name, cfg) in enumerate(walks.items())
    }
    stats = {"robot": dataclasses.asdict(match.motion_stats(robot_kin, robot_dt))}
    for name, kin in pre_kin.items():
        dt = np.full(np.shape(kin.speed), walks[name].dt)
        stats[name] = dataclasses.asdict(match.motion_stats(kin, dt))

    run = ZeroShotRun(
        report=report,
        args=args,
        sizes=sz,
        size_key=key,
        started=started,
        scenes=scenes,
        pis=pis,
        results=results,
        summaries=summaries,
        motion_stats=stats,
        match_record=record,
        arena=arena,
        kinematics=(robot_kin, pre_kin),
        made=made,
    )
    text = write_report(run)
    print(text.split("## Figures")[0])
    return 0


def write_report(run: ZeroShotRun) -> str:
    """Write ``report.md``, its figures and ``results.json`` into ``run.report``;
    returns the report's text."""
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_figure, atomic_write_json, atomic_write_text

    report, args, sz, scenes = run.report, run.args, run.sizes, run.scenes
    results, summaries, record = run.results, run.summaries, run.match_record
    report.mkdir(parents=True, exist_ok=True)
    names = list(run.pis)

    def save(fig, file):
        atomic_write_figure(report / file, fig)
        plt.close(fig)
        return file

    elapsed = (datetime.datetime.now(datetime.UTC) - run.started).total_seconds()
    steps = sz.window_steps
    half = min(run.arena.values()) / 2 / args.velocity_scale
    curves = save(curves_figure(plt, results, scenes, names, steps), "error_curves.png")
    paths = save(paths_figure(plt, results, scenes, names, half), "trajectories.png")
    motion = save(motion_figure(plt, *run.kinematics), "motion.png")
    command = " ".join(["python", "-m", f"experiments.{NAME}", *sys.argv[1:]])
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    lines = []
    if run.size_key == "smoke":
        lines += [
            "> **SMOKE RUN: tiny PIs and data, a pipeline check, NOT a result.**",
            "",
        ]
    lines += [
        f"# Figure 4c-d: zero-shot path integration on the quadruped ({sz.label})",
        "",
        "| | |",
        "| --- | --- |",
        f"| command | `{command}` |",
        f"| device | {device} |",
        f"| date | {run.started.strftime('%Y-%m-%d %H:%M UTC')} |",
        f"| wall time | {elapsed / 60:.1f} min ("
        + ", ".join(f"{k} {n}" for k, n in run.made.items())
        + ") |",
        f"| jax / python | {jax.__version__} / {platform.python_version()} |",
        f"| PIs | hidden {sz.hidden}, {sz.place} place cells, "
        f"{args.pi_steps or sz.pi_steps:,} pretraining steps (batch {sz.batch}) where "
        "trained here |",
        f"| windows | {steps} steps ({steps + 1} frames), non-overlapping, all robots; "
        f"velocity_scale {args.velocity_scale} |",
        f"| interval | 95 % percentile bootstrap over windows ({sz.resamples} "
        "resamples) |",
        "",
    ]
    if run.size_key != "study":
        study = "python -m experiments.fig4cd_zero_shot"
        lines += [
            f"Study size (GPU, not run here): `{study}` (hidden 256, 3600 place "
            "cells, 500,000 pretraining steps per PI, 64 robots x 2,000 frames per "
            "scene: 3,072 windows of 40 steps per scene); with the PC study's PIs and "
            "datasets: `... --pi brain=RUN --pi rate=RUN --data aliased=DIR ...`.",
            "",
        ]
    marks = sorted({1, 5, min(PC_WINDOW_STEPS, steps), min(20, steps), steps})
    lines += [
        "## Decoded error vs steps since the start (cm, mean [95 % interval])",
        "",
        f"Step {PC_WINDOW_STEPS} is the end of the PC study's 10-frame windows; step "
        "20 the pretraining length T. 'outside arena' is the fraction of windows whose "
        "true position has left the PI's arena (the place code cannot represent it).",
        "",
    ]
    for scene in scenes:
        first = summaries[scene][names[0]]
        lines += [
            f"### {scene} ({first['n_windows']} windows)",
            "",
            "| estimate | "
            + " | ".join(f"step {t}" for t in marks)
            + f" | mean steps 1-{min(PC_WINDOW_STEPS, steps)} |",
            "| --- |" + " --- |" * (len(marks) + 1),
        ]
        for name in names:
            r = results[scene][name]
            lines.append(
                f"| {name} | "
                + " | ".join(_cell(r, t) for t in marks)
                + f" | {window_mean(r, PC_WINDOW_STEPS):.1f} |"
            )
        r = results[scene][names[0]]
        zero = float(np.mean(r["zero_mean_cm"][:PC_WINDOW_STEPS]))
        lines.append(
            "| constant start | "
            + " | ".join(_zero_cell(r, t) for t in marks)
            + f" | {zero:.1f} |"
        )
        outside = first["outside_arena"]
        lines.append(
            "| outside arena | "
            + " | ".join(f"{outside[t - 1]:.2f}" for t in marks)
            + " | |"
        )
        lines.append("")

    outside = np.mean([summaries[s][names[0]]["outside_arena"] for s in scenes], 0)
    beyond = np.flatnonzero(outside > 0.5)
    if beyond.size:
        lines += [
            f"From step {beyond[0] + 1} on, more than half of the windows (scenes "
            "averaged) have left the PI's arena: past that, the error grows with the "
            "distance outside it whatever the PI (a smaller --velocity-scale keeps "
            "the robot inside for longer).",
            "",
        ]
    # which PI the PC study should use
    lines += ["## Paper walk vs matched walk", ""]
    verdict = {}
    for v in dict.fromkeys(n.split(" ")[0] for n in names):
        a, b = f"{v} (paper walk)", f"{v} (matched walk)"
        if a not in names or b not in names:
            continue
        ea = np.mean([window_mean(results[s][a], PC_WINDOW_STEPS) for s in scenes])
        eb = np.mean([window_mean(results[s][b], PC_WINDOW_STEPS) for s in scenes])
        t_idx = min(PC_WINDOW_STEPS, steps) - 1
        wins = sum(
            results[s][b]["high_cm"][t_idx] < results[s][a]["low_cm"][t_idx]
            for s in scenes
        )
        losses = sum(
            results[s][a]["high_cm"][t_idx] < results[s][b]["low_cm"][t_idx]
            for s in scenes
        )
        choice = "matched-walk" if eb < ea else "paper-walk"
        verdict[v] = choice
        zero = np.mean(
            [np.mean(results[s][a]["zero_mean_cm"][:PC_WINDOW_STEPS]) for s in scenes]
        )
        if min(ea, eb) >= zero:
            verdict[v] = "neither"
            lines.append(
                f"- {LABELS.get(v, v)}: {ea:.1f} cm (paper walk) and {eb:.1f} cm "
                f"(matched walk) over steps 1-{PC_WINDOW_STEPS}, no better than the "
                f"constant start ({zero:.1f} cm): neither is a usable prior at this "
                "size (not trained far enough)."
            )
            continue
        lines.append(
            f"- {LABELS.get(v, v)}: mean error over steps 1-{PC_WINDOW_STEPS} "
            f"(scenes averaged) {ea:.1f} cm with the paper walk, {eb:.1f} cm with the "
            f"matched walk; at step {t_idx + 1} the matched PI's interval lies below "
            f"the paper PI's in {wins} of {len(scenes)} scenes, above it in {losses}. "
            f"**On this evidence the PC study should use the {choice} PI.**"
        )
    if not verdict:
        lines.append("(no matched PIs: run without --no-match to compare)")
    lines.append("")
    lines += ["## Motion: robot vs pretraining walks", ""]
    lines += [
        "| stream | dt (s) | speed mean (m/s) | speed 5-50-95 % | turn rate median "
        "(rad/s) | turn robust sd | turn sd |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in run.motion_stats.items():
        lines.append(
            f"| {name} | {s['dt']:.3f} | {s['speed_mean']:.3f} | {s['speed_p05']:.2f}"
            f" - {s['speed_p50']:.2f} - {s['speed_p95']:.2f} | {s['turn_median']:.2f} "
            f"| {s['turn_robust_std']:.2f} | {s['turn_std']:.2f} |"
        )
    if record is not None:
        m = record["set"]
        lines += [
            "",
            f"Matched walk (pooled over {', '.join(scenes)}): dt {m['dt']:.3f} s, "
            f"speed_scale {m['speed_scale']:.4f} m/s (paper 0.18), turn_mean "
            f"{m['turn_mean']:.3f}, turn_std {m['turn_std']:.3f} rad/s (paper 2.304); "
            "recorded as `motion_match` in the matched runs' config.json.",
        ]
    lines.append("")
    lines += [
        "## Figures",
        "",
        f"Error vs steps since the start (shaded: 95 % interval; dashed: constant "
        f"start; lines at step {PC_WINDOW_STEPS} and T = 20): ![curves]({curves})",
        "",
        "Reconstructed (colours) vs true (black) paths from the start (green), the "
        f"PI's arena in grey (paper Fig. 4d): ![paths]({paths})",
        "",
        "Per-step speed and turn rate of the robot's velocity stream (as fed to the "
        f"PI) beside the pretraining walks': ![motion]({motion})",
        "",
    ]
    text = "\n".join(lines)
    atomic_write_json(
        report / "results.json",
        {
            "summaries": summaries,
            "motion": run.motion_stats,
            "motion_match": record,
            "choice": verdict,
        },
    )
    atomic_write_text(report / "report.md", text)
    return text


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
