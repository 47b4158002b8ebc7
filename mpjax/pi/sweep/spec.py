"""Sweep specifications: which PI trainings make up one sweep (no JAX in this module).

A sweep is a list of *configurations*; each configuration is a dict of **axis values**
(the things a sweep may vary, see :data:`AXES`) on top of :class:`SweepSettings`, which
are shared by every configuration (step counts, batch size, chunking, evaluation,
trajectory and place-cell settings) because they change the compiled program.

A spec comes from a TOML file and/or the command line::

    [settings]                 # shared by all configurations (SweepSettings fields)
    steps = 500000
    chunk_steps = 1000
    eval_steps = [10000, 50000, 100000, 500000]

    [base]                     # default axis values for every configuration
    n_hidden = 256
    n_place = 3600

    [axes]                     # cartesian product ...
    variant = ["rate", "spike", "brain"]
    seed = [0, 1, 2]

    [[configs]]                # ... crossed with an explicit list (default: one entry)
    n_hidden = 128

The configurations are ``[base | entry | point for entry in configs for point in
product(axes)]`` (later wins). On the command line ``--axis variant=rate,brain`` adds or
replaces an axis and ``--set steps=1000`` (a setting) or ``--set alpha=0.9`` (a base
value) overrides one value.

Every value is validated here, before JAX sees it; a bad value is a
:class:`~mpjax.errors.UserError` naming it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

from mpjax.config import from_dict, read_toml, to_dict
from mpjax.errors import UserError, require
from mpjax.motion.place_cells import check_cell_count
from mpjax.pi.choices import VARIANTS

# Axis name -> python type (variant names: mpjax.pi.choices.VARIANTS).
AXES: dict[str, type] = {
    "variant": str,
    "seed": int,
    "alpha": float,
    "tau_s": float,
    "threshold_init": float,
    "surrogate_slope": float,
    "learning_rate": float,
    "weight_decay": float,
    "n_hidden": int,
    "n_place": int,
}
# Other spellings accepted in specs and on the command line.
ALIASES = {
    "lambda_pi": "weight_decay",
    "lr": "learning_rate",
    "hidden": "n_hidden",
    "place_cells": "n_place",
    "slope": "surrogate_slope",
}
# Axes whose value changes array shapes: handled by masked padding to the largest size.
SHAPE_AXES = ("n_hidden", "n_place")
# Axes that are hyperparameter arrays (None = the variant's paper default).
HPARAM_AXES = (
    "alpha",
    "tau_s",
    "threshold_init",
    "surrogate_slope",
    "learning_rate",
    "weight_decay",
)
DEFAULT_BASE = {"variant": "brain", "seed": 0, "n_hidden": 256, "n_place": 3600}


@dataclasses.dataclass(frozen=True)
class SweepSettings:
    """Settings shared by every configuration of a sweep (static: shape the program).

    Attributes:
        steps: training steps per configuration (Adam steps of ``batch_size``
            trajectories).
        batch_size: trajectories per step (paper: 200).
        chunk_steps: steps per compiled chunk; host logging/checkpoints happen between
            chunks.
            ``steps`` and every ``eval_steps`` entry must be multiples of it.
        eval_steps: steps after which every configuration is evaluated (test error,
            ratemaps, gridness); ``steps`` itself is always evaluated.
        eval_trajectories: held-out trajectories per evaluation (same for all configs).
        eval_seed: seed of the held-out trajectories.
        ratemap_bins: ratemap resolution (bins per side) for gridness.
        ratemap_samples_per_bin: mean positions each ratemap bin averages: the
            evaluation bins chunks of ``batch_size`` fresh trajectories until there
            are this many per bin (500: the reference analysis's, Sorscher et al.
            2019); 0 bins the ``eval_trajectories`` themselves (about 10 a bin for
            500 trajectories of 20 steps over 32 x 32 bins).
        checkpoint_every: write the sweep checkpoint every this many chunks (and at
            the end).
        trajectory: overrides of ``mpjax.motion.TrajectoryConfig`` fields.
        model: overrides of other ``mpjax.pi.model.PIConfig`` fields (place-field
            widths, surrogate shape, init scales, ``decoder_dtype``, ``unroll``; not the
            sizes: those are the ``n_hidden``/``n_place`` axes).
    """

    steps: int = 500_000
    batch_size: int = 200
    chunk_steps: int = 1000
    eval_steps: tuple[int, ...] = ()
    eval_trajectories: int = 500
    eval_seed: int = 12345
    ratemap_bins: int = 32
    ratemap_samples_per_bin: int = 500  # metrics.ratemap.REFERENCE_SAMPLES_PER_BIN
    checkpoint_every: int = 10
    trajectory: dict = dataclasses.field(default_factory=dict)
    model: dict = dataclasses.field(default_factory=dict)

    def all_eval_steps(self) -> tuple[int, ...]:
        """Sorted evaluation steps, always including ``steps``."""
        return tuple(
            sorted({*(s for s in self.eval_steps if s <= self.steps), self.steps})
        )


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A resolved sweep: shared settings and the list of configurations (axis dicts)."""

    settings: SweepSettings
    configs: tuple[dict, ...]

    def names(self) -> list[str]:
        """One run-directory name per configuration: index plus the values that vary."""
        varying = [k for k in AXES if len({repr(c.get(k)) for c in self.configs}) > 1]
        names = []
        for i, c in enumerate(self.configs):
            parts = [f"{i:03d}"] + [
                f"{k}={_fmt(c[k])}" for k in varying if c.get(k) is not None
            ]
            names.append("_".join(parts))
        return names

    def to_dict(self) -> dict:
        """JSON-ready record of the spec (used to check ``--resume`` compatibility)."""
        return {
            "settings": to_dict(self.settings),
            "configs": [dict(c) for c in self.configs],
        }


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def canonical_axis(name: str) -> str:
    """Axis name after aliases; unknown names are a :class:`UserError`."""
    key = name.strip().replace("-", "_")
    key = ALIASES.get(key, key)
    if key not in AXES:
        known = ", ".join(list(AXES) + sorted(ALIASES))
        raise UserError(f"unknown sweep axis '{name}' (known: {known})")
    return key


