"""Neural-network building blocks: pure ``init``/``apply`` functions over dict pytrees.

Conventions: images are batch-native NHWC ``[N, H, W, C]``; convolution kernels are HWIO
``[kh, kw, in, out]`` (transposed convolutions too, ``in`` the channels read); dense
weights are ``[in, out]``. Parameters are nested dicts of arrays; BatchNorm running
statistics live in a separate ``state`` tree. Initialisers reproduce PyTorch's defaults,
so weights convert 1:1 (:mod:`mpjax.nn.torch_compat`). Static layer settings (stride,
padding, window) are Python ints/strings.

- :mod:`mpjax.nn.initializers`  PyTorch-default inits, deferred ``Init`` leaves and
  ``materialize`` (one flat RNG draw per distribution for a whole spec tree).
- :mod:`mpjax.nn.dense`  ``torch.nn.Linear``.
- :mod:`mpjax.nn.conv`  ``conv2d`` and ``conv_transpose2d`` (PyTorch semantics).
- :mod:`mpjax.nn.pool`  max, average, global-average and adaptive-average pooling.
- :mod:`mpjax.nn.norm`  BatchNorm (running statistics, optional cross-device sync) and
  LayerNorm.
- :mod:`mpjax.nn.shapes`  ``channels_last`` broadcasting and int-or-pair arguments.
- :mod:`mpjax.nn.resnet`  BasicBlock, ResNet-18 family encoder (``ResNetConfig``) and
  its mirrored transposed-convolution decoder.
- :mod:`mpjax.nn.attention`  multi-head self-attention and a pre-LN transformer for ONE
  sequence ``[T, D]`` (vmap over the batch), causal mask, positional encodings.
- :mod:`mpjax.nn.torch_compat`  conversion to/from PyTorch ``state_dict`` arrays (NumPy
  only; torch is not imported).
PyTorch modules of the same architectures, for tests and benchmarks, live outside the
library in ``benchmarks/_torch_reference.py``.
"""

from mpjax.nn import (
    attention,
    conv,
    dense,
    initializers,
    norm,
    pool,
    resnet,
    shapes,
    torch_compat,
)

__all__ = [
    "attention",
    "conv",
    "dense",
    "initializers",
    "norm",
    "pool",
    "resnet",
    "shapes",
    "torch_compat",
]
