"""The paper's PC study: every predictive-coding model of Figs. 2, 5, 6, S3-S4 and Supp.
Tables S1-S2, from shared data, one model after another.

The union of the figures' models (scene x constraint source x geo loss x lambda x seed,
deduplicated: 15 models per seed) lives in one work directory. Each scene's dataset is
generated once (``data_<scene>/``); the brain and rate PIs are pretrained once
(``pi_brain/``, ``pi_rate/``) or taken from ``--pi-dir`` / ``--pi-brain`` /
``--pi-rate``. The models of one scene and input stream form a group; the models train
one after another on one device, to ``--time-budget`` seconds; checkpoints are written
atomically and a re-run of the same command resumes exactly (the compiled programs come
back from JAX's compilation cache in ``WORK/jax_cache/``). Every model is an ordinary PC
run directory (``runs/NAME/``), evaluated (``eval.json``) as soon as it has trained;
the report lists models x epochs done, the loss balance (``L_img``, ``lambda L_geo`` and
their ratio, last epoch), the quality of each PI prior (its zero-shot error on each
scene's dataset, ``WORK/zero_shot.json``) and each figure's results table.
``WORK/<figure>/`` then holds each figure script's layout as links into the study, every
seed in ``seed_<s>/``, so that ``python -m experiments.fig5_constraints --from WORK``
(with the study's size flags, and ``--seeds N`` for N of its seeds) writes its report
training nothing. With several seeds every results table gives means over seeds with
95 % t intervals, changes versus plain PC as mean per-seed paired differences.

    python -m experiments.pc_study                      # full (GPU)
    python -m experiments.pc_study --time-budget 540    # one ten-minute job; re-run
    python -m experiments.pc_study --smoke              # the whole union, tiny, CPU
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

from experiments import _common as C
from experiments import _jobs as J
from experiments import _pc as P
from mpjax.errors import require

NAME = "pc_study"


def _parser():
    p = C.parser(NAME, __doc__.split("\n\n")[0], "pc")
    p.add_argument(
        "--models",
        default=None,
        help="comma-separated scene/source[/loss/lambda] models instead of the "
        "paper's union (e.g. aliased/none,aliased/brain-pi/kl/0.2)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="seconds for this call (training, then evaluation); re-run to resume",
    )
    p.add_argument(
        "--pi-dir",
        default=None,
        help="a folder holding pi_brain/ and pi_rate/ PI run directories (e.g. "
        "another study's work directory)",
    )
    p.add_argument(
        "--geo-reduction",
        default="sum",
        choices=("sum", "mean"),
        help="the place term of L_geo over the cells (sum: the KL itself)",
    )
    p.add_argument(
        "--kl-direction",
        default="forward",
        choices=("forward", "paper"),
        help="KL(p || p_hat) (forward, default) or KL(p_hat || p) as the paper writes "
        "it (collapses the position head under the SGD recipe)",
    )
    p.add_argument(
        "--pixels",
        default="standardised",
        choices=("standardised", "unit"),
        help="frames standardised per channel with a linear image output (the "
        "reference's recipe, default) or [0, 1] with a sigmoid output",
    )
    p.add_argument(
        "--list", action="store_true", help="print the ids of the missing jobs and exit"
    )
    p.add_argument("--job", default=None, help="run exactly this job id")
    p.add_argument(
        "--next",
        type=int,
        default=None,
        help="run the N next missing jobs in priority order",
    )
    p.add_argument(
        "--from-records",
        default=None,
        help="write the report of the job records in this folder and exit "
        "(several comma-separated folders, one recipe each: one report of all, in "
        "--report)",
    )
    p.add_argument(
        "--train-only",
        action="store_true",
        help="train and checkpoint only; a later call without it evaluates",
    )
    return p


def study_specs(args):
    """The validated, deduplicated models of ``args``."""
    from mpjax.pc import study

    require(args.seeds >= 1, f"--seeds must be >= 1, got {args.seeds}")
    seeds = [args.seed + i for i in range(args.seeds)]
    if args.models is None:
        return sorted(study.paper_union(seeds), key=J.priority)
    entries = [t for t in args.models.split(",") if t.strip()]
    require(entries, "--models lists no model")
    specs = study.dedupe(study.parse_model(t, s) for s in seeds for t in entries)
    return sorted(specs, key=J.priority)


def records_dir(args, sz) -> Path:
    """``--report``, else ``runs/pc_study-smoke/report`` for a smoke run, else
    ``experiments/reports/pc_study/<recipe>-<size>/``: one folder of job records per
    recipe and size."""
    if args.report or args.smoke:
        return C.report_dir(NAME, args)
    return C.REPORTS / NAME / f"{J.recipe_tag(args)}-{J.size_tag(sz)}"


def selected(specs, args, sz, folder: Path) -> list:
    """The models this call runs: ``--job`` (exactly one), ``--next N`` (the first N
    without a record, in priority order) or all."""
    if args.job is not None:
        chosen = [m for m in specs if J.job_id(args, sz, m.name) == args.job]
        require(chosen, f"--job {args.job}: no such job in this study (see --list)")
        return chosen
    if args.next is not None:
        require(args.next >= 1, f"--next must be >= 1, got {args.next}")
        return missing(specs, args, sz, folder)[: args.next]
    return specs


def missing(specs, args, sz, folder: Path) -> list:
    """The models without a job record in ``folder``, in priority order."""
    done = {p.stem for p in (folder / J.JOBS).glob("*.json")}
    return [m for m in specs if J.job_id(args, sz, m.name) not in done]


def job_record(args, sz, m, summary: dict, run: Path, inputs: dict, seconds) -> dict:
    """The small record a job leaves (:mod:`experiments._jobs`)."""
    import jax

    rows = epoch_rows(run)
    last = rows[-1] if rows else {}
    walls = [float(r["wall_s"]) for r in rows]
    starts = [0.0, *walls[:-1]]
    # a resumed call restarts the clock
    train_s = sum(w - a if w > a else w for a, w in zip(starts, walls, strict=True))
    keep = ("train_img_term", "train_geo_term", "geo_img_ratio", "val_head_error")
    meta = C.provenance(NAME, args, "", [])
    return {
        "id": J.job_id(args, sz, m.name),
        "recipe": {
            "version": J.recipe_tag(args),
            "pixels": args.pixels,
            "kl_direction": args.kl_direction,
            "geo_reduction": args.geo_reduction,
        },
        "size": dataclasses.asdict(sz),
        "model": m._asdict() | {"name": m.name},
        "metrics": {k: v for k, v in summary.items() if k not in ("run", "data")},
        "loss_balance": {k: float(last[k]) for k in keep if last.get(k)},
        "head": "-" if m.source in ("none", "velocity") else head_state(rows),
        "inputs": inputs,
        "timing": {"train_s": train_s, **seconds},
        "device": jax.devices()[0].device_kind,
        "versions": J.versions(),
        "command": meta["command"],
        "date": meta["date"],
    }


def existing_pis(args, variants) -> dict[str, Path]:
    """The PI run directories given on the command line, checked."""
    out = {}
    for v in variants:
        given = getattr(args, f"pi_{v}")
        if given is None and args.pi_dir is not None:
            given = str(Path(args.pi_dir) / f"pi_{v}")
        if given is not None:
            path = Path(given)
            require(
                (path / "config.json").is_file()
                and (path / "checkpoint.npz").is_file(),
                f"no {v} PI run in {path} (needs config.json and checkpoint.npz)",
            )
            out[v] = path
    return out


def pi_shape(pis: dict[str, Path]) -> tuple[int, int] | None:
    """``(place cells, hidden units)`` shared by the PIs (UserError if they differ)."""
    from mpjax.pi import load_run

    shapes = {v: load_run(p)[0] for v, p in pis.items()}
    if not shapes:
        return None
    values = {(c.n_place, c.n_hidden) for c in shapes.values()}
    require(
        len(values) == 1,
        "the PIs differ in size ("
        + ", ".join(f"{v}: {c.n_place} place cells" for v, c in shapes.items())
        + "); the models' position head takes one place-cell count",
    )
    return values.pop()


def member_configs(specs, data: dict, pis: dict, shape, sz, sz_real, args):
    """``{group key: [Member]}`` with every model's training config."""
    from mpjax.pc import fit, study

    out = {}
    for key, models in study.groups(specs).items():
        members = []
        for m in models:
            size = sz_real if m.recipe == "real" else sz
            variant = m.source.split("-")[0] if m.source.endswith("-pi") else None
            cfg = fit.train_config(
                data[m.scene],
                recipe=m.recipe,
                smoke=args.smoke,
                cpu=size.scale == "cpu",
                constraint=m.source,
                pi=pis.get(variant),
                geo_loss=m.geo_loss or "kl",
                lambda_geo=m.lambda_geo or 0.2,
                epochs=size.epochs,
                max_steps=size.max_steps or None,
                seed=m.seed,
            )
            model = cfg.model
            if shape is not None:  # one position head for every model of the study
                model = dataclasses.replace(
                    model, n_place=shape[0], pos_hidden=shape[1]
                )
            cfg = dataclasses.replace(
                cfg,
                model=dataclasses.replace(model, pixels=args.pixels),
                geo_reduction=args.geo_reduction,
                kl_direction=args.kl_direction,
            )
            members.append(study.Member(m.name, cfg))
        out[key] = members
    return out