def _coerce_axis_value(axis: str, value: Any) -> Any:
    kind = AXES[axis]
    if value is None:
        if axis in HPARAM_AXES:
            return None
        raise UserError(f"sweep axis '{axis}' needs a value")
    if isinstance(value, bool):
        raise UserError(f"sweep axis '{axis}' must be {kind.__name__}, got {value!r}")
    if isinstance(value, str) and axis in HPARAM_AXES and value.lower() in ("", "none"):
        return None
    try:
        if kind is int:
            as_float = float(value)
            if not as_float.is_integer():
                raise ValueError
            return int(as_float)
        if kind is float:
            out = float(value)
            if not math.isfinite(out):
                raise ValueError
            return out
        out = str(value).strip()
        if not out:
            raise ValueError
        return out
    except (TypeError, ValueError):
        raise UserError(
            f"sweep axis '{axis}' must be a finite {kind.__name__}, got {value!r}"
        ) from None


def validate_config(config: dict, where: str = "") -> dict:
    """Coerce and range-check one configuration's axis values (a new dict)."""
    out = {}
    for name, value in config.items():
        axis = canonical_axis(name)
        out[axis] = _coerce_axis_value(axis, value)
    tag = f" in {where}" if where else ""
    if "variant" in out:
        require(
            out["variant"] in VARIANTS,
            f"unknown variant '{out['variant']}'{tag} (known: {', '.join(VARIANTS)})",
        )
    if "seed" in out:
        require(out["seed"] >= 0, f"seed must be >= 0, got {out['seed']}{tag}")
    if "n_hidden" in out:
        require(
            out["n_hidden"] >= 1, f"n_hidden must be >= 1, got {out['n_hidden']}{tag}"
        )
    if "n_place" in out:  # the lattice's square: checked with the layout, build_spec
        check_cell_count(out["n_place"], "random", tag)
    for axis, low, high in (("alpha", 0.0, 1.0), ("tau_s", 0.0, 1.0)):
        v = out.get(axis)
        if v is not None:
            require(low <= v < high, f"{axis} must be in [{low}, {high}), got {v}{tag}")
    for axis in ("surrogate_slope", "learning_rate"):
        v = out.get(axis)
        if v is not None:
            require(v > 0, f"{axis} must be > 0, got {v}{tag}")
    v = out.get("weight_decay")
    if v is not None:
        require(v >= 0, f"weight_decay (lambda_PI) must be >= 0, got {v}{tag}")
    return out


