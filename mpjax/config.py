"""Configs: frozen dataclasses from defaults, a TOML file and command-line overrides.

Unknown keys and wrongly typed values are a :class:`~mpjax.errors.UserError` that
names the key.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from mpjax.errors import UserError

C = TypeVar("C")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; missing or malformed files are a :class:`UserError`."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"config file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"malformed TOML in {path}: {err}") from None


def _coerce(name: str, value: Any, annotation: Any) -> Any:
    origin = typing.get_origin(annotation)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        raise UserError(f"config key '{name}' must be true/false, got {value!r}")
    if annotation in (int, float, str):
        try:
            if (
                annotation is int
                and isinstance(value, float)
                and not value.is_integer()
            ):
                raise ValueError
            return annotation(value)
        except (TypeError, ValueError):
            raise UserError(
                f"config key '{name}' must be {annotation.__name__}, got {value!r}"
            ) from None
    if origin is tuple:
        args = typing.get_args(annotation)
        if isinstance(value, str):
            value = [v for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise UserError(f"config key '{name}' must be a list, got {value!r}")
        inner = args[0] if args else str
        return tuple(_coerce(name, v, inner) for v in value)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            return None
        return _coerce(name, value, args[0])
    return value


def from_dict(
    cls: type[C], values: dict[str, Any], *, base: C | None = None, where: str = ""
) -> C:
    """Build dataclass ``cls`` from ``base`` (or defaults) with ``values`` replaced.

    Nested dataclass fields accept nested dicts (TOML tables).
    """
    base = cls() if base is None else base
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    changes = {}
    for key, value in values.items():
        name = key.replace("-", "_")
        if name not in fields:
            known = ", ".join(sorted(fields))
            raise UserError(f"unknown config key '{where}{key}' (known: {known})")
        annotation = hints[name]
        current = getattr(base, name)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[name] = from_dict(
                type(current), value, base=current, where=f"{where}{key}."
            )
        else:
            changes[name] = _coerce(f"{where}{key}", value, annotation)
    return dataclasses.replace(base, **changes)


def to_dict(cfg: Any) -> dict[str, Any]:
    """Dataclass -> plain dict (tuples become lists) for JSON/TOML records."""

    def clean(v):
        if dataclasses.is_dataclass(v):
            return {f.name: clean(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [clean(x) for x in v]
        return v

    return clean(cfg)
