"""Float64 NumPy reference definitions of the layers (explicit loops) for the tests."""

import numpy as np


def conv2d(x, w, b, stride, pad, dilation=1):
    """Cross-correlation by explicit loops over output pixels (im2col per pixel)."""
    n, h, wd, _ = x.shape
    kh, kw, _, cout = w.shape
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    oh = (h + 2 * pad - dilation * (kh - 1) - 1) // stride + 1
    ow = (wd + 2 * pad - dilation * (kw - 1) - 1) // stride + 1
    y = np.zeros((n, oh, ow, cout))
    for i in range(oh):
        for j in range(ow):
            rows = i * stride + dilation * np.arange(kh)
            cols = j * stride + dilation * np.arange(kw)
            patch = xp[:, rows][:, :, cols]  # [N, kh, kw, cin]
            y[:, i, j] = np.tensordot(patch, w, axes=([1, 2, 3], [0, 1, 2]))
    return y + (0 if b is None else b)


def conv_transpose2d(x, w, b, stride, pad, output_padding, dilation=1):
    """Scatter definition: y[i*s + k*d - p] += x[i] * w[k]."""
    n, h, wd, _ = x.shape
    kh, kw, _, cout = w.shape
    oh = (h - 1) * stride - 2 * pad + dilation * (kh - 1) + output_padding + 1
    ow = (wd - 1) * stride - 2 * pad + dilation * (kw - 1) + output_padding + 1
    y = np.zeros((n, oh, ow, cout))
    for i in range(h):
        for j in range(wd):
            for a in range(kh):
                for c in range(kw):
                    r = i * stride + a * dilation - pad
                    q = j * stride + c * dilation - pad
                    if 0 <= r < oh and 0 <= q < ow:
                        y[:, r, q] += x[:, i, j] @ w[a, c]
    return y + (0 if b is None else b)


def batch_norm_train(x, scale, bias, eps=1e-5):
    """Normalises over all axes but the last with the biased batch variance."""
    axes = tuple(range(x.ndim - 1))
    mean, var = x.mean(axis=axes), x.var(axis=axes)
    return (x - mean) / np.sqrt(var + eps) * scale + bias, mean, var


def batch_norm_eval(x, scale, bias, mean, var, eps=1e-5):
    return (x - mean) / np.sqrt(var + eps) * scale + bias


def max_pool(x, k, s, p):
    n, h, w, c = x.shape
    xp = np.pad(x, ((0, 0), (p, p), (p, p), (0, 0)), constant_values=-np.inf)
    oh, ow = (h + 2 * p - k) // s + 1, (w + 2 * p - k) // s + 1
    out = np.zeros((n, oh, ow, c))
    for i in range(oh):
        for j in range(ow):
            out[:, i, j] = xp[:, i * s : i * s + k, j * s : j * s + k].max(axis=(1, 2))
    return out


def layer_norm(x, scale, bias, eps=1e-5):
    mean, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
    return (x - mean) / np.sqrt(var + eps) * scale + bias


def mha(x, w_in, b_in, w_out, b_out, num_heads, allowed=None):
    """Multi-head attention by explicit per-head loops; ``allowed[t, s]`` bool."""
    length, dim = x.shape
    d = dim // num_heads
    qkv = x @ w_in + b_in
    q, k, v = qkv[:, :dim], qkv[:, dim : 2 * dim], qkv[:, 2 * dim :]
    out = np.zeros((length, dim))
    for h in range(num_heads):
        sl = slice(h * d, (h + 1) * d)
        for t in range(length):
            scores = np.array([q[t, sl] @ k[s, sl] / np.sqrt(d) for s in range(length)])
            ok = np.ones(length, bool) if allowed is None else allowed[t]
            if not ok.any():
                continue
            e = np.where(ok, np.exp(scores - scores[ok].max()), 0.0)
            weights = e / e.sum()
            out[t, sl] = weights @ v[:, sl]
    return out @ w_out + b_out


def _bn_train(params, x):
    return batch_norm_train(x, params["scale"], params["bias"])[0]


def basic_block(params, x, stride):
    """Train-mode BasicBlock: conv-BN-ReLU-conv-BN + shortcut, ReLU."""
    h = conv2d(x, params["conv1"]["w"], None, stride, 1)
    h = np.maximum(_bn_train(params["bn1"], h), 0)
    h = _bn_train(params["bn2"], conv2d(h, params["conv2"]["w"], None, 1, 1))
    if "downsample" in params:
        short = conv2d(x, params["downsample"]["conv"]["w"], None, stride, 0)
        short = _bn_train(params["downsample"]["bn"], short)
    else:
        short = x
    return np.maximum(h + short, 0)


def up_block(params, x, stride):
    """Train-mode decoder block: conv-BN-ReLU-(tconv|conv)-BN + shortcut, ReLU."""
    h = conv2d(x, params["conv1"]["w"], None, 1, 1)
    h = np.maximum(_bn_train(params["bn1"], h), 0)
    if stride == 2:
        h = conv_transpose2d(h, params["conv2"]["w"], None, 2, 1, 1)
    else:
        h = conv2d(h, params["conv2"]["w"], None, 1, 1)
    h = _bn_train(params["bn2"], h)
    if "upsample" in params:
        w = params["upsample"]["conv"]["w"]
        short = (
            conv_transpose2d(x, w, None, 2, 0, 1)
            if stride == 2
            else conv2d(x, w, None, 1, 0)
        )
        short = _bn_train(params["upsample"]["bn"], short)
    else:
        short = x
    return np.maximum(h + short, 0)


def resnet_encoder(params, x, stages):
    """Train-mode ImageNet-stem ResNet with ``stages[i]`` blocks per stage."""
    h = conv2d(x, params["conv1"]["w"], None, 2, 3)
    h = np.maximum(_bn_train(params["bn1"], h), 0)
    h = max_pool(h, 3, 2, 1)
    for stage, blocks in enumerate(stages):
        for block in range(blocks):
            stride = 2 if (block == 0 and stage > 0) else 1
            h = basic_block(params[f"layer{stage + 1}"][str(block)], h, stride)
    return h


def resnet_decoder(params, z, stages):
    """Train-mode mirrored decoder of :func:`resnet_encoder`, sigmoid output."""
    h = z
    for stage in reversed(range(len(stages))):
        for block in reversed(range(stages[stage])):
            stride = 2 if (block == 0 and stage > 0) else 1
            h = up_block(params[f"layer{stage + 1}"][str(block)], h, stride)
    h = conv_transpose2d(h, params["unpool"]["conv"]["w"], None, 2, 1, 1)
    h = np.maximum(_bn_train(params["unpool"]["bn"], h), 0)
    h = conv_transpose2d(h, params["head"]["w"], params["head"]["b"], 2, 3, 1)
    return 1 / (1 + np.exp(-h))


def max_pool_grad(x, cotangent, k, s, p):
    """Cotangent routed to each window's first (row-major) maximum, as PyTorch."""
    n, h, w, c = x.shape
    xp = np.pad(x, ((0, 0), (p, p), (p, p), (0, 0)), constant_values=-np.inf)
    grad = np.zeros_like(xp)
    for i in range(cotangent.shape[1]):
        for j in range(cotangent.shape[2]):
            window = xp[:, i * s : i * s + k, j * s : j * s + k].reshape(n, k * k, c)
            first = window.argmax(axis=1)  # argmax returns the first maximum
            rows, cols = i * s + first // k, j * s + first % k
            for b in range(n):
                grad[b, rows[b], cols[b], np.arange(c)] += cotangent[b, i, j]
    return grad[:, p : p + h, p : p + w]