#: where each figure script keeps a model's run in its work directory
FIGURE_RUNS = {
    "fig2_pc_maps": lambda m: f"{m.scene}/{'pc' if m.source == 'none' else 'pc_brain'}",
    "fig5_constraints": lambda m: m.source,
    "tableS1_S2_losses_lambda": lambda m: (
        "pc" if m.source == "none" else f"brain_{m.geo_loss}_{m.lambda_geo:g}"
    ),
    "fig6_eden": lambda m: "pc" if m.source == "none" else "pc_brain",
}


def _link(link: Path, target: Path) -> None:
    """``link`` -> ``target`` (relative), replacing an older link."""
    import os

    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink():
        link.unlink()
    link.symlink_to(os.path.relpath(target.resolve(), link.parent.resolve()))


def write_figure_dirs(work: Path, specs, evaluated, data: dict, pis: dict, seed: int):
    """``WORK/<figure>/``: each figure script's work-directory layout, as links to the
    study's datasets, PIs and evaluated (or diverged) runs, so that ``--from WORK``
    reports from them (``experiments/_common.py``): every seed of ``specs`` in
    ``seed_<s>/<layout>``, and ``seed``'s models also in ``<layout>`` itself."""
    from mpjax.pc import study

    for s in sorted({m.seed for m in specs}):
        for fig, models in study.figure_models(s).items():
            root = work / fig
            for m in models:
                run = work / "runs" / m.name
                if m.name in evaluated or not _finite_training(run):
                    _link(root / f"seed_{s}" / FIGURE_RUNS[fig](m), run)
                    if s == seed:
                        _link(root / FIGURE_RUNS[fig](m), run)
    for fig in study.figure_models(seed):
        for scene, path in data.items():
            _link(work / fig / f"data_{scene}", path)
        for variant, path in pis.items():
            _link(work / fig / f"pi_{variant}", path)


