"""PC study jobs: one model run with a stable id, and the small record it leaves.

A job is fully named by its recipe, its size and its model (scene, source, loss,
lambda, seed): ``<recipe>-<size>-<model>``, e.g.
``std1-r64f1000px64e20pi100k-aliased-oracle-kl-0.2-s0``. It rebuilds its inputs from
their seeds when they are missing (dataset, PIs), trains, evaluates, and writes one
record, ``<report dir>/jobs/<id>.json``: the reported metrics, the loss balance and
head state of the last epoch, the hashes of its dataset and PI, its timing, card,
command and date. Records are what a study keeps and commits; a report aggregates
whatever records exist (:func:`load_records`), names the missing jobs and refuses to
mix recipes or sizes.

Priority (:func:`priority`): Fig. 5's aliased row first (none, oracle, brain PI, rate
PI, velocity), seed by seed; then Fig. 2's other scenes; then Supp. Tables 1-2; then
EDEN.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from mpjax.errors import require
from mpjax.io import atomic_write_json

#: the PC recipe's version: 1 standardised pixels (linear output, the reference's),
#: 0 the earlier [0, 1] pixels with a sigmoid output
RECIPE_VERSIONS = {"standardised": "std1", "unit": "unit0"}
FIG5_ORDER = ("none", "oracle", "brain-pi", "rate-pi", "velocity")
JOBS = "jobs"


def size_tag(sz) -> str:
    """A size's part of a job id (robots, frames, pixels, epochs, PI steps)."""
    steps = f"{sz.pi_steps // 1000}k" if sz.pi_steps % 1000 == 0 else str(sz.pi_steps)
    tag = f"r{sz.robots}f{sz.frames}px{sz.resolution}e{sz.epochs}pi{steps}"
    if sz.max_steps:
        tag += f"m{sz.max_steps}"
    return tag if sz.scale == "paper" else f"{sz.scale}-{tag}"


def recipe_tag(args) -> str:
    """The recipe's part of a job id (pixel units, and the KL direction or the place
    term's reduction where they differ from the default)."""
    tag = RECIPE_VERSIONS[args.pixels]
    if args.kl_direction != "forward":
        tag += f"-kl{args.kl_direction}"
    if args.geo_reduction != "sum":
        tag += f"-geo{args.geo_reduction}"
    return tag


def job_id(args, sz, model_name: str) -> str:
    return f"{recipe_tag(args)}-{size_tag(sz)}-{model_name}"


def priority(spec) -> tuple:
    """Sort key of a model (:class:`mpjax.pc.study.ModelSpec`) in the study's order."""
    if (
        spec.scene == "aliased"
        and spec.source in FIG5_ORDER
        and (spec.lambda_geo in (None, 0.2) and spec.geo_loss in (None, "kl"))
    ):
        return (0, spec.seed, FIG5_ORDER.index(spec.source), spec.name)
    if spec.scene == "eden":
        return (3, spec.seed, spec.name)
    if spec.scene != "aliased":
        return (1, spec.seed, spec.name)
    return (2, spec.seed, spec.name)


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def dataset_hash(path: Path) -> str:
    """SHA-256 over a dataset's ``meta.json`` without its ``stats`` (the generator's
    timings, which differ between machines) and every shard file, in name order."""
    path = Path(path)
    meta = json.loads((path / "meta.json").read_text())
    meta.pop("stats", None)
    digest = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    for f in sorted(p for p in path.rglob("*.npy")):
        digest.update(f.relative_to(path).as_posix().encode())
        digest.update(sha256(f).encode())
    return digest.hexdigest()


def versions() -> dict[str, str]:
    """The versions that decide a job's inputs and numbers: Python, JAX, jaxlib, NumPy
    and MuJoCo (a dataset's frames and trajectories depend on the MuJoCo build)."""
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("jax", "jaxlib", "numpy", "mujoco"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def write_record(folder: Path, record: dict) -> Path:
    """``folder/jobs/<id>.json``, written atomically."""
    return atomic_write_json(Path(folder) / JOBS / f"{record['id']}.json", record)


def load_records(folder: Path) -> list[dict]:
    """The job records of ``folder/jobs/``, checked to share one recipe and size
    (:class:`~mpjax.errors.UserError` naming the two that differ) and, where two
    name the same dataset or PI, one hash for it."""
    paths = sorted((Path(folder) / JOBS).glob("*.json"))
    records = [json.loads(p.read_text()) for p in paths]
    for rec in records[1:]:
        for key in ("recipe", "size"):
            require(
                rec[key] == records[0][key],
                f"job records of two {key}s in {folder}: {records[0]['id']} and "
                f"{rec['id']}",
            )
    for kind in ("dataset", "pi"):
        seen: dict = {}
        for rec in records:
            for name, digest in (rec.get("inputs", {}).get(kind) or {}).items():
                if digest is None:
                    continue
                first = seen.setdefault(name, (digest, rec["id"], rec.get("versions")))
                require(
                    first[0] == digest,
                    f"{kind} {name} has two hashes: {first[1]} and {rec['id']} "
                    f"(versions {first[2] or 'not recorded'} and "
                    f"{rec.get('versions') or 'not recorded'})",
                )
    return records


def flat(summary: dict) -> dict:
    """An eval summary with its nested scores as top-level keys for the tables:
    ``all_<key>`` (all-steps protocol), ``pixels_<key>`` / ``untrained_<key>``
    (baselines)."""
    out = dict(summary)
    for key, value in (summary.get("all_steps") or {}).items():
        out[f"all_{key}"] = value
    for name, scores in (summary.get("baselines") or {}).items():
        for key, value in scores.items():
            out[f"{name}_{key}"] = value
    return out


def record_evals(records: list[dict]) -> dict[str, dict]:
    """``{model name: flat eval summary}`` (:func:`flat`) of job records."""
    return {r["model"]["name"]: flat(r["metrics"]) for r in records}


def provenance_line(records: list[dict]) -> str:
    """One line naming how many records a report aggregates, their cards and dates."""
    devices = sorted({str(r.get("device")) for r in records})
    dates = sorted(str(r.get("date")) for r in records)
    return (
        f"From {len(records)} job records (cards: {', '.join(devices)}; dates "
        f"{dates[0]} to {dates[-1]}); each record names its command."
    )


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
