"""Host-side I/O that never leaves a half-written file (temp file + rename).

Text, JSON, CSV tables, PNG figures (``atomic_write_*``) and ``.npz`` arrays
(:func:`atomic_save_npz`) are written atomically; :func:`read_json` and
:func:`load_npz` read back, a missing or corrupt file being a
:class:`~mpjax.errors.UserError`. Checkpoints are ``.npz`` files holding a pytree's
leaves under their tree paths (``params/encoder/w``), restored against a template
pytree of the same structure.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import UserError


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file beside it, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (numpy values allowed)."""

    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    return atomic_write_text(path, json.dumps(obj, indent=2, default=default) + "\n")


def atomic_write_csv(
    path: str | os.PathLike, fields: list[str] | tuple[str, ...], rows
) -> Path:
    """Write ``rows`` (dicts) as a CSV table with header ``fields`` to ``path``
    atomically: a row's value per field in that order, ``""`` for a field it lacks,
    its other keys left out."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(fields), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(path, buffer.getvalue())


def atomic_write_figure(
    path: str | os.PathLike, fig, dpi: int = 110, bbox_inches: str | None = "tight"
) -> Path:
    """Render the matplotlib figure ``fig`` as PNG (``dpi``, ``bbox_inches`` as
    ``savefig`` takes them; None: the figure's own size) and write it to ``path``
    atomically. The figure stays open: a pyplot figure is the caller's to close."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches=bbox_inches)
    return atomic_write_bytes(path, buffer.getvalue())


def read_json(path: str | os.PathLike, missing: str | None = None) -> Any:
    """The JSON value stored in ``path``.

    Raises:
        UserError: the file is missing (the message is ``missing``, by default
            ``file not found: PATH``) or is not UTF-8 JSON (``corrupt PATH: ...``).
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(missing or f"file not found: {path}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"corrupt {path}: {err}") from None


def atomic_save_npz(path: str | os.PathLike, **arrays: Any) -> Path:
    """Save arrays to an ``.npz`` file atomically."""
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(path, buffer.getvalue())


def load_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Load every array of an ``.npz``; a missing or corrupt file is a UserError."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise UserError(f"corrupt or unreadable file {path}: {err}") from None


def _path_name(path) -> str:
    parts = []
    for entry in path:
        if isinstance(entry, jax.tree_util.DictKey):
            parts.append(str(entry.key))
        elif isinstance(entry, jax.tree_util.GetAttrKey):
            parts.append(entry.name)
        elif isinstance(entry, jax.tree_util.SequenceKey):
            parts.append(str(entry.idx))
        else:
            parts.append(str(entry))
    return "/".join(parts)


def flatten_tree(tree: Any) -> dict[str, np.ndarray]:
    """Pytree -> ``{"a/b/c": array}`` by tree path (typed PRNG keys -> key data)."""
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(
            leaf.dtype, jax.dtypes.prng_key
        ):
            leaf = jax.random.key_data(leaf)
        flat[_path_name(path)] = np.asarray(leaf)
    return flat


def unflatten_tree(flat: dict[str, np.ndarray], template: Any, source: str = "") -> Any:
    """Inverse of :func:`flatten_tree` against ``template``; errors name the leaf."""
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for path, like in leaves_with_path:
        name = _path_name(path)
        if name not in flat:
            raise UserError(f"{source or 'checkpoint'} is missing entry '{name}'")
        value = flat[name]
        is_key = isinstance(like, jax.Array) and jax.dtypes.issubdtype(
            like.dtype, jax.dtypes.prng_key
        )
        want_shape = jax.random.key_data(like).shape if is_key else np.shape(like)
        if tuple(value.shape) != tuple(want_shape):
            raise UserError(
                f"{source or 'checkpoint'} entry '{name}' has shape {value.shape}, "
                f"expected {tuple(want_shape)}"
            )
        if is_key:
            leaves.append(jax.random.wrap_key_data(jnp.asarray(value)))
        elif isinstance(like, (int, float, bool)) and not isinstance(like, np.ndarray):
            leaves.append(type(like)(value))
        else:
            leaves.append(jnp.asarray(value, dtype=getattr(like, "dtype", None)))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def save_checkpoint(path: str | os.PathLike, tree: Any, **extra: Any) -> Path:
    """Save a pytree (+ ``extra`` arrays as ``__extra__/name``) atomically, ``.npz``."""
    flat = flatten_tree(tree)
    for k, v in extra.items():
        flat[f"__extra__/{k}"] = np.asarray(v)
    return atomic_save_npz(path, **flat)


def load_checkpoint(path: str | os.PathLike, template: Any) -> tuple[Any, dict]:
    """Load a checkpoint saved by :func:`save_checkpoint` into ``template``'s structure.

    Returns:
        ``(tree, extra)``; ``extra`` maps names to the arrays saved beside the tree.
    """
    flat = load_npz(path)
    extra = {
        k[len("__extra__/") :]: v for k, v in flat.items() if k.startswith("__extra__/")
    }
    return unflatten_tree(flat, template, source=str(path)), extra
