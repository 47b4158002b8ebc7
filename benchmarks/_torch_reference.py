"""PyTorch reference modules of the same architectures (tests and benchmarks only).

Imported as ``benchmarks._torch_reference`` (the scripts run as
``python -m benchmarks.NAME`` from the repository root, where the tests run too).
Imports ``torch`` at module import (``pip install ".[bench]"``); no module of the
``mpjax`` package imports torch. The modules' state-dict keys are what
:mod:`mpjax.nn.torch_compat` produces, so

    sd = torch_compat.to_state_dict(params, state)
    model.load_state_dict({k: torch.from_numpy(v) for k, v in sd.items()}, strict=False)

loads our weights 1:1 (``strict=False`` only because of ``num_batches_tracked``).

- :class:`ResNetEncoder` / :class:`ResNetDecoder`: the same graphs as
  :func:`mpjax.nn.resnet.apply` / :func:`mpjax.nn.resnet.decoder_apply`, NCHW.
- :class:`Transformer`: :func:`mpjax.nn.attention.transformer_apply` for ``[B, T, D]``
  using ``torch.nn.MultiheadAttention``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from mpjax.nn.attention import TransformerConfig, sinusoidal_encoding
from mpjax.nn.resnet import ResNetConfig, _decoder_plan, _stage_plan


def _bn(channels: int, cfg: ResNetConfig) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(channels, eps=cfg.bn_eps, momentum=cfg.bn_momentum)


class BasicBlock(nn.Module):
    """torchvision's BasicBlock (``downsample`` = Sequential(conv1x1, BN))."""

    def __init__(self, cfg: ResNetConfig, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = _bn(cout, cfg)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = _bn(cout, cfg)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, 0, bias=False), _bn(cout, cfg)
            )

    def forward(self, x):
        h = torch.relu(self.bn1(self.conv1(x)))
        h = self.bn2(self.conv2(h))
        shortcut = x if self.downsample is None else self.downsample(x)
        return torch.relu(h + shortcut)


class UpBlock(nn.Module):
    """Mirror of :class:`BasicBlock` (``mpjax.nn.resnet.up_block_apply``)."""

    def __init__(self, cfg: ResNetConfig, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cin, 3, 1, 1, bias=False)
        self.bn1 = _bn(cin, cfg)
        if stride == 2:
            self.conv2 = nn.ConvTranspose2d(
                cin, cout, 3, 2, 1, output_padding=1, bias=False
            )
        else:
            self.conv2 = nn.Conv2d(cin, cout, 3, 1, 1, bias=False)
        self.bn2 = _bn(cout, cfg)
        self.upsample = None
        if stride != 1 or cin != cout:
            conv = (
                nn.ConvTranspose2d(cin, cout, 1, 2, 0, output_padding=1, bias=False)
                if stride == 2
                else nn.Conv2d(cin, cout, 1, 1, 0, bias=False)
            )
            self.upsample = nn.Sequential(conv, _bn(cout, cfg))

    def forward(self, x):
        h = torch.relu(self.bn1(self.conv1(x)))
        h = self.bn2(self.conv2(h))
        shortcut = x if self.upsample is None else self.upsample(x)
        return torch.relu(h + shortcut)


class ResNetEncoder(nn.Module):
    """``mpjax.nn.resnet.apply`` in PyTorch: ``[N, C, H, W] -> [N, C', H/f, W/f]``."""

    def __init__(self, cfg: ResNetConfig):
        super().__init__()
        self.cfg = cfg
        stem_kernel, stem_stride, stem_pad = (
            (7, 2, 3) if cfg.stem == "imagenet" else (3, 1, 1)
        )
        self.conv1 = nn.Conv2d(
            cfg.in_channels,
            cfg.widths[0],
            stem_kernel,
            stem_stride,
            stem_pad,
            bias=False,
        )
        self.bn1 = _bn(cfg.widths[0], cfg)
        self.pool = nn.MaxPool2d(3, 2, 1) if cfg.stem == "imagenet" else nn.Identity()
        self.plan = _stage_plan(cfg)
        layers = {}
        for name, _, cin, cout, stride in self.plan:
            layers.setdefault(name, []).append(BasicBlock(cfg, cin, cout, stride))
        for name, blocks in layers.items():
            setattr(self, name, nn.Sequential(*blocks))
        self.layer_names = list(layers)

    def forward(self, x):
        h = self.pool(torch.relu(self.bn1(self.conv1(x))))
        for name in self.layer_names:
            h = getattr(self, name)(h)
        return h


