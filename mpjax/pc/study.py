"""A PC study's specification: which models (scene x constraint source x geo loss x
lambda x seed), deduplicated, validated and grouped by scene and input stream.

:func:`paper_union` is the union of the PC configurations of the paper's Figs. 2, 5, 6,
S3-S4 and Supp. Tables S1-S2 (the highly aliased scene's plain model and its brain-PI
KL 0.2 model serve all four figures once). Models without a geometric constraint
(``none``, ``velocity``) carry no loss or lambda, so they deduplicate across figures.
:func:`groups` splits a study into the models of one dataset and architecture: one per
scene and input stream (the ``velocity`` models feed S an extra input, a different
architecture). :class:`Member` is one model with its training config.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from mpjax.errors import require
from mpjax.pc import constraint as constraint_lib
from mpjax.pc import losses

SCENES = ("aliased", "dynamic_indoor", "forest_cave_river", "eden")
#: the real-world recipe (Adam, 50 epochs) trains on EDEN
REAL_SCENES = ("eden",)
LAMBDA_MAX = 10.0


class Member(NamedTuple):
    """One model of a study: its run name and :class:`~mpjax.pc.config.TrainConfig`."""

    name: str
    cfg: Any


class ModelSpec(NamedTuple):
    """One PC model of a study (``geo_loss``, ``lambda_geo``: None without L_geo)."""

    scene: str
    source: str
    geo_loss: str | None = None
    lambda_geo: float | None = None
    seed: int = 0

    @property
    def uses_geo(self) -> bool:
        return self.source in constraint_lib.GEO_CONSTRAINTS

    @property
    def recipe(self) -> str:
        return "real" if self.scene in REAL_SCENES else "simulation"

    @property
    def name(self) -> str:
        """Run directory name, e.g. ``aliased-brain-pi-kl-0.2-s0``."""
        geo = f"-{self.geo_loss}-{self.lambda_geo:g}" if self.uses_geo else ""
        return f"{self.scene}-{self.source}{geo}-s{self.seed}"


def model(scene: str, source: str, geo_loss="kl", lambda_geo=0.2, seed=0) -> ModelSpec:
    """A validated :class:`ModelSpec`; loss and lambda dropped without ``L_geo``."""
    require(
        scene in SCENES, f"unknown scene {scene!r} (choose from {', '.join(SCENES)})"
    )
    require(
        source in constraint_lib.CONSTRAINTS,
        f"unknown source {source!r} (choose from "
        f"{', '.join(constraint_lib.CONSTRAINTS)})",
    )
    if source not in constraint_lib.GEO_CONSTRAINTS:
        return ModelSpec(scene, source, None, None, int(seed))
    require(
        geo_loss in losses.GEO_LOSSES,
        f"unknown geo loss {geo_loss!r} (choose from {', '.join(losses.GEO_LOSSES)})",
    )
    require(
        source not in constraint_lib.ORACLES or geo_loss != "mse-grid",
        "geo loss mse-grid needs a PI latent; the oracle source has none",
    )
    lam = float(lambda_geo)
    require(
        0.0 < lam <= LAMBDA_MAX, f"lambda must be in (0, {LAMBDA_MAX:g}], got {lam:g}"
    )
    return ModelSpec(scene, source, geo_loss, lam, int(seed))


def parse_model(text: str, seed: int = 0) -> ModelSpec:
    """``scene/source[/loss/lambda]`` (e.g. ``aliased/brain-pi/kl/0.2``)."""
    parts = text.strip().split("/")
    require(len(parts) in (2, 4), f"model {text!r} is not scene/source[/loss/lambda]")
    if len(parts) == 2:
        return model(parts[0], parts[1], seed=seed)
    try:
        lam = float(parts[3])
    except ValueError:
        lam = float("nan")
    require(lam == lam, f"lambda {parts[3]!r} of model {text!r} is not a number")
    return model(parts[0], parts[1], parts[2], lam, seed)


def dedupe(specs) -> list[ModelSpec]:
    """``specs`` without repeats, in first-seen order."""
    seen, out = set(), []
    for s in specs:
        if s not in seen:
            seen.add(s)
            out.append(s)
    return out


def figure_models(seed: int = 0) -> dict[str, list[ModelSpec]]:
    """Each PC figure's models: Fig. 2 (3 scenes, plain vs brain PI), Fig. 5 (sources
    in the aliased scene), Tables S1-S2 / Figs. S3-S4 (formulations at lambda 0.2,
    KL lambdas 0.1-0.3), Fig. 6 (EDEN, plain vs brain PI)."""
    fig2 = [
        m
        for scene in ("aliased", "dynamic_indoor", "forest_cave_river")
        for m in (model(scene, "none", seed=seed), model(scene, "brain-pi", seed=seed))
    ]
    fig5 = [
        model("aliased", s, seed=seed)
        for s in ("none", "velocity", "rate-pi", "brain-pi", "oracle")
    ]
    tables = [model("aliased", "none", seed=seed)]
    tables += [
        model("aliased", "brain-pi", g, 0.2, seed) for g in ("mse", "mse-grid", "kl")
    ]
    tables += [model("aliased", "brain-pi", "kl", lam, seed) for lam in (0.1, 0.3)]
    fig6 = [model("eden", "none", seed=seed), model("eden", "brain-pi", seed=seed)]
    return {
        "fig2_pc_maps": fig2,
        "fig5_constraints": fig5,
        "tableS1_S2_losses_lambda": tables,
        "fig6_eden": fig6,
    }


def paper_union(seeds=(0,)) -> list[ModelSpec]:
    """The deduplicated union of :func:`figure_models` for every seed."""
    return dedupe(m for s in seeds for ms in figure_models(s).values() for m in ms)


def pi_variants(specs) -> tuple[str, ...]:
    """The frozen PIs a study needs (``"brain"``, ``"rate"``)."""
    kinds = {s.source for s in specs}
    return tuple(v for v in ("brain", "rate") if f"{v}-pi" in kinds)


def scenes(specs) -> tuple[str, ...]:
    """The scenes of a study, in first-seen order."""
    return tuple(dict.fromkeys(s.scene for s in specs))


def group_key(spec: ModelSpec) -> str:
    """The program a model trains in: its scene, plus ``-velocity`` for the velocity
    input's architecture."""
    return spec.scene + ("-velocity" if spec.source == "velocity" else "")


def groups(specs) -> dict[str, list[ModelSpec]]:
    """``{group key: models}``, the largest group first."""
    out: dict[str, list[ModelSpec]] = {}
    for s in specs:
        out.setdefault(group_key(s), []).append(s)
    return dict(sorted(out.items(), key=lambda kv: -len(kv[1])))
