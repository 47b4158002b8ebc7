"""Multi-head self-attention and a pre-LN transformer for ONE sequence ``[T, D]``.

Everything here is written per example; batch with ``jax.vmap`` at the call site, e.g.
``jax.vmap(lambda s: transformer_apply(params, s, cfg))(batch)`` for ``[B, T, D]``.

The attention parameters follow ``torch.nn.MultiheadAttention`` (fused input projection
``in_proj`` and ``out_proj``; PyTorch stores the transposes), with its initialisation:
``xavier_uniform`` input projection, zero biases, default-``Linear`` output weight.

Causality: with ``causal=True`` position ``t`` attends to positions ``<= t`` only, and
every normalisation is per position (LayerNorm), so no statistic of a future frame leaks
into an earlier output.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require
from mpjax.nn import dense, initializers, norm

POS_ENCODINGS = ("none", "sinusoidal", "learned")


# --------------------------------------------------------------------------------------
# Multi-head self-attention
# --------------------------------------------------------------------------------------


def mha_spec(dim: int, num_heads: int, bias: bool = True, dtype=jnp.float32) -> dict:
    """:func:`mha_init` with deferred ``initializers.Init`` leaves."""
    require(
        dim > 0 and num_heads > 0 and dim % num_heads == 0,
        f"attention dim {dim} must be a positive multiple of num_heads {num_heads}",
    )
    # torch: xavier_uniform_ on in_proj_weight [3D, D] -> fan_in D, fan_out 3D.
    xavier = math.sqrt(6.0 / (dim + 3 * dim))
    in_proj = {"w": initializers.Init((dim, 3 * dim), "uniform", xavier, dtype)}
    out_proj = {
        "w": initializers.Init(
            (dim, dim), "uniform", initializers.torch_default_bound(dim), dtype
        )
    }
    if bias:
        in_proj["b"] = jnp.zeros((3 * dim,), dtype)
        out_proj["b"] = jnp.zeros((dim,), dtype)
    return {"in_proj": in_proj, "out_proj": out_proj}


def mha_init(
    key: jax.Array, dim: int, num_heads: int, bias: bool = True, dtype=jnp.float32
) -> dict:
    """``torch.nn.MultiheadAttention(dim, num_heads)`` init: ``xavier_uniform`` input
    projection, default-``Linear`` output weight, zero biases.

    Returns:
        ``{"in_proj": {"w": [D, 3D], "b": [3D]}, "out_proj": {"w": [D, D], "b": [D]}}``
        (columns of ``in_proj`` are ``[q | k | v]``).
    """
    return initializers.materialize(key, mha_spec(dim, num_heads, bias, dtype))


def causal_mask(length: int) -> jax.Array:
    """``[T, T]`` bool, True where query ``t`` may attend to key ``s`` (``s <= t``)."""
    return jnp.asarray(np.tril(np.ones((length, length), bool)))


def mha(
    params: dict,
    x: jax.Array,
    num_heads: int,
    causal: bool = False,
    mask: jax.Array | None = None,
    return_weights: bool = False,
):
    """Scaled dot-product multi-head self-attention over one sequence.

    Args:
        params: from :func:`mha_init`.
        x: ``[T, D]``.
        num_heads: heads ``h`` (static); head width ``D / h``.
        causal: restrict position ``t`` to keys ``<= t``.
        mask: optional ``[T, T]`` bool (True = may attend), combined with ``causal``.
            A query row with no allowed key gets zero weights (output = out_proj bias).
        return_weights: also return the attention weights.

    Returns:
        ``[T, D]``, or ``([T, D], weights [h, T, T])`` when ``return_weights``.
        Scores and softmax are computed in float32 (or wider input dtype).
    """
    length, dim = x.shape
    require(dim % num_heads == 0, f"dim {dim} not divisible by num_heads {num_heads}")
    head_dim = dim // num_heads
    qkv = dense.dense(params["in_proj"], x)  # [T, 3D]
    q, k, v = jnp.split(qkv, 3, axis=-1)  # [T, D] each
    q = q.reshape(length, num_heads, head_dim)  # [T, h, d]
    k = k.reshape(length, num_heads, head_dim)
    v = v.reshape(length, num_heads, head_dim)
    score_dtype = jnp.promote_types(x.dtype, jnp.float32)
    scores = jnp.einsum("thd,shd->hts", q, k, preferred_element_type=score_dtype)
    scores = scores / math.sqrt(head_dim)  # [h, T, T]
    allowed = None
    if causal:
        allowed = causal_mask(length)
    if mask is not None:
        require(
            mask.shape == (length, length),
            f"attention mask must be [{length}, {length}], got {mask.shape}",
        )
        allowed = mask if allowed is None else allowed & mask
    if allowed is not None:
        scores = jnp.where(allowed, scores, -jnp.inf)
        row_max = jnp.max(scores, axis=-1, keepdims=True)
        row_max = jnp.where(jnp.isfinite(row_max), row_max, 0.0)
        unnorm = jnp.where(
            allowed, jnp.exp(scores - jax.lax.stop_gradient(row_max)), 0.0
        )
        weights = unnorm / jnp.maximum(
            jnp.sum(unnorm, axis=-1, keepdims=True), jnp.finfo(score_dtype).tiny
        )
    else:
        weights = jax.nn.softmax(scores, axis=-1)
    out = jnp.einsum("hts,shd->thd", weights.astype(v.dtype), v)  # [T, h, d]
    out = dense.dense(params["out_proj"], out.reshape(length, dim))
    return (out, weights) if return_weights else out


# --------------------------------------------------------------------------------------
# Positional encodings
# --------------------------------------------------------------------------------------


def sinusoidal_encoding(length: int, dim: int, base: float = 10000.0) -> jax.Array:
    """Vaswani et al. (2017) encoding ``[T, D]``: even columns ``sin(t / base^(2i/D))``,
    odd columns ``cos`` of the same angle (``D`` even)."""
    require(dim % 2 == 0, f"sinusoidal encoding needs an even dim, got {dim}")
    position = np.arange(length, dtype=np.float64)[:, None]
    freq = np.exp(-math.log(base) * np.arange(0, dim, 2, dtype=np.float64) / dim)
    table = np.zeros((length, dim), np.float64)
    table[:, 0::2] = np.sin(position * freq)
    table[:, 1::2] = np.cos(position * freq)
    return jnp.asarray(table, jnp.float32)


# --------------------------------------------------------------------------------------
# Transformer (pre-LN)
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TransformerConfig:
    """Static configuration of a pre-LN transformer over one ``[T, D]`` sequence.

    Attributes:
        dim: model width ``D``.
        num_heads: attention heads (divides ``dim``).
        num_layers: transformer blocks.
        mlp_hidden: hidden width of each block's MLP (``0``: attention-only blocks).
        causal: causal self-attention.
        pos_encoding: ``"none"``, ``"sinusoidal"`` (fixed) or ``"learned"`` (a trained
            ``[max_len, D]`` table, init ``N(0, 0.02^2)``), added to the input.
        max_len: longest sequence for a learned table.
        final_norm: apply a LayerNorm after the last block.
        ln_eps: LayerNorm epsilon.
    """

    dim: int
    num_heads: int = 8
    num_layers: int = 1
    mlp_hidden: int = 0
    causal: bool = True
    pos_encoding: str = "none"
    max_len: int = 64
    final_norm: bool = True
    ln_eps: float = 1e-5

    def __post_init__(self):
        require(
            self.dim > 0 and self.num_heads > 0 and self.dim % self.num_heads == 0,
            f"dim {self.dim} must be a positive multiple of num_heads {self.num_heads}",
        )
        require(self.num_layers >= 1, f"num_layers must be >= 1, got {self.num_layers}")
        require(self.mlp_hidden >= 0, f"mlp_hidden must be >= 0, got {self.mlp_hidden}")
        require(
            self.pos_encoding in POS_ENCODINGS,
            f"pos_encoding must be one of {POS_ENCODINGS}, got {self.pos_encoding!r}",
        )
        require(
            self.pos_encoding != "sinusoidal" or self.dim % 2 == 0,
            f"sinusoidal encoding needs an even dim, got {self.dim}",
        )
        require(self.max_len >= 1, f"max_len must be >= 1, got {self.max_len}")


def block_spec(cfg: TransformerConfig) -> dict:
    """:func:`block_init` with deferred ``initializers.Init`` leaves."""
    params = {
        "ln1": norm.layer_norm_init(cfg.dim),
        "attn": mha_spec(cfg.dim, cfg.num_heads),
    }
    if cfg.mlp_hidden > 0:
        params["ln2"] = norm.layer_norm_init(cfg.dim)
        params["fc1"] = dense.dense_spec(cfg.dim, cfg.mlp_hidden)
        params["fc2"] = dense.dense_spec(cfg.mlp_hidden, cfg.dim)
    return params


def block_init(key: jax.Array, cfg: TransformerConfig) -> dict:
    """One pre-LN block: ``x + MHA(LN(x))`` then ``x + MLP(LN(x))`` (GELU MLP)."""
    return initializers.materialize(key, block_spec(cfg))


def block_apply(
    params: dict, x: jax.Array, cfg: TransformerConfig, mask: jax.Array | None = None
) -> jax.Array:
    """Applies one block to ``x: [T, D]`` -> ``[T, D]``."""
    h = norm.layer_norm(params["ln1"], x, cfg.ln_eps)
    x = x + mha(params["attn"], h, cfg.num_heads, causal=cfg.causal, mask=mask)
    if cfg.mlp_hidden > 0:
        h = norm.layer_norm(params["ln2"], x, cfg.ln_eps)
        h = jax.nn.gelu(dense.dense(params["fc1"], h), approximate=False)
        x = x + dense.dense(params["fc2"], h)
    return x


def transformer_init(key: jax.Array, cfg: TransformerConfig) -> dict:
    """Initialises the transformer (one flat draw per distribution, see
    :func:`mpjax.nn.initializers.materialize`).

    Returns:
        ``{"blocks": {"0": block, ...}, "ln_f" (if final_norm), "pos" [max_len, D]
        (if learned, ``N(0, 0.02^2)``)}``.
    """
    return initializers.materialize(key, transformer_spec(cfg))


def transformer_spec(cfg: TransformerConfig) -> dict:
    """:func:`transformer_init` with deferred ``initializers.Init`` leaves."""
    params = {"blocks": {str(i): block_spec(cfg) for i in range(cfg.num_layers)}}
    if cfg.final_norm:
        params["ln_f"] = norm.layer_norm_init(cfg.dim)
    if cfg.pos_encoding == "learned":
        params["pos"] = initializers.Init((cfg.max_len, cfg.dim), "normal", 0.02)
    return params


def transformer_apply(
    params: dict, x: jax.Array, cfg: TransformerConfig, mask: jax.Array | None = None
) -> jax.Array:
    """Runs the transformer on one sequence.

    Args:
        params: from :func:`transformer_init`.
        x: ``[T, D]`` (``T <= cfg.max_len`` with a learned encoding).
        cfg: static configuration.
        mask: optional ``[T, T]`` bool attention mask (combined with ``cfg.causal``).

    Returns:
        ``[T, D]``; with ``cfg.causal`` output ``t`` depends on inputs ``<= t`` only.
    """
    length, dim = x.shape
    require(dim == cfg.dim, f"transformer input width {dim} != cfg.dim {cfg.dim}")
    if cfg.pos_encoding == "sinusoidal":
        x = x + sinusoidal_encoding(length, dim).astype(x.dtype)
    elif cfg.pos_encoding == "learned":
        require(
            length <= cfg.max_len,
            f"sequence length {length} exceeds max_len {cfg.max_len}",
        )
        x = x + params["pos"][:length].astype(x.dtype)
    for i in range(cfg.num_layers):
        x = block_apply(params["blocks"][str(i)], x, cfg, mask)
    if cfg.final_norm:
        x = norm.layer_norm(params["ln_f"], x, cfg.ln_eps)
    return x