class _Indexed(nn.Module):
    """A container whose children are named ``"0"``, ``"1"``, ... but run in a given
    order (the decoder runs a stage's blocks last-to-first)."""

    def __init__(self, blocks: dict[int, nn.Module], order: list[int]):
        super().__init__()
        for index, block in blocks.items():
            self.add_module(str(index), block)
        self.order = order

    def forward(self, x):
        for index in self.order:
            x = getattr(self, str(index))(x)
        return x


class ResNetDecoder(nn.Module):
    """``mpjax.nn.resnet.decoder_apply`` in PyTorch: latent -> ``[N, C, H, W]``."""

    def __init__(self, cfg: ResNetConfig, logits: bool = False):
        super().__init__()
        self.cfg, self.logits = cfg, logits
        stages: dict[str, dict[int, nn.Module]] = {}
        orders: dict[str, list[int]] = {}
        for name, block, cin, cout, stride in _decoder_plan(cfg):
            stages.setdefault(name, {})[block] = UpBlock(cfg, cin, cout, stride)
            orders.setdefault(name, []).append(block)
        for name in stages:
            setattr(self, name, _Indexed(stages[name], orders[name]))
        self.stage_names = list(stages)
        width = cfg.widths[0]
        if cfg.stem == "imagenet":
            self.unpool = nn.Sequential(
                nn.ConvTranspose2d(width, width, 3, 2, 1, output_padding=1, bias=False),
                _bn(width, cfg),
            )
            self.head = nn.ConvTranspose2d(
                width, cfg.in_channels, 7, 2, 3, output_padding=1
            )
        else:
            self.unpool = None
            self.head = nn.Conv2d(width, cfg.in_channels, 3, 1, 1)

    def forward(self, z):
        h = z
        for name in self.stage_names:
            h = getattr(self, name)(h)
        if self.unpool is not None:
            h = torch.relu(self.unpool(h))
        h = self.head(h)
        return h if self.logits else torch.sigmoid(h)


class TransformerBlock(nn.Module):
    """Pre-LN block: ``x + MHA(LN(x))``, ``x + fc2(GELU(fc1(LN(x))))``."""

    def __init__(self, cfg: TransformerConfig):
        super().__init__()
        self.cfg = cfg
        self.ln1 = nn.LayerNorm(cfg.dim, eps=cfg.ln_eps)
        self.attn = nn.MultiheadAttention(cfg.dim, cfg.num_heads, batch_first=True)
        if cfg.mlp_hidden > 0:
            self.ln2 = nn.LayerNorm(cfg.dim, eps=cfg.ln_eps)
            self.fc1 = nn.Linear(cfg.dim, cfg.mlp_hidden)
            self.fc2 = nn.Linear(cfg.mlp_hidden, cfg.dim)

    def forward(self, x, mask=None):
        h = self.ln1(x)
        x = x + self.attn(h, h, h, attn_mask=mask, need_weights=False)[0]
        if self.cfg.mlp_hidden > 0:
            x = x + self.fc2(nn.functional.gelu(self.fc1(self.ln2(x))))
        return x


class Transformer(nn.Module):
    """``mpjax.nn.attention.transformer_apply`` in PyTorch for ``[B, T, D]``."""

    def __init__(self, cfg: TransformerConfig):
        super().__init__()
        self.cfg = cfg
        self.blocks = nn.ModuleList(
            [TransformerBlock(cfg) for _ in range(cfg.num_layers)]
        )
        self.ln_f = nn.LayerNorm(cfg.dim, eps=cfg.ln_eps) if cfg.final_norm else None
        if cfg.pos_encoding == "learned":
            self.pos = nn.Parameter(0.02 * torch.randn(cfg.max_len, cfg.dim))

    def forward(self, x):
        length = x.shape[1]
        if self.cfg.pos_encoding == "sinusoidal":
            table = np.array(sinusoidal_encoding(length, self.cfg.dim), copy=True)
            x = x + torch.from_numpy(table).to(x)
        elif self.cfg.pos_encoding == "learned":
            x = x + self.pos[:length]
        mask = None
        if self.cfg.causal:
            # True = NOT allowed (PyTorch's boolean attn_mask convention).
            mask = torch.triu(
                torch.ones(length, length, dtype=torch.bool, device=x.device),
                diagonal=1,
            )
        for block in self.blocks:
            x = block(x, mask)
        return x if self.ln_f is None else self.ln_f(x)