def _axis_values(name: str, values: Any) -> tuple[str, list]:
    axis = canonical_axis(name)
    if isinstance(values, str):
        values = [v for v in values.split(",") if v.strip()]
    if not isinstance(values, (list, tuple)):
        values = [values]
    require(len(values) > 0, f"sweep axis '{name}' has no values")
    coerced = [_coerce_axis_value(axis, v) for v in values]
    require(
        len({repr(v) for v in coerced}) == len(coerced),
        f"sweep axis '{name}' repeats a value: {values}",
    )
    return axis, coerced


def parse_axis_arg(text: str) -> tuple[str, list]:
    """``"variant=rate,brain"`` -> ``("variant", ["rate", "brain"])``."""
    require("=" in text, f"--axis expects NAME=V1,V2,..., got {text!r}")
    name, values = text.split("=", 1)
    return _axis_values(name, values)


def parse_set_arg(text: str) -> tuple[str, str]:
    """``"steps=1000"`` -> ``("steps", "1000")``."""
    require("=" in text, f"--set expects NAME=VALUE, got {text!r}")
    name, value = text.split("=", 1)
    require(name.strip() != "", f"--set expects NAME=VALUE, got {text!r}")
    return name.strip().replace("-", "_"), value.strip()


def _settings_from(values: dict, base: SweepSettings | None = None) -> SweepSettings:
    settings = from_dict(SweepSettings, values, base=base, where="settings.")
    for name in ("trajectory", "model"):
        require(
            isinstance(getattr(settings, name), dict),
            f"settings.{name} must be a table of field overrides",
        )
    require(settings.steps >= 1, f"settings.steps must be >= 1, got {settings.steps}")
    require(
        settings.batch_size >= 1,
        f"settings.batch_size must be >= 1, got {settings.batch_size}",
    )
    require(
        settings.chunk_steps >= 1,
        f"settings.chunk_steps must be >= 1, got {settings.chunk_steps}",
    )
    require(
        settings.eval_trajectories >= 1,
        f"settings.eval_trajectories must be >= 1, got {settings.eval_trajectories}",
    )
    require(
        settings.ratemap_bins >= 4,
        f"settings.ratemap_bins must be >= 4, got {settings.ratemap_bins}",
    )
    require(
        settings.ratemap_samples_per_bin >= 0,
        "settings.ratemap_samples_per_bin must be >= 0, got "
        f"{settings.ratemap_samples_per_bin}",
    )
    require(
        settings.checkpoint_every >= 1,
        f"settings.checkpoint_every must be >= 1, got {settings.checkpoint_every}",
    )
    for s in (settings.steps, *settings.eval_steps):
        require(
            s >= 1 and s % settings.chunk_steps == 0,
            f"step count {s} is not a positive multiple of chunk_steps="
            f"{settings.chunk_steps} (every chunk has the same length so the sweep "
            "compiles once)",
        )
    return settings


def build_spec(
    data: dict | None = None,
    *,
    axes: list[tuple[str, list]] = (),
    sets: list[tuple[str, str]] = (),
) -> SweepSpec:
    """Resolve a spec from a TOML-like dict plus command-line axes and overrides.

    Args:
        data: parsed TOML (tables ``settings``, ``base``, ``axes``, ``configs``).
        axes: ``(axis, values)`` pairs from ``--axis`` (replace that TOML axis).
        sets: ``(name, value)`` pairs from ``--set``: a :class:`SweepSettings` field or
            an axis name (then it sets the base value of every configuration).

    Returns:
        The validated :class:`SweepSpec`.
    """
    data = dict(data or {})
    unknown = set(data) - {"settings", "base", "axes", "configs"}
    require(
        not unknown,
        f"unknown sweep spec table(s) {sorted(unknown)} "
        "(known: settings, base, axes, configs)",
    )
    for table in ("settings", "base", "axes"):
        require(
            isinstance(data.get(table, {}), dict),
            f"sweep spec '{table}' must be a table",
        )
    settings_values = dict(data.get("settings", {}))
    base = dict(DEFAULT_BASE)
    base.update(validate_config(data.get("base", {}), "base"))
    for name, value in sets:
        if name in {f.name for f in dataclasses.fields(SweepSettings)}:
            settings_values[name] = value
        else:
            axis = canonical_axis(name)
            base.update(validate_config({axis: value}, f"--set {name}"))
    settings = _settings_from(settings_values)

    axis_table = {}
    for name, values in data.get("axes", {}).items():
        axis, coerced = _axis_values(name, values)
        axis_table[axis] = coerced
    for axis, values in axes:
        axis_table[axis] = list(values)

    entries = data.get("configs", [{}])
    require(
        isinstance(entries, list) and all(isinstance(e, dict) for e in entries),
        "sweep spec 'configs' must be an array of tables ([[configs]])",
    )
    entries = entries or [{}]
    configs = []
    names = list(axis_table)
    for i, entry in enumerate(entries):
        entry = validate_config(entry, f"configs[{i}]")
        for point in itertools.product(*(axis_table[n] for n in names)):
            config = dict(base)
            config.update(entry)
            config.update(dict(zip(names, point, strict=True)))
            configs.append(validate_config(config, f"configs[{i}]"))
    layout = settings.model.get("place_layout", "lattice")
    for i, c in enumerate(configs):
        check_cell_count(c["n_place"], layout, f" in configuration {i} of the sweep")
    seen = {}
    for i, c in enumerate(configs):
        key = tuple(sorted((k, repr(v)) for k, v in c.items()))
        require(
            key not in seen,
            f"configurations {seen.get(key)} and {i} are identical: {c}",
        )
        seen[key] = i
    return SweepSpec(settings=settings, configs=tuple(configs))