ZERO_SHOT = "zero_shot.json"


def _window_errors(source, pi_cfg, run, motion: dict, settings) -> dict:
    """:func:`mpjax.pc.zero_shot.summary` of a loaded PI on ``settings.steps``-step
    windows of ``motion``, plus per step ``t`` the mean error over steps ``1..t`` of a
    window, averaged over windows, with its 95 % bootstrap interval
    (``window_mean_cm``, ``window_low_cm``, ``window_high_cm`` and ``zero_``-prefixed
    for the constant start)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mpjax.pc import zero_shot as Z
    from mpjax.pi.zero_shot import error_curve

    steps = settings.steps
    index = Z.window_index(
        *motion["velocity"].shape[:2],
        steps,
        settings.stride,
        settings.max_windows,
        settings.seed,
    )
    windows = Z.gather_windows(motion, index, steps)
    result = Z.evaluate(source, pi_cfg, windows, settings)
    out = Z.summary(result, run.trajectory.arena_size, settings.velocity_scale)
    keys = jax.random.split(jax.random.fold_in(jax.random.key(settings.seed), 1))
    count = np.arange(1, steps + 1, dtype=np.float32)
    for prefix, key, errors in zip(
        ("", "zero_"), keys, (result["error_cm"], result["zero_error_cm"]), strict=True
    ):
        running = (np.cumsum(errors, axis=1) / count).astype(np.float32)  # [N, L]
        curve = error_curve(key, jnp.asarray(running), len(index), settings.n_resamples)
        out[f"{prefix}window_mean_cm"] = np.asarray(curve.mean).tolist()
        out[f"{prefix}window_low_cm"] = np.asarray(curve.low).tolist()
        out[f"{prefix}window_high_cm"] = np.asarray(curve.high).tolist()
    return out


def prior_quality(work: Path, data, pis, groups, scene_of, args, log) -> dict:
    """``WORK/zero_shot.json``: every PI of the study decoded zero-shot on every
    scene's dataset as the PC constraint feeds it (:mod:`mpjax.pc.zero_shot`), over
    windows of the PC models' length (``seq_len - 1`` steps) and of the PI's
    pretraining length T (capped by the dataset's frames). An entry whose PI run,
    dataset and settings are unchanged is reused, not recomputed."""
    from mpjax.io import atomic_write_json
    from mpjax.pc import zero_shot as Z
    from mpjax.pc.constraint import ConstraintConfig

    path = work / ZERO_SHOT
    try:
        old = json.loads(path.read_text()).get("entries", []) if path.is_file() else []
    except (OSError, json.JSONDecodeError):
        old = []
    cached = {(e.get("scene"), e.get("pi")): e for e in old}
    members = [m for ms in groups.values() for m in ms]
    scale = next(
        (
            m.cfg.constraint.velocity_scale
            for m in members
            if m.cfg.constraint.pi_run is not None
        ),
        ConstraintConfig().velocity_scale,
    )
    entries, motions = [], {}
    for scene, data_dir in data.items():
        pc_steps = (
            min(m.cfg.model.seq_len for m in members if scene_of[m.name] == scene) - 1
        )
        for variant, run_dir in pis.items():
            settings = Z.ZeroShotSettings(
                steps=pc_steps,
                max_windows=256 if args.smoke else 2048,
                velocity_scale=scale,
                n_resamples=200 if args.smoke else 1000,
                seed=args.seed,
            )
            key = {
                "run": str(run_dir),
                "run_config_sha256": J.sha256(Path(run_dir) / "config.json"),
                "checkpoint_sha256": J.sha256(Path(run_dir) / "checkpoint.npz"),
                "data": str(data_dir),
                "data_meta_sha256": J.sha256(Path(data_dir) / "meta.json"),
                "settings": dataclasses.asdict(settings),
            }
            entry = cached.get((scene, variant))
            if entry is not None and entry.get("key") == key:
                entries.append(entry)
                continue
            log(f"zero-shot: {variant} PI on the {scene} dataset")
            if scene not in motions:
                motions[scene] = Z.read_motion(data_dir)[0]
            motion = motions[scene]
            source, pi_cfg, run = Z.load_pi(run_dir, settings)
            frames = motion["velocity"].shape[1]
            pretraining = min(int(run.trajectory.n_steps), frames - 1)
            windows = {
                "pc": _window_errors(source, pi_cfg, run, motion, settings),
                "pretraining": _window_errors(
                    source,
                    pi_cfg,
                    run,
                    motion,
                    dataclasses.replace(settings, steps=pretraining),
                ),
            }
            entries.append(
                {
                    "scene": scene,
                    "pi": variant,
                    "key": key,
                    "pretraining_steps": int(run.trajectory.n_steps),
                    "windows": windows,
                }
            )
    out = {
        "interval": "95 % percentile bootstrap over windows",
        "units": "cm of robot motion",
        "entries": entries,
    }
    if entries != old or not path.is_file():
        atomic_write_json(path, out)
    return out


def _interval(curve: dict, prefix: str, t: int) -> str:
    i = t - 1
    return (
        f"{curve[prefix + 'mean_cm'][i]:.1f} [{curve[prefix + 'low_cm'][i]:.1f}, "
        f"{curve[prefix + 'high_cm'][i]:.1f}]"
    )


def prior_table(prior: dict) -> list[str]:
    """The report's section on the PI priors' zero-shot error (cm)."""
    lines = [
        "## Prior quality: each PI's zero-shot error on each scene's dataset\n",
        "The frozen PI fed each window's velocities as the constraint feeds them "
        "(egocentric frame of the window's first frame, start at the origin) and "
        "decoded after every step; error (cm) against the true displacement, mean "
        "over non-overlapping windows [95 % bootstrap interval]. Constant start: the "
        "error of estimating no motion. 'end': the last step of a PC window "
        "(seq_len - 1 steps); 'mean': over its steps; 'step T': the PI's "
        f"pretraining length. Computed once ({ZERO_SHOT}).\n",
    ]
    if not prior["entries"]:
        return lines + ["(no PI in this study)"]
    lines += [
        "| scene | PI | windows | end | mean | constant start: end | "
        "constant start: mean | windows (T) | step T | constant start: step T |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in prior["entries"]:
        pc, pre = e["windows"]["pc"], e["windows"]["pretraining"]
        n, t = pc["steps"], pre["steps"]
        lines.append(
            f"| {e['scene']} | {e['pi']} | {pc['n_windows']} x {n} steps | "
            f"{_interval(pc, '', n)} | {_interval(pc, 'window_', n)} | "
            f"{_interval(pc, 'zero_', n)} | {_interval(pc, 'zero_window_', n)} | "
            f"{pre['n_windows']} x {t} steps | {_interval(pre, '', t)} | "
            f"{_interval(pre, 'zero_', t)} |"
        )
    return lines


def epoch_rows(run: Path) -> list[dict]:
    """The per-epoch rows of a run's ``metrics.csv`` (empty when there is none)."""
    path = run / "metrics.csv"
    if not path.is_file():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def head_state(rows: list[dict]) -> str:
    """Whether the position head learned after epoch 1: ``"stuck"`` when the
    validation ``L_geo`` of epochs 2.. stays within 1e-4 of its value (a collapsed
    softmax head)."""
    geo = [float(r["val_geo"]) for r in rows[1:] if r.get("val_geo")]
    if len(geo) < 2 or not all(math.isfinite(g) for g in geo):
        return "-"
    return "stuck" if max(geo) - min(geo) <= 1e-4 * max(abs(geo[0]), 1.0) else "learns"


def statuses(work: Path, members) -> list[dict]:
    """The training status of each model (:func:`mpjax.pc.train.run_status`)."""
    from mpjax.pc.train import run_status

    return [run_status(work / "runs" / m.name) for m in members]


def progress_line(work: Path, groups: dict, started: float, budget) -> str:
    """``models x epochs done`` over the study, and the time left of this call."""
    done = total = 0
    for members in groups.values():
        for m, status in zip(members, statuses(work, members), strict=True):
            epochs = status["epochs"] or m.cfg.epochs
            done += min(status["epochs_done"], epochs)
            total += epochs
    left = (
        ""
        if budget is None
        else f", {max(0.0, budget - (time.time() - started)):.0f} s left"
    )
    return f"pc study: models x epochs done {done:.0f}/{total}{left}"


def _finite_training(run: Path) -> bool:
    """Whether the run's last epoch has a finite training loss (True before any)."""
    rows = epoch_rows(run)
    return not rows or math.isfinite(float(rows[-1]["train_loss"]))


def _metric(key, label, higher, digits):
    from mpjax.pc.summary import Metric

    return Metric(key, label, higher, digits)


def records_report(args, specs, records: list, folder: Path, extra=()) -> Path:
    """``folder/report.md`` from the job records (:func:`records_lines`), with the
    figures of Fig. 5's scenes (:func:`records_figures`)."""
    meta = P.meta(NAME, args, P.sizes(args))
    title = "PC study: every predictive-coding model of the paper"
    lines = records_lines(args, specs, records, extra)
    lines += records_figures(specs, records, folder)
    return C.write_report(folder, C.header(title, meta) + "\n".join(lines) + "\n")


def records_figures(specs, records: list, folder: Path) -> list[str]:
    """``fig5_<scene>_neighborhood.png`` (H(k), LCMC(k) with 95 % t bands) and
    ``fig5_<scene>_metrics.png`` (bars with 95 % t error bars, and the paired
    change from plain PC) of the records' Fig. 5 models; the report's lines."""
    from mpjax.pc import study
    from mpjax.pc import summary as S

    evals = J.record_evals(records)
    seeds = sorted({m.seed for m in specs} | {r["model"]["seed"] for r in records})
    models = study.figure_models(seeds[0])["fig5_constraints"]
    lines = []
    for scene in study.scenes(models):
        rows = J.seed_rows(models, scene, seeds, evals)
        if not rows:
            continue
        base = rows[0][0] if rows[0][0].endswith("-none") else None
        colors = {
            m.name.rsplit("-s", 1)[0]: S.PC_COLORS[m.source]
            for m in models
            if m.source in S.PC_COLORS
        }
        S.curves_figure(
            folder / f"fig5_{scene}_neighborhood.png", [(scene, rows)], colors
        )
        S.bar_figure(
            folder / f"fig5_{scene}_metrics.png",
            rows,
            [
                ("H_mean", "H(k) mean"),
                ("LCMC_mean", "LCMC(k) mean"),
                ("position_error_m", "position error (m)"),
                ("next_image_error_std", "next-image error (std.)"),
            ],
            baseline=base,
            colors=colors,
        )
        lines += [
            "",
            f"![Fig. 5, {scene}: H(k) and LCMC(k)](fig5_{scene}_neighborhood.png)",
            "",
            f"![Fig. 5, {scene}: metrics and change vs PC](fig5_{scene}_metrics.png)",
        ]
    return lines


def records_lines(args, specs, records: list, extra=()) -> list[str]:
    """The report's sections from the job records: the jobs (card, date, time), the
    loss balance, each figure's results, the baselines, the all-steps scores, and the
    jobs of ``specs`` still missing."""
    from mpjax.pc import study
    from mpjax.pc import summary as S

    evals = J.record_evals(records)
    cards = sorted({r["device"] for r in records})
    lines = ["## Jobs (one record each in jobs/)\n"]
    lines += [
        f"{len(records)} jobs ran on {', '.join(cards)}; each record holds its "
        "command and date. The header's device is where this report was written.\n"
    ]
    lines += [
        "| job | card | date | train (s) | eval (s) | head |",
        "|---|---|---|---:|---:|---|",
    ]

    def seconds(value):
        return "-" if value is None else f"{value:.0f}"

    for r in records:
        t = r["timing"]
        lines.append(
            f"| {r['id']} | {r['device']} | {r['date']} | {seconds(t['train_s'])} | "
            f"{seconds(t.get('eval_s'))} | {r['head']} |"
        )
    todo = [J.job_id(args, P.sizes(args), m.name) for m in specs]
    todo = [j for j in todo if j not in {r["id"] for r in records}]
    lines += ["", f"Missing jobs ({len(todo)}): " + (", ".join(todo) or "none") + "."]
    lines += [
        "",
        "## Loss balance (last epoch, training batches)\n",
        "| model | L_img | lambda L_geo | ratio | head error (m) |",
        "|---|---|---|---|---|",
    ]
    for r in records:
        b = r["loss_balance"]
        head = b.get("val_head_error") if r["head"] != "-" else None
        lines.append(
            f"| {r['model']['name']} | {b.get('train_img_term', float('nan')):.4g} | "
            f"{b.get('train_geo_term', float('nan')):.4g} | "
            f"{b.get('geo_img_ratio', float('nan')):.3g} | "
            f"{'-' if head is None else f'{head:.3f}'} |"
        )
    lines += list(extra)
    seeds = sorted({m.seed for m in specs} | {r["model"]["seed"] for r in records})
    metrics = (
        *S.SEED_METRICS,
        _metric("next_image_error_std", "next-image error (std. units)", False, 4),
    )
    lines += [
        "",
        "Scoring: the last-step protocol (mpjax.pc.latents: the last output of every "
        "stride-1 held-out window, paired with its last frame's position), the "
        "reference predictive coder's; next-image errors in [0, 1] and in the "
        "dataset's standardised pixel units. Changes relative to the scene's plain PC "
        f"of the same seed. {S.seeds_note(len(seeds))}",
    ]
    baseline_metrics = [
        _metric(f"{name}_{key}", f"{label}: {what}", higher, 4)
        for name, label in (("pixels", "raw frames"), ("untrained", "untrained model"))
        for key, what, higher in (
            ("H_mean", "H", True),
            ("LCMC_mean", "LCMC", True),
            ("position_error_m", "probe (m)", False),
        )
    ]
    all_metrics = [
        _metric("all_H_mean", "all steps: H", True, 4),
        _metric("all_LCMC_mean", "all steps: LCMC", True, 4),
        _metric("all_step_variance_share", "step-index variance share", False, 3),
        _metric("position_baseline_m", "probe: mean position (m)", False, 4),
    ]
    for fig, models in study.figure_models(seeds[0]).items():
        for scene in study.scenes(models):
            rows = J.seed_rows(models, scene, seeds, evals)
            if not rows:
                continue
            base = rows[0][1] if rows[0][0].endswith("-none") else None
            lines += ["", f"## {fig}: {scene}\n", S.seed_table(rows, base, metrics)]
            if fig == "fig5_constraints":
                lines += [
                    "",
                    f"### {scene}: baselines on the same held-out frames\n",
                    S.seed_table(rows, None, baseline_metrics),
                    "",
                    f"### {scene}: the all-steps protocol\n",
                    S.seed_table(rows, base, all_metrics),
                ]
    lines += diagnostic_lines(records, seeds, evals, metrics, all_metrics)
    return lines


def diagnostic_lines(records, seeds, evals, metrics, all_metrics) -> list[str]:
    """Tables of the recorded models that no paper figure shows (e.g. the
    absolute-position oracle), against their scene's plain PC of the same seed."""
    from mpjax.pc import study
    from mpjax.pc import summary as S

    shown = {
        m.name for models in study.figure_models(seeds[0]).values() for m in models
    }
    fields = study.ModelSpec._fields
    others = {
        spec.name: spec
        for spec in (
            study.ModelSpec(**{k: r["model"][k] for k in fields})._replace(
                seed=seeds[0]
            )
            for r in records
        )
        if spec.name not in shown
    }
    lines = []
    for scene in sorted({m.scene for m in others.values()}):
        models = [study.model(scene, "none", seed=seeds[0])]
        models += [m for m in others.values() if m.scene == scene]
        rows = J.seed_rows(models, scene, seeds, evals)
        base = rows[0][1] if rows and rows[0][0].endswith("-none") else None
        lines += [
            "",
            f"## Diagnostics outside the paper's figures: {scene}\n",
            S.seed_table(rows, base, metrics),
            "",
            S.seed_table(rows, base, all_metrics),
        ]
    return lines


def recipes_report(args, specs, folders: list[Path]) -> Path:
    """``--report``/report.md: the records of several folders (one recipe each), one
    section per recipe, in the order given."""
    require(args.report, "--from-records with several folders needs --report OUT")
    lines = []
    for folder in folders:
        records = J.load_records(folder)
        require(records, f"--from-records: no job records in {folder / J.JOBS}")
        recipe = records[0]["recipe"]
        given = argparse.Namespace(**{**vars(args), "pixels": recipe["pixels"]})
        lines += [
            "",
            f"# Recipe {recipe['version']} ({recipe['pixels']} pixels): {folder}",
            "",
            *records_lines(given, specs, records),
        ]
    meta = P.meta(NAME, args, P.sizes(args))
    title = "PC study: the recipes side by side"
    return C.write_report(
        Path(args.report), C.header(title, meta) + "\n".join(lines) + "\n"
    )


def check_losses(path: Path, args) -> None:
    """Refuse to continue a study whose models were trained with another ``L_geo``
    reduction, KL direction or pixel units (a study recorded before the choice existed
    used ``sum`` / ``paper`` / ``unit``)."""
    if not path.is_file():
        return
    old = json.loads(path.read_text())
    for key, before in (
        ("geo_reduction", "sum"),
        ("kl_direction", "paper"),
        ("pixels", "unit"),
    ):
        was, now = old.get(key, before), getattr(args, key)
        flag = "--" + key.replace("_", "-")
        require(
            was == now,
            f"{path.parent} was trained with {flag} {was}, not {now} "
            f"(pass {flag} {was}, or another --out)",
        )


def main(argv=None) -> int:
    from mpjax.io import atomic_write_json
    from mpjax.pc import fit
    from mpjax.pc import study as study_lib
    from mpjax.pc import train as train_lib

    args = _parser().parse_args(argv)
    started = time.time()
    budget = args.time_budget
    require(budget is None or budget >= 0, f"--time-budget must be >= 0, got {budget}")
    require(args.from_study is None, "--from is for the figure scripts")
    specs = study_specs(args)  # every check before anything is written
    sz = P.sizes(args)
    folder = records_dir(args, sz)
    if args.from_records is not None and "," in args.from_records:
        folders = [Path(f) for f in args.from_records.split(",") if f.strip()]
        path = recipes_report(args, specs, folders)
        print(f"pc study: {len(folders)} record folders; report {path}")
        return 0
    if args.from_records is not None:
        folder = Path(args.from_records)
        records = J.load_records(folder)
        require(
            records, f"--from-records {folder}: no job records in {folder / J.JOBS}"
        )
        path = records_report(args, specs, records, folder)
        print(f"pc study: {len(records)} job records; report {path}")
        return 0
    if args.list:
        for m in missing(specs, args, sz, folder):
            print(J.job_id(args, sz, m.name))
        return 0
    specs = selected(specs, args, sz, folder)
    sz_real = P.sizes(args, real=True)
    variants = study_lib.pi_variants(specs)
    given = existing_pis(args, variants)
    pi_shape(given)
    deadline = None if budget is None else started + budget
    work = C.work_dir(NAME, args)
    check_losses(work / "study.json", args)
    progress = not args.no_progress
    import jax

    # the compiled programs outlive the call: a re-run loads them from disk
    jax.config.update("jax_compilation_cache_dir", str(work / "jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    log = print if progress else (lambda *a, **k: None)

    t0 = time.time()
    data = {
        s: P.ensure_dataset(s, work, sz, args.seed, progress)
        for s in study_lib.scenes(specs)
    }
    pis = {
        v: P.ensure_pi(v, work, sz, args.smoke, progress, given.get(v))
        for v in variants
    }
    inputs_s = time.time() - t0
    shape = pi_shape(pis)
    atomic_write_json(
        work / "study.json",
        {
            "models": [m._asdict() | {"name": m.name} for m in specs],
            "smoke": args.smoke,
            "seed": args.seed,
            "geo_reduction": args.geo_reduction,
            "kl_direction": args.kl_direction,
            "pixels": args.pixels,
        },
    )
    groups = member_configs(specs, data, pis, shape, sz, sz_real, args)
    scene_of = {m.name: m.scene for m in specs}
    spec_of = {m.name: m for m in specs}
    prior = prior_quality(work, data, pis, groups, scene_of, args, log)
    hashes = {
        "dataset": {s: J.dataset_hash(p) for s, p in data.items()},
        "pi": {v: J.sha256(Path(p) / "checkpoint.npz") for v, p in pis.items()},
    }

    def inputs(m):
        variant = m.cfg.constraint.kind.split("-")[0]
        scene = scene_of[m.name]
        return {
            "dataset": {scene: hashes["dataset"][scene]},
            "pi": {variant: hashes["pi"][variant]} if variant in hashes["pi"] else {},
        }

    evaluated = {}
    worked = False  # the call's first model runs whatever the budget
    for members in groups.values():
        for m in members:
            run = work / "runs" / m.name
            if worked and deadline is not None and time.time() >= deadline:
                break
            if not train_lib.is_finished(run):
                log(f"pc study: {m.name}")
                train_lib.train(
                    m.cfg, data[scene_of[m.name]], run, progress=progress,
                    deadline=deadline,
                )  # fmt: skip
                worked = True
            if args.train_only or not train_lib.is_finished(run):
                continue
            if not _finite_training(run):
                continue
            if deadline is not None and time.time() >= deadline and worked:
                break
            job = folder / J.JOBS / f"{J.job_id(args, sz, m.name)}.json"
            summary_path = run / "eval.json"
            if (
                job.is_file()
                and summary_path.is_file()
                and job.stat().st_mtime >= summary_path.stat().st_mtime
            ):
                continue  # recorded, and not evaluated since
            t_eval = time.time()
            ecfg = fit.eval_config(
                m.cfg, args.smoke, scene_of[m.name] == "eden", cpu=sz.scale == "cpu"
            )
            reused = fit.current_evaluation(run, ecfg) is not None
            (summary,) = fit.evaluate_all(
                [run], [data[scene_of[m.name]]], [ecfg], progress=progress
            )
            evaluated[m.name] = summary
            # an evaluation of an earlier call was not timed in this one
            eval_s = None if reused else time.time() - t_eval
            seconds = {"eval_s": eval_s, "inputs_s": inputs_s}
            record = job_record(
                args, sz, spec_of[m.name], summary, run, inputs(m), seconds
            )
            J.write_record(folder, record)
            worked = True
        print(progress_line(work, groups, started, budget))
    diverged = [
        m.name
        for ms in groups.values()
        for m in ms
        if not _finite_training(work / "runs" / m.name)
    ]
    if evaluated:
        write_figure_dirs(work, specs, evaluated, data, pis, args.seed)
    extra = ["", *prior_table(prior)]
    if diverged:
        extra += ["", "## Diverged (non-finite training loss; not evaluated)\n"]
        extra += [f"- {name}" for name in diverged]
    records = J.load_records(folder)
    path = records_report(args, study_specs(args), records, folder, extra)
    print(progress_line(work, groups, started, budget))
    left = missing(study_specs(args), args, sz, folder)
    state = "done" if not left else f"{len(left)} jobs left"
    print(f"pc study ({state}): {len(records)} job records; report {path}")
    return 0


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
