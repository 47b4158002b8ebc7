"""Benchmark: ResNet encoder + mirrored decoder training step, JAX vs PyTorch.

The predictive coder's convolutional part (``mpjax.nn.resnet``, default config: stem
+ two stages, 64 x 64 RGB -> 8 x 8 x 128 -> 64 x 64) on the paper's batch of 16
windows x 10 frames = 160 frames: one step = forward (BatchNorm in train mode),
reconstruction MSE, backward and an SGD update. The baseline is the PyTorch reference
of the same architecture (``benchmarks/_torch_reference.py``) loaded with the same
weights, in the same run on the same device.

    python -m benchmarks.nn_resnet                       # 160 frames, 64 x 64, float32
    python -m benchmarks.nn_resnet --num-stages 4        # full ResNet-18 trunk
    python -m benchmarks.nn_resnet --dtype bfloat16      # bf16 activations (both sides)
    python -m benchmarks.nn_resnet --torch-forms all     # every PyTorch form
    python -m benchmarks.nn_resnet --smoke               # seconds on CPU

Prints a markdown table: device, dtype, batch, compile time apart from steady state
(median of ``--repeats`` after ``block_until_ready`` / ``torch.cuda.synchronize``),
ms per step, frames/s and the speed-up over PyTorch, then both first-step losses (same
weights and batch, so they must agree: a check that the baseline is the same model).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time

import numpy as np

from benchmarks import _torch_forms as torch_forms
from benchmarks._timing import compiled_memory_mib, device_line, median_time


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.nn_resnet", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--smoke", action="store_true", help="tiny CPU run")
    parser.add_argument("--batch", type=int, default=160, help="frames per step")
    parser.add_argument("--size", type=int, default=64, help="image side (pixels)")
    parser.add_argument("--num-stages", type=int, default=2, choices=(1, 2, 3, 4))
    parser.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--no-torch", action="store_true", help="skip the baseline")
    torch_forms.add_argument(parser)
    args = parser.parse_args(argv)
    args.torch_forms = torch_forms.parse(args.torch_forms, parser)
    if args.smoke:
        args.batch, args.size, args.repeats = 4, 16, 2
    if args.batch < 2:
        parser.error(f"--batch must be >= 2 (BatchNorm), got {args.batch}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    return args


def bench_jax(cfg, images, dtype, repeats, lr=0.01):
    import jax
    import jax.numpy as jnp

    from mpjax.nn import resnet

    key_enc, key_dec = jax.random.split(jax.random.key(0))
    enc = resnet.init(key_enc, cfg)
    dec = resnet.decoder_init(key_dec, cfg)
    params = {"enc": enc[0], "dec": dec[0]}
    state = {"enc": enc[1], "dec": dec[1]}
    compute_dtype = jnp.dtype(dtype)

    def loss_fn(params, state, x):
        xc = x.astype(compute_dtype)
        z, enc_state = resnet.apply(params["enc"], state["enc"], xc, cfg, train=True)
        image, dec_state = resnet.decoder_apply(
            params["dec"], state["dec"], z, cfg, train=True
        )
        loss = jnp.mean(jnp.square(image.astype(jnp.float32) - x))
        return loss, {"enc": enc_state, "dec": dec_state}

    @functools.partial(jax.jit, donate_argnums=(0, 1))
    def step(params, state, x):
        (loss, state), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, state, x
        )
        params = jax.tree.map(lambda p, g: p - lr * g.astype(p.dtype), params, grads)
        return params, state, loss

    weights = (params_to_numpy(enc), params_to_numpy(dec))  # before donation
    x = jax.device_put(jnp.asarray(images))
    start = time.perf_counter()
    compiled = step.lower(params, state, x).compile()
    compile_s = time.perf_counter() - start
    carry = {"params": params, "state": state}

    def run():
        carry["params"], carry["state"], loss = compiled(
            carry["params"], carry["state"], x
        )
        jax.block_until_ready(loss)
        return loss

    first_loss = float(run())  # warm-up (first execution allocates)
    steady = median_time(run, repeats)
    memory = compiled_memory_mib(compiled)
    return {
        "compile_s": compile_s,
        "step_s": steady,
        "memory_mib": memory,
        "device": str(jax.devices()[0].device_kind),
        "weights": weights,
        "first_loss": first_loss,
    }


def params_to_numpy(tree_pair):
    import jax

    return jax.tree.map(np.asarray, tree_pair)


def bench_torch(cfg, images, dtype, repeats, weights, form="eager", lr=0.01):
    """Times the PyTorch step in ``form`` (:data:`torch_forms.FORMS`)."""
    import torch

    from benchmarks import _torch_reference as torch_reference
    from mpjax.nn import torch_compat

    device = "cuda" if torch.cuda.is_available() else "cpu"
    enc = torch_reference.ResNetEncoder(cfg)
    dec = torch_reference.ResNetDecoder(cfg)
    (enc_p, enc_s), (dec_p, dec_s) = weights
    for module, sd in (
        (enc, torch_compat.to_state_dict(enc_p, enc_s)),
        (
            dec,
            torch_compat.to_state_dict(
                dec_p, dec_s, transposed=torch_compat.resnet_decoder_transposed(cfg)
            ),
        ),
    ):
        module.load_state_dict(
            {k: torch.from_numpy(v) for k, v in sd.items()}, strict=False
        )
    memory_format = torch_forms.prepare(form, device)
    model = torch.nn.Sequential(enc, dec).to(device).train()
    model = model.to(memory_format=memory_format)
    opt = torch.optim.SGD(model.parameters(), lr=lr)
    forward = torch_forms.compile_model(model, form)
    x = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))).to(device)
    x = x.contiguous(memory_format=memory_format)
    autocast = dtype == "bfloat16"

    def sync():
        if device == "cuda":
            torch.cuda.synchronize()

    def run():
        torch_forms.begin_step(form)
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=autocast):
            image = forward(x)
        loss = torch.mean(torch.square(image.float() - x))
        loss.backward()
        opt.step()
        sync()
        return loss

    start = time.perf_counter()
    first_loss = float(run().item())
    first = time.perf_counter() - start
    steady = median_time(run, repeats)
    memory = None
    if device == "cuda":
        memory = torch.cuda.max_memory_allocated() / 2**20
    name = torch.cuda.get_device_name() if device == "cuda" else "cpu"
    return {
        "compile_s": max(first - steady, 0.0),
        "step_s": steady,
        "memory_mib": memory,
        "device": name,
        "first_loss": first_loss,
    }


def main(argv=None) -> int:
    args = parse_args(argv)
    from mpjax.nn import resnet

    cfg = dataclasses.replace(resnet.ResNetConfig(), num_stages=args.num_stages)
    if args.smoke:
        cfg = dataclasses.replace(cfg, widths=(16, 32, 64, 128))
    resnet.latent_shape(cfg, args.size, args.size)
    rng = np.random.default_rng(0)
    images = rng.uniform(0, 1, (args.batch, args.size, args.size, 3)).astype(np.float32)
    ours = bench_jax(cfg, images, args.dtype, args.repeats)
    rows = [("mpjax (jit)", ours)]
    if not args.no_torch:
        try:
            import torch  # noqa: F401
        except ImportError:
            print("torch not installed: baseline skipped (pip install '.[bench]')")
        else:
            for form in args.torch_forms:
                result = bench_torch(
                    cfg, images, args.dtype, args.repeats, ours["weights"], form
                )
                rows.append((torch_forms.label(form), result))
    print(
        f"\nResNet enc+dec train step on {device_line()}: {args.batch} frames of "
        f"{args.size}x{args.size}x3, num_stages={cfg.num_stages}, "
        f"widths={cfg.widths[: cfg.num_stages]}, dtype={args.dtype}, median of "
        f"{args.repeats}{' (smoke)' if args.smoke else ''}\n"
    )
    print(
        "| implementation | device | compile (s) | step (ms) | frames/s | memory (MiB) "
        "| speed-up vs the fastest PyTorch |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    base = min((r["step_s"] for _, r in rows[1:]), default=None)
    for name, r in rows:
        mem = "n/a" if r["memory_mib"] is None else f"{r['memory_mib']:.0f}"
        speed = "n/a" if base is None else f"{base / r['step_s']:.2f}x"
        print(
            f"| {name} | {r['device']} | {r['compile_s']:.2f} | "
            f"{1e3 * r['step_s']:.2f} | {args.batch / r['step_s']:.0f} | {mem} | "
            f"{speed} |"
        )
    # Same weights, same batch: the first-step losses must agree (same architecture).
    losses = ", ".join(f"{name}: {r['first_loss']:.6f}" for name, r in rows)
    print(f"\nfirst-step loss (same weights and batch) - {losses}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
