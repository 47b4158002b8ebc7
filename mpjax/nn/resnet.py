"""ResNet-18 family encoder and its mirrored transposed-convolution decoder.

Batch-native on ``[N, H, W, C]`` images (BatchNorm statistics are taken over the batch;
to keep time steps apart, vmap over a time axis at the call site).

The default configuration is the reference predictive coder of Gornet & Thomson (2024),
which the paper follows: the torchvision ResNet-18 stem (7x7/2 conv, BN, ReLU, 3x3/2
max-pool) and the first ``num_stages=2`` stages, so a ``64 x 64 x 3`` frame becomes a
``8 x 8 x 128`` latent map (``128 x 8 x 8`` in PyTorch's layout). ``num_stages=4`` is
the full ResNet-18 trunk (``2 x 2 x 512`` for 64 x 64). ``stem="cifar"`` (3x3/1 conv, no
pool) keeps the resolution for small images.

Parameter names mirror torchvision's ``state_dict`` (``conv1``, ``bn1``,
``layer1/0/conv1``, ``layer1/0/downsample/conv``, ...); see
:mod:`mpjax.nn.torch_compat`.

The decoder mirrors the encoder stage by stage: each stage's blocks in reverse order,
the stage's first (down-sampling) block replaced by an up-sampling block whose second
conv is a 3x3/2 transposed conv (``output_padding=1``) and whose shortcut is a 1x1/2
transposed conv + BN; then the stem in reverse (3x3/2 transposed conv + BN + ReLU for
the max-pool, 7x7/2 transposed conv to ``in_channels`` for the stem conv) and a sigmoid,
so the output is an image in ``[0, 1]`` of the encoder's input size.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mpjax.errors import require
from mpjax.nn import conv, initializers, norm, pool

STEMS = ("imagenet", "cifar")
INITS = ("torchvision", "torch_default")


@dataclasses.dataclass(frozen=True)
class ResNetConfig:
    """Static configuration of the ResNet encoder (and its mirrored decoder).

    Attributes:
        stages: BasicBlocks per stage (ResNet-18: ``(2, 2, 2, 2)``).
        widths: output channels per stage (ResNet-18: ``(64, 128, 256, 512)``); the stem
            has ``widths[0]`` channels.
        num_stages: how many of the stages are used (2: the reference predictive coder's
            ``128 x 8 x 8`` latent for 64 x 64 frames; 4: the full ResNet-18 trunk).
        in_channels: image channels (3 for RGB).
        stem: ``"imagenet"`` (7x7/2 conv + 3x3/2 max-pool: /4) or ``"cifar"``
            (3x3/1 conv, no pool: /1).
        init: ``"torchvision"`` (convs ``kaiming_normal_(fan_out, relu)``, as
            ``torchvision.models.resnet18``) or ``"torch_default"`` (PyTorch's per-layer
            default ``kaiming_uniform_(a=sqrt(5))``).
        zero_init_residual: start each block's last BN scale at 0 (torchvision option).
        bn_momentum: PyTorch BatchNorm momentum.
        bn_eps: BatchNorm epsilon.
    """

    stages: tuple[int, ...] = (2, 2, 2, 2)
    widths: tuple[int, ...] = (64, 128, 256, 512)
    num_stages: int = 2
    in_channels: int = 3
    stem: str = "imagenet"
    init: str = "torchvision"
    zero_init_residual: bool = False
    bn_momentum: float = 0.1
    bn_eps: float = 1e-5

    def __post_init__(self):
        require(
            len(self.stages) == len(self.widths),
            f"stages {self.stages} and widths {self.widths} must have equal length",
        )
        require(
            1 <= self.num_stages <= len(self.stages),
            f"num_stages must be in 1..{len(self.stages)}, got {self.num_stages}",
        )
        require(
            all(int(b) >= 1 for b in self.stages),
            f"every stage needs >= 1 block, got stages={self.stages}",
        )
        require(
            all(int(w) >= 1 for w in self.widths),
            f"widths must be positive, got {self.widths}",
        )
        require(
            self.in_channels >= 1, f"in_channels must be >= 1, got {self.in_channels}"
        )
        require(self.stem in STEMS, f"stem must be one of {STEMS}, got {self.stem!r}")
        require(self.init in INITS, f"init must be one of {INITS}, got {self.init!r}")
        require(
            0.0 <= self.bn_momentum <= 1.0,
            f"bn_momentum must be in [0, 1], got {self.bn_momentum}",
        )
        require(self.bn_eps > 0, f"bn_eps must be > 0, got {self.bn_eps}")

    @property
    def latent_channels(self) -> int:
        """Channels of the encoder output."""
        return self.widths[self.num_stages - 1]

    @property
    def downsampling(self) -> int:
        """Total spatial down-sampling factor of the encoder."""
        stem = 4 if self.stem == "imagenet" else 1
        return stem * 2 ** (self.num_stages - 1)


def latent_shape(cfg: ResNetConfig, height: int, width: int) -> tuple[int, int, int]:
    """Encoder output ``(H', W', C')`` for a ``height x width`` image.

    Raises:
        UserError: if the image size is not divisible by ``cfg.downsampling`` (the
            decoder could not mirror the shape exactly).
    """
    factor = cfg.downsampling
    require(
        height % factor == 0 and width % factor == 0 and height > 0 and width > 0,
        f"image size {height}x{width} must be a positive multiple of {factor} for "
        f"stem={cfg.stem!r}, num_stages={cfg.num_stages}",
    )
    return height // factor, width // factor, cfg.latent_channels


def _conv_spec(cfg: ResNetConfig, cin: int, cout: int, k: int) -> dict:
    init = "kaiming_normal_fan_out" if cfg.init == "torchvision" else "torch_default"
    return conv.conv2d_spec(cin, cout, k, bias=False, init=init)


def _tconv_spec(
    cfg: ResNetConfig, cin: int, cout: int, k: int, bias: bool = False
) -> dict:
    init = "kaiming_normal_fan_out" if cfg.init == "torchvision" else "torch_default"
    return conv.conv_transpose2d_spec(cin, cout, k, bias=bias, init=init)


def _bn_init(channels: int, zero_scale: bool = False):
    params, state = norm.batch_norm_init(channels)
    if zero_scale:
        params = {**params, "scale": jnp.zeros_like(params["scale"])}
    return params, state


def _bn(params, state, x, cfg: ResNetConfig, train: bool):
    return norm.batch_norm(
        params,
        state,
        x,
        train,
        momentum=cfg.bn_momentum,
        eps=cfg.bn_eps,
    )


def _tconv(params, x, cfg: ResNetConfig, padding: int):
    """A stride-2 transposed conv with ``output_padding=1`` (``H -> 2H``)."""
    return conv.conv_transpose2d(
        params,
        x,
        stride=2,
        padding=padding,
        output_padding=1,
    )


# --------------------------------------------------------------------------------------
# BasicBlock
# --------------------------------------------------------------------------------------


def basic_block_spec(
    cfg: ResNetConfig, in_channels: int, out_channels: int, stride: int
) -> tuple[dict, dict]:
    """:func:`basic_block_init` with deferred ``initializers.Init`` leaves."""
    params, state = {}, {}
    params["conv1"] = _conv_spec(cfg, in_channels, out_channels, 3)
    params["bn1"], state["bn1"] = _bn_init(out_channels)
    params["conv2"] = _conv_spec(cfg, out_channels, out_channels, 3)
    params["bn2"], state["bn2"] = _bn_init(out_channels, cfg.zero_init_residual)
    if stride != 1 or in_channels != out_channels:
        bn_params, bn_state = _bn_init(out_channels)
        params["downsample"] = {
            "conv": _conv_spec(cfg, in_channels, out_channels, 1),
            "bn": bn_params,
        }
        state["downsample"] = {"bn": bn_state}
    return params, state


def basic_block_init(
    key: jax.Array, cfg: ResNetConfig, in_channels: int, out_channels: int, stride: int
) -> tuple[dict, dict]:
    """BasicBlock ``conv3x3(stride)-BN-ReLU-conv3x3-BN (+ shortcut) -ReLU``.

    The shortcut is a 1x1 conv(stride) + BN (``"downsample"``) when the stride is not 1
    or the channel count changes, else the identity.

    Returns:
        ``(params, state)``.
    """
    params, state = basic_block_spec(cfg, in_channels, out_channels, stride)
    return initializers.materialize(key, params), state


def basic_block_apply(
    params: dict, state: dict, x: jax.Array, cfg: ResNetConfig, stride: int, train: bool
) -> tuple[jax.Array, dict]:
    """Applies a BasicBlock to ``x: [N, H, W, C_in]``.

    Returns:
        ``(y [N, H / stride, W / stride, C_out], new_state)``.
    """
    new_state = {}
    h = conv.conv2d(params["conv1"], x, stride=stride, padding=1)
    h, new_state["bn1"] = _bn(params["bn1"], state["bn1"], h, cfg, train)
    h = jax.nn.relu(h)
    h = conv.conv2d(params["conv2"], h, stride=1, padding=1)
    h, new_state["bn2"] = _bn(params["bn2"], state["bn2"], h, cfg, train)
    if "downsample" in params:
        shortcut = conv.conv2d(
            params["downsample"]["conv"], x, stride=stride, padding=0
        )
        shortcut, bn_state = _bn(
            params["downsample"]["bn"], state["downsample"]["bn"], shortcut, cfg, train
        )
        new_state["downsample"] = {"bn": bn_state}
    else:
        shortcut = x
    return jax.nn.relu(h + shortcut), new_state


def _stage_plan(cfg: ResNetConfig) -> list[tuple[str, int, int, int, int]]:
    """``(name, block, in_channels, out_channels, stride)`` for every encoder block."""
    plan = []
    in_channels = cfg.widths[0]
    for stage in range(cfg.num_stages):
        out_channels = cfg.widths[stage]
        for block in range(cfg.stages[stage]):
            stride = 2 if (block == 0 and stage > 0) else 1
            plan.append((f"layer{stage + 1}", block, in_channels, out_channels, stride))
            in_channels = out_channels
    return plan


# --------------------------------------------------------------------------------------
# Encoder
# --------------------------------------------------------------------------------------


def init(key: jax.Array, cfg: ResNetConfig) -> tuple[dict, dict]:
    """Initialises the encoder (all random leaves from one flat draw per distribution,
    see :func:`mpjax.nn.initializers.materialize`).

    Returns:
        ``(params, state)``: params
        ``{"conv1", "bn1", "layer1": {"0": block, ...}, ...}`` and the matching
        BatchNorm running statistics.
    """
    params, state = spec(cfg)
    return initializers.materialize(key, params), state


def spec(cfg: ResNetConfig) -> tuple[dict, dict]:
    """:func:`init` with deferred ``initializers.Init`` leaves: compose it
    into a larger model's spec tree and call ``initializers.materialize`` once."""
    stem_kernel = 7 if cfg.stem == "imagenet" else 3
    params = {"conv1": _conv_spec(cfg, cfg.in_channels, cfg.widths[0], stem_kernel)}
    state = {}
    params["bn1"], state["bn1"] = _bn_init(cfg.widths[0])
    for name, block, cin, cout, stride in _stage_plan(cfg):
        block_params, block_state = basic_block_spec(cfg, cin, cout, stride)
        params.setdefault(name, {})[str(block)] = block_params
        state.setdefault(name, {})[str(block)] = block_state
    return params, state


def apply(
    params: dict, state: dict, x: jax.Array, cfg: ResNetConfig, train: bool
) -> tuple[jax.Array, dict]:
    """Encodes images.

    Args:
        params, state: from :func:`init`.
        x: ``[N, H, W, in_channels]`` images (any float range; the paper uses
            ``[0, 1]``), ``H, W`` multiples of ``cfg.downsampling``.
        cfg: the static configuration.
        train: BatchNorm mode (Python bool): batch statistics + updated running stats,
            or running stats.

    Returns:
        ``(latent [N, H / f, W / f, cfg.latent_channels], new_state)`` with
        ``f = cfg.downsampling``.
    """
    require(
        x.ndim == 4 and x.shape[-1] == cfg.in_channels,
        f"resnet input must be [N, H, W, {cfg.in_channels}], got shape {x.shape}",
    )
    latent_shape(cfg, x.shape[1], x.shape[2])
    new_state = {}
    if cfg.stem == "imagenet":
        h = conv.conv2d(params["conv1"], x, stride=2, padding=3)
    else:
        h = conv.conv2d(params["conv1"], x, stride=1, padding=1)
    h, new_state["bn1"] = _bn(params["bn1"], state["bn1"], h, cfg, train)
    h = jax.nn.relu(h)
    if cfg.stem == "imagenet":
        h = pool.max_pool(h, 3, stride=2, padding=1)
    for name, block, _, _, stride in _stage_plan(cfg):
        h, block_state = basic_block_apply(
            params[name][str(block)], state[name][str(block)], h, cfg, stride, train
        )
        new_state.setdefault(name, {})[str(block)] = block_state
    return h, new_state


# --------------------------------------------------------------------------------------
# Mirrored decoder
# --------------------------------------------------------------------------------------


def up_block_spec(
    cfg: ResNetConfig, in_channels: int, out_channels: int, stride: int
) -> tuple[dict, dict]:
    """:func:`up_block_init` with deferred ``initializers.Init`` leaves."""
    require(stride in (1, 2), f"up-block stride must be 1 or 2, got {stride}")
    params, state = {}, {}
    params["conv1"] = _conv_spec(cfg, in_channels, in_channels, 3)
    params["bn1"], state["bn1"] = _bn_init(in_channels)
    if stride == 2:
        params["conv2"] = _tconv_spec(cfg, in_channels, out_channels, 3)
    else:
        params["conv2"] = _conv_spec(cfg, in_channels, out_channels, 3)
    params["bn2"], state["bn2"] = _bn_init(out_channels, cfg.zero_init_residual)
    if stride != 1 or in_channels != out_channels:
        bn_params, bn_state = _bn_init(out_channels)
        projection = (
            _tconv_spec(cfg, in_channels, out_channels, 1)
            if stride == 2
            else _conv_spec(cfg, in_channels, out_channels, 1)
        )
        params["upsample"] = {"conv": projection, "bn": bn_params}
        state["upsample"] = {"bn": bn_state}
    return params, state


def up_block_init(
    key: jax.Array, cfg: ResNetConfig, in_channels: int, out_channels: int, stride: int
) -> tuple[dict, dict]:
    """Mirror of a BasicBlock: ``conv3x3-BN-ReLU-[tconv3x3(stride) | conv3x3]-BN
    (+ shortcut) -ReLU``.

    With ``stride == 2`` the second conv is a 3x3/2 transposed conv with
    ``output_padding=1`` (``H -> 2H``) and the shortcut a 1x1/2 transposed conv + BN
    (``"upsample"``); a 1x1 conv + BN shortcut is used when only the width changes.

    Returns:
        ``(params, state)``.
    """
    params, state = up_block_spec(cfg, in_channels, out_channels, stride)
    return initializers.materialize(key, params), state


def up_block_apply(
    params: dict, state: dict, x: jax.Array, cfg: ResNetConfig, stride: int, train: bool
) -> tuple[jax.Array, dict]:
    """Applies an up-block to ``x: [N, H, W, C_in]``.

    Returns:
        ``(y [N, H * stride, W * stride, C_out], new_state)``.
    """
    new_state = {}
    h = conv.conv2d(params["conv1"], x, stride=1, padding=1)
    h, new_state["bn1"] = _bn(params["bn1"], state["bn1"], h, cfg, train)
    h = jax.nn.relu(h)
    if stride == 2:
        h = _tconv(params["conv2"], h, cfg, padding=1)
    else:
        h = conv.conv2d(params["conv2"], h, stride=1, padding=1)
    h, new_state["bn2"] = _bn(params["bn2"], state["bn2"], h, cfg, train)
    if "upsample" in params:
        if stride == 2:
            shortcut = _tconv(params["upsample"]["conv"], x, cfg, padding=0)
        else:
            shortcut = conv.conv2d(params["upsample"]["conv"], x, stride=1, padding=0)
        shortcut, bn_state = _bn(
            params["upsample"]["bn"], state["upsample"]["bn"], shortcut, cfg, train
        )
        new_state["upsample"] = {"bn": bn_state}
    else:
        shortcut = x
    return jax.nn.relu(h + shortcut), new_state


def _decoder_plan(cfg: ResNetConfig) -> list[tuple[str, int, int, int, int]]:
    """``(name, block, in_channels, out_channels, stride)`` for every decoder block, in
    application order: the encoder's blocks reversed, channels and strides swapped."""
    plan = []
    for name, block, cin, cout, stride in reversed(_stage_plan(cfg)):
        plan.append((name, block, cout, cin, stride))
    return plan


def decoder_init(key: jax.Array, cfg: ResNetConfig) -> tuple[dict, dict]:
    """Initialises the decoder mirroring the encoder of ``cfg`` (one flat draw per
    distribution, see :func:`mpjax.nn.initializers.materialize`).

    Returns:
        ``(params, state)`` with keys ``"layer{num_stages}" ... "layer1"`` (up-blocks),
        ``"unpool"`` (``{"conv", "bn"}``, imagenet stem only) and ``"head"`` (the output
        transposed conv, with bias).
    """
    params, state = decoder_spec(cfg)
    return initializers.materialize(key, params), state


def decoder_spec(cfg: ResNetConfig) -> tuple[dict, dict]:
    """:func:`decoder_init` with deferred ``initializers.Init`` leaves."""
    params, state = {}, {}
    for name, block, cin, cout, stride in _decoder_plan(cfg):
        block_params, block_state = up_block_spec(cfg, cin, cout, stride)
        params.setdefault(name, {})[str(block)] = block_params
        state.setdefault(name, {})[str(block)] = block_state
    stem_width = cfg.widths[0]
    if cfg.stem == "imagenet":
        bn_params, bn_state = _bn_init(stem_width)
        params["unpool"] = {
            "conv": _tconv_spec(cfg, stem_width, stem_width, 3),
            "bn": bn_params,
        }
        state["unpool"] = {"bn": bn_state}
        params["head"] = _tconv_spec(cfg, stem_width, cfg.in_channels, 7, bias=True)
    else:
        params["head"] = _conv_spec(cfg, stem_width, cfg.in_channels, 3)
        params["head"]["b"] = jnp.zeros((cfg.in_channels,), jnp.float32)
    return params, state


def decoder_apply(
    params: dict,
    state: dict,
    latent: jax.Array,
    cfg: ResNetConfig,
    train: bool,
    logits: bool = False,
) -> tuple[jax.Array, dict]:
    """Decodes a latent map back to an image.

    Args:
        params, state: from :func:`decoder_init`.
        latent: ``[N, h, w, cfg.latent_channels]``.
        cfg: the encoder's static configuration.
        train: BatchNorm mode (Python bool).
        logits: return pre-sigmoid values instead of the ``[0, 1]`` image.

    Returns:
        ``(image [N, h * f, w * f, cfg.in_channels], new_state)``, ``f =
        cfg.downsampling``, in ``[0, 1]`` unless ``logits``.
    """
    require(
        latent.ndim == 4 and latent.shape[-1] == cfg.latent_channels,
        f"decoder input must be [N, h, w, {cfg.latent_channels}], got {latent.shape}",
    )
    new_state = {}
    h = latent
    for name, block, _, _, stride in _decoder_plan(cfg):
        h, block_state = up_block_apply(
            params[name][str(block)], state[name][str(block)], h, cfg, stride, train
        )
        new_state.setdefault(name, {})[str(block)] = block_state
    if cfg.stem == "imagenet":
        h = _tconv(params["unpool"]["conv"], h, cfg, padding=1)
        h, bn_state = _bn(params["unpool"]["bn"], state["unpool"]["bn"], h, cfg, train)
        new_state["unpool"] = {"bn": bn_state}
        h = jax.nn.relu(h)
        h = _tconv(params["head"], h, cfg, padding=3)
    else:
        h = conv.conv2d(params["head"], h, stride=1, padding=1)
    return (h if logits else jax.nn.sigmoid(h)), new_state
