"""The paper's PC study: every predictive-coding model of Figs. 2, 5, 6, S3-S4 and Supp.
Tables S1-S2, from shared data, many models per compiled program.

The union of the figures' models (scene x constraint source x geo loss x lambda x seed,
deduplicated: 15 models per seed) lives in one work directory. Each scene's dataset is
generated once (``data_<scene>/``); the brain and rate PIs are pretrained once
(``pi_brain/``, ``pi_rate/``) or taken from ``--pi-dir`` / ``--pi-brain`` /
``--pi-rate``. The models of one scene and input stream form a group; over several GPUs
a group trains as one program sharded over them (:mod:`mpjax.pc.group`: sources,
formulations, lambdas and seeds as data), on one device or a CPU its models train one
after another (``--program auto``; benchmarks/RESULTS.md: on one H200 a group of 8 runs
at 0.82x one model), to ``--time-budget`` seconds; every chunk is checkpointed
atomically and a re-run of the same command resumes exactly (the compiled programs come
back from JAX's compilation cache in ``WORK/jax_cache/``). Finished models are ordinary
PC run directories (``runs/NAME/``), evaluated (``eval.json``) once every group is done;
the report lists models x epochs done, the loss balance (``L_img``, ``lambda L_geo`` and
their ratio, last epoch), the quality of each PI prior (its zero-shot error on each
scene's dataset, ``WORK/zero_shot.json``) and each figure's results table.
``WORK/<figure>/`` then holds each figure script's layout as links into the study, every
seed in ``seed_<s>/``, so that ``python experiments/fig5_constraints.py --from WORK``
(with the study's size flags, and ``--seeds N`` for N of its seeds) writes its report
training nothing. With several seeds every results table gives means over seeds with
95 % t intervals, changes versus plain PC as mean per-seed paired differences.

    python experiments/pc_study.py                      # full (GPU)
    python experiments/pc_study.py --time-budget 540    # one ten-minute job; re-run
    python experiments/pc_study.py --smoke              # the whole union, tiny, CPU
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402
from experiments import _pc as P  # noqa: E402
from mpjax.errors import require  # noqa: E402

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
    p.add_argument("--chunk-steps", type=int, default=50, help="steps per call (50)")
    p.add_argument("--devices", type=int, default=None, help="devices to shard over")
    p.add_argument(
        "--program",
        default="auto",
        choices=("auto", "group", "sequential"),
        help="group: each group's models as one compiled program; sequential: one "
        "model after another, one step per call (auto: sequential on one device, "
        "where it is the faster, and on CPU, where XLA runs convolutions inside "
        "compiled loops many times slower; group over several GPUs)",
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
        return study.paper_union(seeds)
    entries = [t for t in args.models.split(",") if t.strip()]
    require(entries, "--models lists no model")
    return study.dedupe(study.parse_model(t, s) for s in seeds for t in entries)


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
    from mpjax.pc.group_train import Member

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
                model=model,
                geo_reduction=args.geo_reduction,
                kl_direction=args.kl_direction,
            )
            members.append(Member(m.name, cfg))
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


def seed_rows(models, scene: str, seeds, evals: dict) -> list[tuple[str, dict]]:
    """``[(model name without its seed, {seed: eval summary})]`` of ``models`` (one
    seed's :class:`mpjax.pc.study.ModelSpec`) in ``scene``, over ``seeds``; models
    without any evaluated seed are left out."""
    rows = []
    for m in models:
        if m.scene != scene:
            continue
        per_seed = {
            s: evals[m._replace(seed=s).name]
            for s in seeds
            if m._replace(seed=s).name in evals
        }
        if per_seed:
            rows.append((m.name.rsplit("-s", 1)[0], per_seed))
    return rows


ZERO_SHOT = "zero_shot.json"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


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
                "run_config_sha256": _sha256(Path(run_dir) / "config.json"),
                "checkpoint_sha256": _sha256(Path(run_dir) / "checkpoint.npz"),
                "data": str(data_dir),
                "data_meta_sha256": _sha256(Path(data_dir) / "meta.json"),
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


def statuses(work: Path, key: str, members, sequential: bool) -> list[dict]:
    """The training status of each model of group ``key``
    (:func:`mpjax.pc.group_train.group_status` / :func:`mpjax.pc.train.run_status`)."""
    from mpjax.pc.group_train import group_status
    from mpjax.pc.train import run_status

    if sequential:
        return [run_status(work / "runs" / m.name) for m in members]
    return [group_status(work / "groups" / key)] * len(members)


def progress_line(
    work: Path, groups: dict, started: float, budget, sequential: bool
) -> str:
    """``models x epochs done`` over the study, and the time left of this call."""
    done = total = 0
    for key, members in groups.items():
        for m, status in zip(
            members, statuses(work, key, members, sequential), strict=True
        ):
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


def report(
    args, specs, groups, work, evals, sz, prior: dict, sequential, diverged=()
) -> Path:
    """The study's report: status, loss balance and each figure's results."""
    from mpjax.pc import study
    from mpjax.pc import summary as S

    how = (
        "models trained one after another, one step per call"
        if sequential
        else "one compiled program each"
    )
    lines = [f"## Groups ({how})\n"]
    lines += ["| group | models | steps done | finished |", "|---|---|---|---|"]
    for key, members in groups.items():
        sts = statuses(work, key, members, sequential)
        if not sequential:
            sts = sts[:1]
        step = sum(st["step"] for st in sts)
        totals = [st["total_steps"] for st in sts]
        total = "?" if None in totals else sum(totals)
        done = all(st["done"] for st in sts)
        lines.append(
            f"| {key} | {len(members)} | {step}/{total} | {'yes' if done else 'no'} |"
        )
    lines += [
        "",
        "## Loss balance (last epoch, training batches)\n",
        "L_img: the batch mean of the summed per-frame MSE; lambda L_geo: the weighted "
        f"constraint (place term reduced by {args.geo_reduction} over the cells; "
        f"KL direction {args.kl_direction}).\n",
        "Position head: the validation error (m) of the displacement decoded from "
        "the head's place code, and whether the validation L_geo still moved after "
        "epoch 1 ('stuck': constant, a collapsed head whose constraint does "
        "nothing).\n",
        "| model | L_img | lambda L_geo | ratio | head error (m) | head |",
        "|---|---|---|---|---|---|",
    ]
    for m in specs:
        rows = epoch_rows(work / "runs" / m.name)
        if not rows:
            lines.append(f"| {m.name} | - | - | - | - | - |")
            continue
        row = rows[-1]
        img, geo = float(row["train_img_term"]), float(row["train_geo_term"])
        head = "-" if m.source in ("none", "velocity") else head_state(rows)
        error = "-" if head == "-" else f"{float(row['val_head_error']):.3f}"
        lines.append(
            f"| {m.name} | {img:.4g} | {geo:.4g} | {float(row['geo_img_ratio']):.3g} "
            f"| {error} | {head} |"
        )
    if diverged:
        lines += [
            "",
            "## Diverged (non-finite training loss; not evaluated)\n",
            *(f"- {name}" for name in diverged),
        ]
    lines += ["", *prior_table(prior)]
    if evals:
        seeds = sorted({m.seed for m in specs})
        lines += [
            "",
            "Figure tables: changes relative to the scene's first model (plain PC) of "
            f"the same seed. {S.seeds_note(len(seeds))}",
        ]
        for fig, models in study.figure_models(seeds[0]).items():
            for scene in study.scenes(models):
                rows = seed_rows(models, scene, seeds, evals)
                if rows:
                    table = S.seed_table(rows, rows[0][1])
                    lines += ["", f"## {fig}: {scene}\n", table]
    else:
        lines += ["", "Evaluation: not yet (training unfinished or --train-only)."]
    meta = P.meta(NAME, args, sz)
    title = "PC study: every predictive-coding model of the paper"
    return C.write_report(
        C.report_dir(NAME, args), C.header(title, meta) + "\n".join(lines) + "\n"
    )


def check_losses(path: Path, args) -> None:
    """Refuse to continue a study whose models were trained with another ``L_geo``
    reduction or KL direction (a study recorded before the choice existed used
    ``sum`` / ``paper``)."""
    if not path.is_file():
        return
    old = json.loads(path.read_text())
    for key, before in (("geo_reduction", "sum"), ("kl_direction", "paper")):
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
    from mpjax.pc.group_train import group_status, train_group

    args = _parser().parse_args(argv)
    started = time.time()
    budget = args.time_budget
    require(budget is None or budget >= 0, f"--time-budget must be >= 0, got {budget}")
    require(
        args.chunk_steps >= 1, f"--chunk-steps must be >= 1, got {args.chunk_steps}"
    )
    require(args.from_study is None, "--from is for the figure scripts")
    specs = study_specs(args)  # every check before anything is written
    sz, sz_real = P.sizes(args), P.sizes(args, real=True)
    variants = study_lib.pi_variants(specs)
    given = existing_pis(args, variants)
    pi_shape(given)
    deadline = None if budget is None else started + budget
    work = C.work_dir(NAME, args)
    check_losses(work / "study.json", args)
    progress = not args.no_progress
    import jax

    # the compiled group programs outlive the call: a re-run loads them from disk
    jax.config.update("jax_compilation_cache_dir", str(work / "jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    log = print if progress else (lambda *a, **k: None)

    data = {
        s: P.ensure_dataset(s, work, sz, args.seed, progress)
        for s in study_lib.scenes(specs)
    }
    pis = {
        v: P.ensure_pi(v, work, sz, args.smoke, progress, given.get(v))
        for v in variants
    }
    shape = pi_shape(pis)
    atomic_write_json(
        work / "study.json",
        {
            "models": [m._asdict() | {"name": m.name} for m in specs],
            "smoke": args.smoke,
            "seed": args.seed,
            "geo_reduction": args.geo_reduction,
            "kl_direction": args.kl_direction,
        },
    )
    groups = member_configs(specs, data, pis, shape, sz, sz_real, args)
    scene_of = {m.name: m.scene for m in specs}
    prior = prior_quality(work, data, pis, groups, scene_of, args, log)
    devices = args.devices or len(jax.devices())
    sequential = args.program == "sequential" or (
        args.program == "auto" and (jax.default_backend() == "cpu" or devices == 1)
    )
    trained = False  # the call's first chunk runs whatever the budget
    for key, members in groups.items():
        if trained and deadline is not None and time.time() >= deadline:
            break
        scene = scene_of[members[0].name]
        if sequential:
            for m in members:
                run = work / "runs" / m.name
                if train_lib.is_finished(run):
                    continue
                if trained and deadline is not None and time.time() >= deadline:
                    break
                log(f"pc study: {m.name}")
                train_lib.train(
                    m.cfg, data[scene], run, progress=progress, deadline=deadline
                )
                trained = True
            print(progress_line(work, groups, started, budget, sequential))
            continue
        before = group_status(work / "groups" / key)
        summary = train_group(
            members,
            data[scene],
            work / "groups" / key,
            work / "runs",
            deadline=deadline,
            chunk_steps=args.chunk_steps,
            n_devices=args.devices,
            log=log,
        )
        trained = trained or summary["step"] > before["step"]
        print(progress_line(work, groups, started, budget, sequential))
    finished = all(
        st["done"]
        for k, ms in groups.items()
        for st in statuses(work, k, ms, sequential)
    )
    evals = {}
    diverged = [
        m.name
        for ms in groups.values()
        for m in ms
        if not _finite_training(work / "runs" / m.name)
    ]
    if finished and not args.train_only:
        for members in groups.values():  # a group's runs share a dataset and shape
            if deadline is not None and time.time() >= deadline:
                break
            members = [m for m in members if m.name not in diverged]
            if not members:
                continue
            ecfgs = [
                fit.eval_config(
                    m.cfg, args.smoke, scene_of[m.name] == "eden", cpu=sz.scale == "cpu"
                )
                for m in members
            ]
            reported = fit.evaluate_all(
                [work / "runs" / m.name for m in members],
                [data[scene_of[m.name]] for m in members],
                ecfgs,
                progress=progress,
            )
            evals.update({m.name: r for m, r in zip(members, reported, strict=True)})
    if evals:
        write_figure_dirs(work, specs, evals, data, pis, args.seed)
    path = report(args, specs, groups, work, evals, sz, prior, sequential, diverged)
    print(progress_line(work, groups, started, budget, sequential))
    done = finished and len(evals) + len(diverged) == len(specs)
    state = "done" if done else "resumable"
    print(
        f"pc study ({state}): {len(specs)} models, {len(groups)} groups; report {path}"
    )
    return 0


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
