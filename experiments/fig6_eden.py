"""Figure 6: EDEN, the real-world garden trail, here the simulated ``eden`` scene.

Offline (Fig. 6b-c): two PC models trained with the real-world recipe (Adam 1e-3,
OneCycle, 50 epochs; the paper's ImageNet-initialised encoder is not available offline,
so the encoder trains from scratch), without and with the brain-inspired PI constraint
(KL, lambda 0.2). Reported: next-image error and H(k) / LCMC(k), position probe error,
and offline landmark identification: the latents of training frames within
``--radius`` of four predefined landmarks (bridge, pond, gravel piles, vegetation) form
a memory bank; each held-out frame near a landmark is assigned the landmark of its
nearest bank embedding (``mpjax.metrics.landmarks``).

Online (Fig. 6d-f, ``mpjax.sim.online``): both pretrained models are deployed on the
simulated quadruped. In each of ``--trials`` trials (the same trials for both models)
the robot starts on the trail within ``--spawn-radius`` of a landmark, walks one
warm-up and one query window of its own first-person frames, the model's last latent
of the query window is matched to the memory bank to identify the nearest landmark,
and the robot navigates there with the dataset's waypoint follower for
``--nav-frames`` frames. Success: it ends within ``--goal-radius`` of the landmark
truly nearest to its query position. Paper (physical robot, 10 trials): 9/10 with the
constraint vs 4/10 without, every failure choosing the second-closest landmark.

    python -m experiments.fig6_eden            # full (GPU)
    python -m experiments.fig6_eden --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from experiments import _common as C
from experiments import _pc as P
from mpjax.metrics import intervals as I
from mpjax.pc import summary as S

NAME = "fig6_eden"
LANDMARKS = ("bridge", "pond", "gravel", "vegetation")
#: Fig. 6d: successful online trials out of 10 on the physical robot.
PAPER_ONLINE = {"none": (4, 10), "brain-pi": (9, 10)}


def landmark_scores(run: Path, landmarks: np.ndarray, radius: float) -> dict:
    import jax.numpy as jnp

    from mpjax.io import load_npz
    from mpjax.metrics import landmarks as lm

    z = load_npz(run / "latents.npz")
    bank = lm.build_memory_bank(
        z["train_latent"], z["train_position"], landmarks, radius
    )
    near = (
        np.asarray(
            lm.landmark_labels(
                jnp.asarray(z["val_position"]), jnp.asarray(landmarks), radius
            )
        )
        >= 0
    )
    if not near.any() or not (np.asarray(bank.labels) >= 0).any():
        return {"success_rate": float("nan"), "n_queries": 0, "confusion": []}
    out = lm.landmark_identification(
        bank, z["val_latent"][near], z["val_position"][near], landmarks
    )
    return {
        "success_rate": float(out["success_rate"]),
        "n_queries": int(out["n_queries"]),
        "confusion": np.asarray(out["confusion"]).tolist(),
    }


def online_trials(args, data: Path, runs: dict, work: Path, progress: bool, seed: int):
    """Fig. 6d-f in simulation: ``{source: TrialRecord}`` of both models of one seed
    on the same trials (drawn from ``seed``; records saved to
    ``work/online_trials.npz``)."""
    from mpjax.config import from_dict
    from mpjax.errors import require
    from mpjax.io import atomic_save_npz
    from mpjax.metrics import landmarks as lm
    from mpjax.pc import online as pc_online
    from mpjax.sim import online
    from mpjax.sim.dataset import read_meta
    from mpjax.sim.generate import GenerateConfig

    gen_cfg = from_dict(GenerateConfig, read_meta(data)["config"])
    world = online.quadruped_world(gen_cfg, LANDMARKS)
    models, seq_lens = [], set()
    for source, run in runs.items():
        embed, model_cfg = pc_online.embedder(run)
        bank = pc_online.memory_bank(run, world.landmark_xy, args.radius)
        identify = lm.landmark_identifier(bank, len(LANDMARKS))
        models.append(online.OnlineModel(source, embed, identify))
        seq_lens.add(model_cfg.seq_len)
    require(len(seq_lens) == 1, f"the PC models' windows differ: {sorted(seq_lens)}")
    cfg = online.OnlineConfig(
        trials=args.trials,
        landmarks=LANDMARKS,
        seq_len=seq_lens.pop(),
        spawn_radius=args.spawn_radius,
        nav_frames=args.nav_frames,
    )
    rollouts = online.run_trials(world, models, cfg, seed=seed, progress=progress)
    records = {
        source: lm.score_trials(rollout, world.landmark_xy, args.goal_radius)
        for source, rollout in rollouts.items()
    }
    flat = {
        f"{source}/{field}": np.asarray(value)
        for source, record in records.items()
        for field, value in record._asdict().items()
    }
    atomic_save_npz(work / "online_trials.npz", **flat)
    return records, cfg, world.fps


def online_table(records: dict) -> str:
    """The online results of ``{seed: {source: TrialRecord}}``: trials summed over
    seeds, and per-seed rates as means [95 % t interval], changes versus PC as the
    mean per-seed paired difference."""
    from mpjax.metrics import landmarks as lm

    scores = {
        source: {seed: lm.summarize_trials(r[source]) for seed, r in records.items()}
        for source in next(iter(records.values()))
    }
    base = scores.get("none")
    lines = [
        "| model | seeds | success, all trials | success rate per seed | vs PC | "
        "success (paper, robot) | identification accuracy | reached the predicted "
        "landmark | failures | failures choosing the 2nd-closest |",
        "|---|---:|---|---|---|---|---|---|---|---|",
    ]
    for source, per_seed in scores.items():
        ok, of = PAPER_ONLINE[source]
        successes = sum(s["successes"] for s in per_seed.values())
        trials = sum(s["trials"] for s in per_seed.values())
        failures = sum(s["failures"] for s in per_seed.values())
        second = sum(s["failures_second_closest"] for s in per_seed.values())
        share = "n/a" if failures == 0 else f"{second} ({second / failures:.0%})"
        rate = S.seed_values(per_seed, "success_rate")
        change = (
            "-"
            if per_seed is base or base is None
            else I.format_change(
                I.paired_change(rate, S.seed_values(base, "success_rate"), False),
                True,
                False,
                2,
            )
        )

        def mean(key, values=per_seed):
            iv = I.t_interval(list(S.seed_values(values, key).values()))
            return I.format_interval(iv, 2)

        lines.append(
            f"| {S.LABELS[source]} | {len(per_seed)} | {successes}/{trials} "
            f"({successes / trials:.0%}) | {mean('success_rate')} | {change} | "
            f"{ok}/{of} ({ok / of:.0%}) | {mean('identification_accuracy')} | "
            f"{mean('navigation_rate')} | {failures} | {share} |"
        )
    return "\n".join(lines)


def landmark_table(ident: dict) -> str:
    """Offline identification of ``{label: {seed: landmark_scores}}``: success rate
    mean [95 % t interval] and its paired change versus the first row (absolute),
    queries and confusion summed over seeds."""
    rows = list(ident.items())
    base = rows[0][1]
    lines = [
        "| model | seeds | success rate | vs PC | queries (all seeds) | confusion "
        "(rows: true; all seeds) |",
        "|---|---:|---|---|---:|---|",
    ]
    for label, per_seed in rows:
        rate = S.seed_values(per_seed, "success_rate")
        change = (
            "-"
            if per_seed is base
            else I.format_change(
                I.paired_change(rate, S.seed_values(base, "success_rate"), False),
                True,
                False,
                3,
            )
        )
        confusions = [np.asarray(r["confusion"]) for r in per_seed.values()]
        confusions = [c for c in confusions if c.size]
        confusion = np.sum(confusions, axis=0).tolist() if confusions else []
        lines.append(
            f"| {label} | {len(per_seed)} | "
            f"{I.format_interval(I.t_interval(list(rate.values())), 3)} | {change} | "
            f"{sum(r['n_queries'] for r in per_seed.values())} | {confusion} |"
        )
    return "\n".join(lines)


def rollout_figure(path: Path, scene, records: dict, n_show: int = 6) -> None:
    """Fig. 6e-f: representative rollouts (the same trials for every model, those
    where the models' outcomes differ first) over the scene's top-down map; green =
    success, red = failure, thick = query walk."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_figure

    marks = np.asarray([scene.landmarks[n] for n in LANDMARKS])
    picture = scene.map_image(min(scene.occupancy.resolution, 0.05))
    fig, axes = plt.subplots(1, len(records), figsize=(5.2 * len(records), 5.4))
    axes = np.atleast_1d(axes)
    outcomes = np.stack([r.success for r in records.values()])  # [models, N]
    differ = (outcomes != outcomes[:1]).any(axis=0)
    shown = np.argsort(~differ, kind="stable")[:n_show]
    for ax, (source, r) in zip(axes, records.items(), strict=True):
        ax.imshow(picture, origin="lower", extent=scene.extent)
        for i in shown:
            colour = "lime" if r.success[i] else "red"
            q = r.query_frames
            ax.plot(r.path[i, :q, 0], r.path[i, :q, 1], color=colour, lw=3)
            ax.plot(r.path[i, q - 1 :, 0], r.path[i, q - 1 :, 1], color=colour, lw=1)
            ax.plot(*r.path[i, 0], "o", color="white", ms=4, mec="k")
            ax.plot(*r.path[i, -1], "x", color=colour, ms=7, mew=2)
            ax.annotate(
                f"trial {i}",
                r.path[i, 0],
                color="white",
                fontsize=7,
                xytext=(-10, -12),
                textcoords="offset points",
            )
        for name, (x, y) in zip(LANDMARKS, marks, strict=True):
            ax.plot(x, y, "*", color="yellow", ms=11, mec="k")
            ax.annotate(
                name,
                (x, y),
                color="yellow",
                fontsize=8,
                xytext=(4, 4),
                textcoords="offset points",
            )
        wins = int(np.sum(r.success))
        ax.set(
            title=f"{S.LABELS[source]}: {wins}/{len(r.success)} successful",
            xlabel="x (m)",
            ylabel="y (m)",
        )
    atomic_write_figure(path, fig)
    plt.close(fig)


def main(argv=None):
    p = C.parser(NAME, __doc__.split("\n\n")[0], "pc")
    p.add_argument(
        "--radius",
        type=float,
        default=None,
        help="landmark radius (m; default 1, --smoke 3)",
    )
    p.add_argument(
        "--trials", type=int, default=None, help="online trials (50; --smoke 2)"
    )
    p.add_argument(
        "--nav-frames",
        type=int,
        default=None,
        help="frames of online navigation (400 = 40 s; --smoke 20)",
    )
    p.add_argument(
        "--goal-radius",
        type=float,
        default=1.0,
        help="online success radius around the true nearest landmark (m)",
    )
    p.add_argument(
        "--spawn-radius",
        type=float,
        default=3.0,
        help="online starts lie within this of a landmark (m)",
    )
    args = p.parse_args(argv)
    if args.radius is None:
        args.radius = 3.0 if args.smoke else 1.0
    if args.trials is None:
        args.trials = 2 if args.smoke else 50
    if args.nav_frames is None:
        args.nav_frames = 20 if args.smoke else 400
    from mpjax.errors import require

    require(args.trials >= 1, f"--trials must be >= 1, got {args.trials}")
    require(args.nav_frames >= 1, f"--nav-frames must be >= 1, got {args.nav_frames}")
    from mpjax.sim import scenes

    seeds = P.seeds(args)
    sz = P.sizes(args, real=True)
    work, report = C.work_dir(NAME, args), C.report_dir(NAME, args)
    progress = not args.no_progress
    data = P.ensure_dataset("eden", work, sz, args.seed, progress)
    pi = P.ensure_pi("brain", work, sz, args.smoke, progress, args.pi_brain)
    scene = scenes.build_scene("eden")
    marks = np.asarray([scene.landmarks[n] for n in LANDMARKS], np.float64)
    layout = {"none": "pc", "brain-pi": "pc_brain"}
    runs = {
        "pc": (data, {}),
        "pc_brain": (data, dict(constraint="brain-pi", pi=pi)),
    }
    results = P.run_seeds(args, work, sz, runs, recipe="real", save_latents=True)
    rows = [(S.LABELS[source], results[path]) for source, path in layout.items()]
    ident, records = {S.LABELS[source]: {} for source in layout}, {}
    for seed in seeds:
        root = P.seed_dir(work, seed, args)
        for source, path in layout.items():
            ident[S.LABELS[source]][seed] = landmark_scores(
                root / path, marks, args.radius
            )
        records[seed], ocfg, fps = online_trials(
            args,
            data,
            {source: root / path for source, path in layout.items()},
            root,
            progress,
            seed,
        )
    first = records[seeds[0]]["none"]
    nav_frames = first.path.shape[1] - first.query_frames
    report.mkdir(parents=True, exist_ok=True)
    S.curves_figure(
        report / "neighborhood.png",
        [("eden", [(label, S.mean_summary(r)) for label, r in rows])],
    )
    rollout_figure(report / "online_rollouts.png", scene, records[seeds[0]])
    body = (
        f"Scene eden: {sz.robots} robots x {sz.frames} frames at {sz.resolution} px; "
        f"real-world recipe, {sz.epochs} epochs; brain PI pretrained {sz.pi_steps} "
        f"steps. Landmarks {', '.join(LANDMARKS)}, radius {args.radius} m. Changes "
        f"relative to plain PC of the same seed. {S.seeds_note(len(seeds))}\n\n"
        "## Offline metrics (Fig. 6b-c)\n\n"
        + S.seed_table(rows, rows[0][1])
        + "\n\n![H(k), LCMC(k)](neighborhood.png) (means over seeds)\n"
        + "\n\n## Landmark identification, offline (held-out frames)\n\n"
        + "'vs PC': absolute change of the success rate.\n\n"
        + landmark_table(ident)
        + "\n\n## Online landmark identification and navigation (Fig. 6d-f)\n\n"
        + f"{ocfg.trials} trials per model and seed, the same for both models of a "
        f"seed (drawn from the seed): start within {ocfg.spawn_radius} m of a "
        "landmark, "
        f"{ocfg.warmup_windows} warm-up + 1 query window of {ocfg.seq_len} frames "
        f"walking towards a waypoint {ocfg.query_min}-{ocfg.query_max} m ahead, "
        f"identification by the last query latent's nearest memory-bank embedding "
        f"(l2, bank radius {args.radius} m), then {nav_frames} frames "
        f"({nav_frames / fps:.0f} s at {fps:g} fps) of navigation to the predicted "
        f"landmark. Success: ending within {args.goal_radius} m of the landmark "
        "nearest to the query position. The paper's numbers are from 10 trials "
        "on the physical robot, where all failures chose the second-closest "
        "landmark.\n\n"
        + online_table(records)
        + f"\n\nRepresentative rollouts of seed {seeds[0]} (the same trials for both "
        "models; thick: "
        "query walk, thin: navigation; green: success, red: failure; o start, "
        "x end):\n\n![online rollouts](online_rollouts.png)\n"
    )
    title = "Figure 6: EDEN offline evaluation and online landmark navigation"
    meta = P.meta(NAME, args, sz, real=True)
    path = C.write_report(report, C.header(title, meta) + body)
    print(f"report: {path}")


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
