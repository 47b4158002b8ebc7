"""Convert mpjax ``(params, state)`` trees to and from PyTorch ``state_dict`` arrays.

NumPy only (torch is never imported here): a PyTorch model loads our weights with
``model.load_state_dict({k: torch.from_numpy(v) for k, v in sd.items()}, strict=False)``
(``num_batches_tracked`` is the only key we do not produce), and PyTorch weights (e.g.
an ImageNet-pretrained ResNet-18 ``state_dict`` saved as ``.npz``) load into our trees.

Naming rules (our tree path ``a/b/c`` -> torch key ``a.b.c``):

- ``w`` -> ``weight``, ``b`` -> ``bias``; BatchNorm/LayerNorm ``scale`` -> ``weight``;
  BN state ``mean``/``var`` -> ``running_mean``/``running_var``.
- ``{"conv", "bn"}`` pairs under ``downsample``/``upsample``/``unpool`` -> ``.0``/``.1``
  (torchvision's ``nn.Sequential`` shortcut).
- attention ``in_proj/w`` -> ``in_proj_weight``, ``in_proj/b`` -> ``in_proj_bias``.
- layouts: dense ``[in, out]`` -> ``[out, in]``; conv HWIO -> OIHW; transposed conv
  ``[kh, kw, in, out]`` -> ``[in, out, kh, kw]``; learned positional table as is.

Which 4-D kernels belong to transposed convolutions is not visible from a shape, so the
caller names them (``transposed``: tree paths of the conv dicts);
:func:`resnet_decoder_transposed` lists them for :func:`mpjax.nn.resnet.decoder_init`.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

from mpjax.errors import UserError
from mpjax.nn import resnet

_SEQUENTIAL = {"downsample", "upsample", "unpool"}
_SEQ_INDEX = {"conv": "0", "bn": "1"}


def _path_parts(path) -> list[str]:
    parts = []
    for entry in path:
        if isinstance(entry, jax.tree_util.DictKey):
            parts.append(str(entry.key))
        elif isinstance(entry, jax.tree_util.SequenceKey):
            parts.append(str(entry.idx))
        elif isinstance(entry, jax.tree_util.GetAttrKey):
            parts.append(entry.name)
        else:
            parts.append(str(entry))
    return parts


def torch_key(parts: list[str], is_state: bool = False) -> str:
    """PyTorch ``state_dict`` key of one of our leaves (path split into parts)."""
    parts = list(parts)
    for i in range(len(parts) - 1):
        if parts[i] in _SEQUENTIAL and parts[i + 1] in _SEQ_INDEX:
            parts[i + 1] = _SEQ_INDEX[parts[i + 1]]
    leaf = parts[-1]
    if len(parts) >= 2 and parts[-2] == "in_proj":
        return ".".join(
            parts[:-2] + ["in_proj_" + ("weight" if leaf == "w" else "bias")]
        )
    if is_state:
        renamed = {"mean": "running_mean", "var": "running_var"}.get(leaf, leaf)
    else:
        renamed = {"w": "weight", "b": "bias", "scale": "weight"}.get(leaf, leaf)
    return ".".join(parts[:-1] + [renamed])


def _to_torch_layout(value: np.ndarray, leaf: str, transposed: bool) -> np.ndarray:
    if leaf != "w":
        return value
    if value.ndim == 2:
        return value.T
    if value.ndim == 4:
        return (
            value.transpose(2, 3, 0, 1) if transposed else value.transpose(3, 2, 0, 1)
        )
    return value


def _from_torch_layout(value: np.ndarray, leaf: str, transposed: bool) -> np.ndarray:
    if leaf != "w":
        return value
    if value.ndim == 2:
        return value.T
    if value.ndim == 4:
        return (
            value.transpose(2, 3, 0, 1) if transposed else value.transpose(2, 3, 1, 0)
        )
    return value


def to_state_dict(
    params: Any,
    state: Any = None,
    prefix: str = "",
    transposed: frozenset[str] | set[str] = frozenset(),
) -> dict:
    """Our trees -> ``{torch_key: float32 ndarray}`` in PyTorch layouts.

    Args:
        params: parameter tree (dicts of arrays).
        state: optional BatchNorm state tree.
        prefix: prepended to every key (e.g. ``"encoder."``).
        transposed: tree paths (``"layer2/0/conv2"``) of transposed-conv dicts.

    Returns:
        ``{key: ndarray}``.
    """
    out = {}
    for tree, is_state in ((params, False), (state, True)):
        if tree is None:
            continue
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            parts = _path_parts(path)
            is_t = "/".join(parts[:-1]) in transposed
            value = _to_torch_layout(np.asarray(leaf, np.float32), parts[-1], is_t)
            out[prefix + torch_key(parts, is_state)] = np.array(value, copy=True)
    return out


def from_state_dict(
    state_dict: dict,
    params_template: Any,
    state_template: Any = None,
    prefix: str = "",
    transposed: frozenset[str] | set[str] = frozenset(),
):
    """``{torch_key: ndarray}`` -> our ``(params, state)`` shaped like the templates.

    Args:
        state_dict: arrays keyed as PyTorch names them (extra keys are ignored).
        params_template, state_template: trees (arrays or ``ShapeDtypeStruct``s)
            giving structure, shapes and dtypes, e.g. from
            ``jax.eval_shape(resnet.init, ...)``.
        prefix, transposed: as :func:`to_state_dict`.

    Returns:
        ``(params, state)`` of NumPy arrays (``state`` is None without a template).

    Raises:
        UserError: a key is missing or an array has the wrong shape (names both).
    """

    def convert(tree, is_state):
        if tree is None:
            return None

        def one(path, like):
            parts = _path_parts(path)
            key = prefix + torch_key(parts, is_state)
            if key not in state_dict:
                raise UserError(
                    f"state_dict has no key {key!r} (for {'/'.join(parts)})"
                )
            is_t = "/".join(parts[:-1]) in transposed
            value = _from_torch_layout(np.asarray(state_dict[key]), parts[-1], is_t)
            if tuple(value.shape) != tuple(like.shape):
                raise UserError(
                    f"state_dict[{key!r}] has shape {value.shape} in our "
                    f"layout, expected {tuple(like.shape)}"
                )
            return value.astype(like.dtype)

        return jax.tree_util.tree_map_with_path(one, tree)

    return convert(params_template, False), convert(state_template, True)


def resnet_decoder_transposed(cfg: resnet.ResNetConfig) -> frozenset[str]:
    """Tree paths of the transposed convs of ``resnet.decoder_init(key, cfg)``."""
    paths = set()
    for name, block, _, _, stride in resnet._decoder_plan(cfg):
        if stride == 2:
            paths |= {f"{name}/{block}/conv2", f"{name}/{block}/upsample/conv"}
    if cfg.stem == "imagenet":
        paths |= {"unpool/conv", "head"}
    return frozenset(paths)


def load_resnet_encoder(path, cfg: resnet.ResNetConfig) -> tuple[dict, dict]:
    """Loads a torchvision-style ResNet ``state_dict`` (``.npz``) into our encoder.

    Made for the paper's real-world recipe (an ImageNet-pretrained ``E_phi``): on a
    machine with torchvision, ``np.savez("resnet18.npz", **{k: v.numpy() for k, v in
    torchvision.models.resnet18(weights=...).state_dict().items()})``. Keys our encoder
    does not use (``fc.*``, stages beyond ``cfg.num_stages``, ``num_batches_tracked``)
    are ignored.

    Args:
        path: the ``.npz`` file.
        cfg: encoder configuration whose shapes the file must match.

    Returns:
        ``(params, state)`` as :func:`mpjax.nn.resnet.init` returns them (NumPy arrays).

    Raises:
        UserError: missing/corrupt file, a missing key or a shape mismatch (named).
    """
    from mpjax.io import load_npz

    state_dict = load_npz(path)
    template = jax.eval_shape(
        functools.partial(resnet.init, cfg=cfg), jax.random.key(0)
    )
    return from_state_dict(state_dict, *template)
