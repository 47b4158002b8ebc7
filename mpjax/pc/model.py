"""The predictive-coding (PC) model (paper Methods, "Predictive coding"; Supp. Table 3).

    z_t = E(x_t),   h_{t+1} = S(z_{1:t}),   x_hat_{t+1} = D_img(h_{t+1}),
    p_hat_{t+1} = softmax(D_pos(h_{t+1}))

* ``E``: ResNet-18 style encoder (:mod:`mpjax.nn.resnet`). Default: the reference
  predictive coder of Gornet & Thomson (2024): torchvision stem + first two stages, a
  ``8 x 8 x 128`` latent map for a 64 x 64 frame; ``encoder.num_stages = 4`` is the full
  ResNet-18 trunk.
* ``S``: ``num_blocks`` post-LN transformer blocks over the window of latent maps, as
  the reference: causal multi-head attention whose token at step ``t`` is the whole
  ``H x W x C`` map. Queries, keys and values are per-pixel linear maps over channels
  (1x1 convolutions, ``torch.nn.MultiheadAttention`` parameters of width ``C``); a head
  owns ``C / h`` channels of every pixel, so its dimension is ``d = C H W / h``
  (Gornet & Thomson: ``h = 8``). Each block: ``f = LN(f + Attn(f))``,
  ``f = LN(f + FFN(f))`` with a 1x1-conv FFN. Every LayerNorm normalises ONE time
  step's ``H x W x C`` map: unlike the reference
  (``F.layer_norm(f, f.shape[1:])`` over the whole window), no statistic of a future
  frame reaches an earlier output. ``h_{t+1}`` is the output at step ``t``.
* ``D_img``: the encoder's mirror with transposed convolutions. With standardised
  pixels (``pixels="standardised"``, default; :mod:`mpjax.pc.pixels`) its output is
  linear in the standardised units, as the reference's; with ``pixels="unit"`` a
  sigmoid gives ``[0, 1]``.
* ``D_pos``: conv 3x3 -> ReLU -> max-pool 2x2 -> FC (256) -> ReLU -> FC (``n_p``
  place-cell logits). The FC-256 pre-activation is the "hidden" layer aligned with the
  PI latent by the ``mse-grid`` loss.
* Optional velocity input (the ``velocity`` constraint): ``[v_fwd, v_lat, yaw_rate]`` at
  step ``t`` (m/s, m/s, rad/s; the motion from frame ``t`` to ``t+1``) is embedded by a
  dense layer and added to every pixel of ``z_t`` before S.

Conv stacks are batch-native on ``[N, H, W, C]``: the encoder and decoders run on all
``B T`` frames at once (BatchNorm statistics over those frames in training, running
statistics in evaluation); S is written for one sequence and vmapped over the batch.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpjax.errors import require
from mpjax.nn import attention, conv, dense, norm, resnet
from mpjax.pc import pixels as pixels_lib

POSITIONAL_ENCODINGS = ("none", "sinusoidal", "learned")


@dataclasses.dataclass(frozen=True)
class PCConfig:
    """Static architecture of the PC model.

    Attributes:
        image_size: frame height = width (pixels).
        seq_len: frames per training window ``T``.
        encoder: the ResNet encoder (the image decoder mirrors it).
        num_blocks: transformer blocks in S (reference: 2).
        num_heads: attention heads (reference: 8).
        positional_encoding: ``"none"`` (the reference's forward pass), ``"sinusoidal"``
            or ``"learned"``, added to the flattened maps before S.
        pos_conv_channels: channels of D_pos's dimensionality-reducing conv.
        pos_hidden: width of D_pos's hidden FC layer (paper: 256 = ``n_g``).
        n_place: place-cell logits of D_pos (paper: 3600).
        velocity_input: feed the velocity stream to S (``velocity`` constraint).
        compute_dtype: ``"float32"`` or ``"bfloat16"`` activations (params stay float32;
            losses, softmax and normalisation statistics are float32).
        pixels: the frames' units, ``"standardised"`` (linear image output) or
            ``"unit"`` (``[0, 1]``, sigmoid output); see :mod:`mpjax.pc.pixels`.
        pixel_mean, pixel_std: per-channel statistics (0-255 scale) of the training
            frames for ``"standardised"``; empty until training measures them.
    """

    image_size: int = 64
    seq_len: int = 10
    encoder: resnet.ResNetConfig = resnet.ResNetConfig()
    num_blocks: int = 2
    num_heads: int = 8
    positional_encoding: str = "none"
    pos_conv_channels: int = 32
    pos_hidden: int = 256
    n_place: int = 3600
    velocity_input: bool = False
    compute_dtype: str = "float32"
    pixels: str = "standardised"
    pixel_mean: tuple[float, ...] = ()
    pixel_std: tuple[float, ...] = ()

    def validate(self) -> None:
        """Raise :class:`~mpjax.errors.UserError` for impossible settings."""
        require(self.image_size > 0, f"image_size must be > 0, got {self.image_size}")
        require(self.seq_len >= 2, f"seq_len must be >= 2, got {self.seq_len}")
        resnet.latent_shape(self.encoder, self.image_size, self.image_size)
        channels = self.encoder.latent_channels
        require(
            self.num_heads >= 1 and channels % self.num_heads == 0,
            f"num_heads {self.num_heads} must divide the latent channels {channels}",
        )
        require(self.num_blocks >= 1, f"num_blocks must be >= 1, got {self.num_blocks}")
        require(
            self.positional_encoding in POSITIONAL_ENCODINGS,
            f"positional_encoding must be one of {POSITIONAL_ENCODINGS}, "
            f"got {self.positional_encoding!r}",
        )
        require(self.pos_conv_channels >= 1, "pos_conv_channels must be >= 1")
        require(self.pos_hidden >= 1, f"pos_hidden must be >= 1, got {self.pos_hidden}")
        require(self.n_place >= 1, f"n_place must be >= 1, got {self.n_place}")
        require(
            self.compute_dtype in ("float32", "bfloat16"),
            f"compute_dtype must be float32 or bfloat16, got {self.compute_dtype!r}",
        )
        pixels_lib.check(self.pixels, self.pixel_mean, self.pixel_std)

    @property
    def latent_shape(self) -> tuple[int, int, int]:
        """``(h, w, C)`` of one latent map."""
        return resnet.latent_shape(self.encoder, self.image_size, self.image_size)

    @property
    def pooled_size(self) -> int:
        """Flattened size after D_pos's conv + 2x2 max-pool."""
        h, w, _ = self.latent_shape
        return (
            (h // 2) * (w // 2) * self.pos_conv_channels
            if h >= 2
            else (h * w * self.pos_conv_channels)
        )


class PCOutputs(NamedTuple):
    """Outputs for a batch of windows (``i`` indexes the window's steps, 0-based).

    Attributes:
        predicted: ``[B, T-1, H, W, 3]`` ``x_hat`` of frames ``2..T`` (1-based).
        latent: ``[B, T, h, w, C]`` ``h_{i+2}``, S's output at step ``i`` (the map used
            for evaluation; step ``i`` has seen frames ``1..i+1``).
        logits: ``[B, T-1, n_p]`` D_pos logits for frames ``2..T``.
        hidden: ``[B, T-1, pos_hidden]`` D_pos's FC-256 pre-activation.
    """

    predicted: jax.Array
    latent: jax.Array
    logits: jax.Array
    hidden: jax.Array


# --------------------------------------------------------------------------------------
# Sequence model S
# --------------------------------------------------------------------------------------


def map_attention(
    params: dict, x: jax.Array, num_heads: int, causal: bool = True
) -> jax.Array:
    """Multi-head self-attention whose tokens are whole latent maps (one sequence).

    Args:
        params: :func:`mpjax.nn.attention.mha_init` params of width ``C``.
        x: ``[T, P, C]`` maps of ``P = h w`` pixels.
        num_heads: ``h`` (divides ``C``); a head sees ``C / h`` channels of all pixels.
        causal: step ``t`` attends to steps ``<= t`` only.

    Returns:
        ``[T, P, C]``.
    """
    length, pixels, channels = x.shape
    head_channels = channels // num_heads
    qkv = dense.dense(params["in_proj"], x)  # [T, P, 3C]
    q, k, v = jnp.split(qkv, 3, axis=-1)
    shape = (length, pixels, num_heads, head_channels)
    q, k, v = q.reshape(shape), k.reshape(shape), v.reshape(shape)  # [T, P, h, c]
    scores = jnp.einsum("tphc,sphc->hts", q, k, preferred_element_type=jnp.float32)
    scores = scores / math.sqrt(pixels * head_channels)  # [h, T, T]
    if causal:
        allowed = attention.causal_mask(length)
        scores = jnp.where(allowed, scores, -jnp.inf)
    weights = jax.nn.softmax(scores, axis=-1).astype(v.dtype)  # [h, T, T]
    out = jnp.einsum("hts,sphc->tphc", weights, v).reshape(length, pixels, channels)
    return dense.dense(params["out_proj"], out)


def _step_layer_norm(params: dict, x: jax.Array) -> jax.Array:
    """LayerNorm of each time step's whole map: ``[T, P, C]`` normalised per ``t``."""
    length = x.shape[0]
    flat = x.reshape(length, -1)  # [T, P C]
    return norm.layer_norm(params, flat).reshape(x.shape)


def sequence_init(key: jax.Array, cfg: PCConfig) -> dict:
    """Params of S: ``{"block{i}": {"attn", "ln1", "ffn1", "ffn2", "ln2"}, ...}``."""
    h, w, channels = cfg.latent_shape
    size = h * w * channels
    params = {}
    keys = jax.random.split(key, cfg.num_blocks + 1)
    for i in range(cfg.num_blocks):
        k_attn, k_ffn1, k_ffn2 = jax.random.split(keys[i], 3)
        params[f"block{i}"] = {
            "attn": attention.mha_init(k_attn, channels, cfg.num_heads),
            "ln1": norm.layer_norm_init(size),
            "ffn1": conv.conv2d_init(
                k_ffn1, channels, channels, 1, init="kaiming_normal_fan_out"
            ),
            "ffn2": conv.conv2d_init(
                k_ffn2, channels, channels, 1, init="kaiming_normal_fan_out"
            ),
            "ln2": norm.layer_norm_init(size),
        }
    if cfg.positional_encoding == "learned":
        params["position"] = 0.02 * jax.random.normal(keys[-1], (cfg.seq_len, size))
    return params


def sequence_apply(params: dict, z: jax.Array, cfg: PCConfig) -> jax.Array:
    """S for one sequence.

    Args:
        params: from :func:`sequence_init`.
        z: ``[T, h, w, C]`` encoded maps (plus the velocity embedding, if any).
        cfg: static config.

    Returns:
        ``[T, h, w, C]``: entry ``t`` is ``h_{t+1}`` (0-based ``t``), which has seen
        ``z_0..z_t`` only.
    """
    length, hh, ww, channels = z.shape
    f = z.reshape(length, hh * ww, channels)
    if cfg.positional_encoding == "sinusoidal":
        table = attention.sinusoidal_encoding(length, hh * ww * channels)
        f = f + table.reshape(f.shape).astype(f.dtype)
    elif cfg.positional_encoding == "learned":
        f = f + params["position"][:length].reshape(f.shape).astype(f.dtype)
    for i in range(cfg.num_blocks):
        block = params[f"block{i}"]
        f = _step_layer_norm(
            block["ln1"], f + map_attention(block["attn"], f, cfg.num_heads)
        )
        g = f.reshape(length, hh, ww, channels)
        g = conv.conv2d(block["ffn2"], jax.nn.relu(conv.conv2d(block["ffn1"], g)))
        f = _step_layer_norm(block["ln2"], f + g.reshape(f.shape))
    return f.reshape(length, hh, ww, channels)


# --------------------------------------------------------------------------------------
# Position decoder D_pos
# --------------------------------------------------------------------------------------


def position_decoder_init(key: jax.Array, cfg: PCConfig) -> dict:
    """Params of D_pos: ``{"conv", "fc1", "fc2"}``."""
    _, _, channels = cfg.latent_shape
    k_conv, k_fc1, k_fc2 = jax.random.split(key, 3)
    return {
        "conv": conv.conv2d_init(k_conv, channels, cfg.pos_conv_channels, 3),
        "fc1": dense.dense_init(k_fc1, cfg.pooled_size, cfg.pos_hidden),
        "fc2": dense.dense_init(k_fc2, cfg.pos_hidden, cfg.n_place),
    }


def _max_pool_2x2(x: jax.Array) -> jax.Array:
    """2x2/2 max-pool of ``[N, H, W, C]`` (floor, as PyTorch); identity below 2x2.

    Written as a reshape + max (differentiable under ``jit``; ``nn.pool.max_pool``
    with an array ``-inf`` init currently fails to linearise inside ``jit(grad)``).
    """
    n, h, w, c = x.shape
    if h < 2 or w < 2:
        return x
    x = x[:, : h // 2 * 2, : w // 2 * 2]
    return jnp.max(x.reshape(n, h // 2, 2, w // 2, 2, c), axis=(2, 4))


def position_decoder_apply(
    params: dict, latent: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """D_pos on a batch of maps.

    Args:
        params: from :func:`position_decoder_init`.
        latent: ``[N, h, w, C]``.

    Returns:
        ``(logits [N, n_p], hidden [N, pos_hidden])``; ``hidden`` is the FC-256
        pre-activation.
    """
    x = jax.nn.relu(conv.conv2d(params["conv"], latent, padding=1))
    x = _max_pool_2x2(x)
    x = x.reshape(x.shape[0], -1)
    hidden = dense.dense(params["fc1"], x)
    logits = dense.dense(params["fc2"], jax.nn.relu(hidden))
    return logits.astype(jnp.float32), hidden.astype(jnp.float32)


# --------------------------------------------------------------------------------------
# The whole model
# --------------------------------------------------------------------------------------


def init(key: jax.Array, cfg: PCConfig) -> tuple[dict, dict]:
    """Initialises the PC model.

    Returns:
        ``(params, state)``: params ``{"encoder", "sequence", "image_decoder",
        "position_decoder"[, "velocity_embed"]}`` and the BatchNorm running statistics
        ``{"encoder", "image_decoder"}``.
    """
    cfg.validate()
    k_enc, k_seq, k_dec, k_pos, k_vel = jax.random.split(key, 5)
    enc_params, enc_state = resnet.init(k_enc, cfg.encoder)
    dec_params, dec_state = resnet.decoder_init(k_dec, cfg.encoder)
    params = {
        "encoder": enc_params,
        "sequence": sequence_init(k_seq, cfg),
        "image_decoder": dec_params,
        "position_decoder": position_decoder_init(k_pos, cfg),
    }
    if cfg.velocity_input:
        params["velocity_embed"] = dense.dense_init(k_vel, 3, cfg.latent_shape[2])
    return params, {"encoder": enc_state, "image_decoder": dec_state}


def apply(
    params: dict,
    state: dict,
    frames: jax.Array,
    cfg: PCConfig,
    train: bool,
    velocity: jax.Array | None = None,
) -> tuple[PCOutputs, dict]:
    """Runs the PC model on a batch of windows.

    Args:
        params, state: from :func:`init`.
        frames: ``[B, T, H, W, 3]`` frames in the model's units
            (:func:`input_frames`).
        cfg: static config.
        train: BatchNorm mode (Python bool).
        velocity: ``[B, T, 3]`` body-frame velocities (m/s, m/s, rad/s), required iff
            ``cfg.velocity_input``.

    Returns:
        ``(PCOutputs, new_state)``.
    """
    batch, length, height, width, _ = frames.shape
    dtype = jnp.bfloat16 if cfg.compute_dtype == "bfloat16" else jnp.float32
    x = frames.reshape(batch * length, height, width, 3).astype(dtype)
    z, enc_state = resnet.apply(
        params["encoder"], state["encoder"], x, cfg.encoder, train
    )
    z = z.reshape(batch, length, *z.shape[1:])  # [B, T, h, w, C]
    if cfg.velocity_input:
        require(velocity is not None, "this PC model needs the velocity input")
        embed = dense.dense(params["velocity_embed"], velocity.astype(dtype))  # [B,T,C]
        z = z + embed[:, :, None, None, :]
    latent = jax.vmap(sequence_apply, in_axes=(None, 0, None))(
        params["sequence"], z, cfg
    )
    used = latent[:, :-1]  # h_2..h_T predict frames 2..T
    flat = used.reshape(batch * (length - 1), *used.shape[2:])
    image, dec_state = resnet.decoder_apply(
        params["image_decoder"],
        state["image_decoder"],
        flat,
        cfg.encoder,
        train,
        logits=cfg.pixels == "standardised",
    )
    logits, hidden = position_decoder_apply(params["position_decoder"], flat)
    outputs = PCOutputs(
        predicted=image.astype(jnp.float32).reshape(
            batch, length - 1, height, width, 3
        ),
        latent=latent.astype(jnp.float32),
        logits=logits.reshape(batch, length - 1, -1),
        hidden=hidden.reshape(batch, length - 1, -1),
    )
    return outputs, {"encoder": enc_state, "image_decoder": dec_state}


def input_frames(frames: jax.Array, cfg: PCConfig) -> jax.Array:
    """Raw frames (``[..., H, W, 3]``, 0-255) in the model's units: float32, per
    channel ``(frame - offset) / scale`` (:func:`mpjax.pc.pixels.offset_scale`)."""
    offset, scale = pixels_lib.offset_scale(cfg.pixels, cfg.pixel_mean, cfg.pixel_std)
    shape = (1,) * (frames.ndim - 1) + (-1,)
    return (frames.astype(jnp.float32) - offset.reshape(shape)) / scale.reshape(shape)


def unit_scale(cfg: PCConfig) -> np.ndarray:
    """``[3]`` factors from the model's units to ``[0, 1]`` pixel units (a difference
    of two frames in model units times this is their difference in ``[0, 1]``)."""
    _, scale = pixels_lib.offset_scale(cfg.pixels, cfg.pixel_mean, cfg.pixel_std)
    return scale / np.float32(255.0)


def to_unit(x: jax.Array, cfg: PCConfig) -> jax.Array:
    """Frames in the model's units (``[..., 3]``) as ``[0, 1]`` pixels (unclipped):
    the inverse of :func:`input_frames` divided by 255."""
    offset, scale = pixels_lib.offset_scale(cfg.pixels, cfg.pixel_mean, cfg.pixel_std)
    shape = (1,) * (x.ndim - 1) + (-1,)
    return (x * scale.reshape(shape) + offset.reshape(shape)) / np.float32(255.0)


def encode_sequence(
    params: dict,
    state: dict,
    frames: jax.Array,
    cfg: PCConfig,
    velocity: jax.Array | None = None,
) -> jax.Array:
    """Evaluation-mode latents ``h`` for a batch of windows: ``[B, T, h, w, C]``."""
    batch, length, height, width, _ = frames.shape
    dtype = jnp.bfloat16 if cfg.compute_dtype == "bfloat16" else jnp.float32
    x = frames.reshape(batch * length, height, width, 3).astype(dtype)
    z, _ = resnet.apply(params["encoder"], state["encoder"], x, cfg.encoder, False)
    z = z.reshape(batch, length, *z.shape[1:])
    if cfg.velocity_input:
        embed = dense.dense(params["velocity_embed"], velocity.astype(dtype))
        z = z + embed[:, :, None, None, :]
    latent = jax.vmap(sequence_apply, in_axes=(None, 0, None))(
        params["sequence"], z, cfg
    )
    return latent.astype(jnp.float32)


def smoke_config(
    image_size: int = 16, n_place: int = 64, pos_hidden: int = 32
) -> PCConfig:
    """A tiny model for CPU tests and ``--smoke`` (cifar stem, 8/16 channels)."""
    encoder = resnet.ResNetConfig(
        stages=(1, 1), widths=(8, 16), num_stages=2, stem="cifar"
    )
    return PCConfig(
        image_size=image_size,
        encoder=encoder,
        num_blocks=1,
        num_heads=2,
        pos_conv_channels=4,
        pos_hidden=pos_hidden,
        n_place=n_place,
    )


def cpu_config(
    image_size: int = 32, n_place: int = 900, pos_hidden: int = 128
) -> PCConfig:
    """The CPU reduced-size model: the paper's architecture narrowed (one block per
    stage, 32/64 channels; a ``4 x 4 x 64`` latent for 32 x 32 frames)."""
    encoder = resnet.ResNetConfig(stages=(1, 1), widths=(32, 64), num_stages=2)
    return PCConfig(
        image_size=image_size,
        encoder=encoder,
        pos_conv_channels=16,
        pos_hidden=pos_hidden,
        n_place=n_place,
    )
