"""Neural-network building blocks: pure ``init``/``apply`` functions over dict pytrees.

- :mod:`mpjax.nn.layers`  dense, conv2d, conv_transpose2d, pooling, BatchNorm (running
  statistics kept in a separate state tree), LayerNorm, dropout, PyTorch-default inits,
  deferred ``Init`` specs + ``materialize``. Image layers are batch-native NHWC
  ``[N, H, W, C]``; kernels HWIO.
- :mod:`mpjax.nn.resnet`  BasicBlock, ResNet-18 family encoder (``ResNetConfig``) and
  its mirrored transposed-convolution decoder.
- :mod:`mpjax.nn.attention`  multi-head self-attention and a pre-LN transformer for ONE
  sequence ``[T, D]`` (vmap over the batch), causal mask, positional encodings.
- :mod:`mpjax.nn.torch_compat`  conversion to/from PyTorch ``state_dict`` arrays (NumPy
  only; torch is not imported).
- :mod:`mpjax.nn.torch_reference`  PyTorch modules of the same architectures (imports
  torch; tests and benchmarks only, not imported here).
"""

from mpjax.nn import attention, layers, resnet, torch_compat

__all__ = ["attention", "layers", "resnet", "torch_compat"]