def load_spec(
    path: str | None,
    *,
    axes: list[tuple[str, list]] = (),
    sets: list[tuple[str, str]] = (),
) -> SweepSpec:
    """Read a TOML spec file (or none) and apply command-line axes/overrides."""
    data = read_toml(path) if path else {}
    return build_spec(data, axes=axes, sets=sets)


# How a list of configurations is split into sweep programs (each padded to its
# largest shape): one per distinct shape, or all in one
PROGRAM_GROUPINGS = ("shape", "one")


def program_groups(configs: list[dict], by: str) -> dict[tuple[int, int], list[dict]]:
    """``configs`` split into sweep programs, keyed by the ``(n_hidden, n_place)`` each
    pads to (sizes missing from a config are :data:`DEFAULT_BASE`'s), in ``configs``'
    order within each: ``"shape"``, one program per distinct shape (no padding);
    ``"one"``, everything in one program.

    Raises:
        UserError: an unknown ``by``.
    """
    require(
        by in PROGRAM_GROUPINGS,
        f"grouping must be one of {', '.join(PROGRAM_GROUPINGS)}, got {by!r}",
    )

    def shape(c):
        return (
            int(c.get("n_hidden", DEFAULT_BASE["n_hidden"])),
            int(c.get("n_place", DEFAULT_BASE["n_place"])),
        )

    shapes = [shape(c) for c in configs]
    top = (
        max((h for h, _ in shapes), default=0),
        max((p for _, p in shapes), default=0),
    )
    groups: dict[tuple[int, int], list[dict]] = {}
    for c, key in zip(configs, shapes, strict=True):
        groups.setdefault(key if by == "shape" else top, []).append(c)
    return groups


# Paper sizes -> CPU smoke sizes (keeps the ordering of the paper's grid).
SMOKE_HIDDEN = {256: 16, 128: 8}
SMOKE_PLACE = {400: 9, 900: 16, 1600: 25, 3600: 36}
# smoke ratemaps' mean samples a bin (a pipeline check; full runs: the reference's 500)
SMOKE_SAMPLES_PER_BIN = 20


def smoke_spec(spec: SweepSpec) -> SweepSpec:
    """Shrink a spec to CPU-smoke sizes (hidden/cell axes are capped, not dropped):
    40 steps in chunks of 20, batch 16, 32 evaluation trajectories, ratemaps of 20
    samples a bin."""
    settings = dataclasses.replace(
        spec.settings,
        steps=40,
        chunk_steps=20,
        batch_size=16,
        eval_trajectories=32,
        ratemap_bins=12,
        ratemap_samples_per_bin=SMOKE_SAMPLES_PER_BIN,
        eval_steps=(20,),
    )
    configs = []
    seen = set()
    for c in spec.configs:
        c = dict(c)
        c["n_hidden"] = SMOKE_HIDDEN.get(c["n_hidden"], min(c["n_hidden"], 16))
        c["n_place"] = SMOKE_PLACE.get(c["n_place"], min(c["n_place"], 36))
        key = repr(sorted(c.items()))
        if key not in seen:
            seen.add(key)
            configs.append(c)
    return SweepSpec(settings=settings, configs=tuple(configs))
