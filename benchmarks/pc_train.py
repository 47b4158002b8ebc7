"""Benchmark: one PC training step (paper recipe), JAX vs a PyTorch reference.

One step = encoder on all B x T frames (BatchNorm in train mode), the causal map
attention S, image decoder on the T - 1 predicted frames, position head (3600 place
cells), ``L_img + lambda KL`` against the oracle place code of the window's true
displacement, backward, SGD with Nesterov momentum + weight decay + OneCycle. The JAX
side is exactly ``mpjax.pc.train.make_train_step`` (oracle constraint, so the target is
computed inside the step from the batch positions). The baseline is a PyTorch model of
the same architecture (``benchmarks/_torch_reference.py`` encoder/decoder loaded with
the same weights, plus the same map attention and position head written below) doing
the same work, in the same run on the same device. Data: random frames/velocities,
fixed across steps (host->device transfer excluded on both sides). The JAX model reads
standardised frames (``mpjax.pc.pixels``, the statistics of the random frames) with a
linear image output, the PyTorch one ``[0, 1]`` frames with a sigmoid output: one
elementwise op apart.

    python -m benchmarks.pc_train                    # batch 16 x 10 frames of 64 x 64
    python -m benchmarks.pc_train --dtype bfloat16   # bf16 activations (both sides)
    python -m benchmarks.pc_train --profile DIR      # + a jax.profiler trace
    python -m benchmarks.pc_train --torch-forms all  # every PyTorch form as baseline
    python -m benchmarks.pc_train --smoke            # seconds on CPU

The ``--chunk`` row (a ``lax.scan`` of steps per call) is meant for GPUs, where it
removes the per-step dispatch; on CPU it is several times slower per step than the
single step (XLA:CPU runs convolutions inside a loop body on a slow path,
jax-ml/jax#12868), so ``--smoke`` leaves it out unless ``--chunk`` is given.

Prints a markdown table: device, dtype, batch, compile time apart from the steady state
(median of ``--repeats`` steps after ``block_until_ready`` / ``cuda.synchronize``),
ms/step, steps/s, XLA's cost-analysis FLOPs of one compiled step and the achieved
TFLOP/s, memory (XLA's temp + argument bytes of the compiled step; PyTorch's peak
allocation) and the speed-ups over PyTorch and over the default JAX program.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

import numpy as np

from benchmarks import _torch_forms as torch_forms
from benchmarks._timing import compiled_memory_mib, device_line, median_time


def parse_args(
    argv=None, prog="python -m benchmarks.pc_train", description=None, extra=None
):
    """The benchmark's flags; ``extra(parser)`` adds another script's own (the
    profile script shares the step's sizes)."""
    p = argparse.ArgumentParser(
        prog=prog, description=description or __doc__.split("\n\n")[0]
    )
    if extra is not None:
        extra(p)
    p.add_argument("--smoke", action="store_true", help="tiny CPU run")
    p.add_argument("--batch", type=int, default=16, help="windows per step")
    p.add_argument("--seq", type=int, default=10, help="frames per window")
    p.add_argument("--size", type=int, default=64, help="frame side (pixels)")
    p.add_argument("--n-place", type=int, default=3600)
    p.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--no-torch", action="store_true", help="skip the baseline")
    torch_forms.add_argument(p)
    p.add_argument(
        "--profile", metavar="DIR", help="also write a jax.profiler trace of 3 steps"
    )
    p.add_argument(
        "--chunk",
        type=int,
        default=None,
        help="also time a lax.scan of this many steps per call (default 10; 0: off)",
    )
    args = p.parse_args(argv)
    args.torch_forms = torch_forms.parse(args.torch_forms, p)
    if args.smoke:
        args.batch, args.seq, args.size, args.n_place, args.repeats = 2, 3, 32, 16, 2
    if args.chunk is None:
        args.chunk = 0 if args.smoke else 10
    if args.batch < 2:
        p.error(f"--batch must be >= 2 (BatchNorm), got {args.batch}")
    if args.seq < 2:
        p.error(f"--seq must be >= 2, got {args.seq}")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    if math.isqrt(args.n_place) ** 2 != args.n_place:
        p.error(f"--n-place must be a perfect square, got {args.n_place}")
    return args


def make_batch(args, seed=0):
    rng = np.random.default_rng(seed)
    b, t, s = args.batch, args.seq, args.size
    heading = np.cumsum(rng.normal(0, 0.05, (b, t)), axis=1).astype(np.float32)
    step = 0.03 * np.stack([np.cos(heading), np.sin(heading)], -1)
    position = np.cumsum(step, axis=1).astype(np.float32)
    return {
        "frames": rng.integers(0, 256, (b, t, s, s, 3), dtype=np.uint8),
        "velocity": rng.normal(0, 0.3, (b, t, 3)).astype(np.float32),
        "position": position,
        "heading": heading,
        "time": np.tile(np.arange(t, dtype=np.float32) * 0.1, (b, 1)),
    }


def train_config(args):
    """The benchmark's ``TrainConfig``."""
    from mpjax.pc import constraint, model, train

    pc = model.PCConfig(
        image_size=args.size,
        seq_len=args.seq,
        n_place=args.n_place,
        compute_dtype=args.dtype,
    )
    if args.smoke:
        pc = dataclasses.replace(
            model.smoke_config(args.size, args.n_place, 32),
            seq_len=args.seq,
            compute_dtype=args.dtype,
        )
    # standardised frames (the default units): make_batch's uniform 0..255 pixels
    std = math.sqrt((256**2 - 1) / 12)
    pc = dataclasses.replace(pc, pixel_mean=(127.5,) * 3, pixel_std=(std,) * 3)
    return train.TrainConfig(
        model=pc,
        constraint=constraint.ConstraintConfig(kind="oracle", n_place=args.n_place),
        geo_loss="kl",
        kl_direction="forward",
        lambda_geo=0.2,
        batch_size=args.batch,
    )


def compiled_flops(compiled) -> float:
    """XLA's cost-analysis FLOPs of one call of a compiled program (NaN where the
    backend reports none)."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend reports it
        return float("nan")
    if isinstance(cost, (list, tuple)):  # older jax: one dict per program
        cost = cost[0] if cost else {}
    return float((cost or {}).get("flops", float("nan")))


def build_step(args, batch):
    """The jitted PC train step of ``mpjax.pc.train.make_train_step`` at the
    benchmark's config, compiled, with its inputs.

    Returns:
        ``dict(compiled, jitted, state, batch, source, hparams, setup, cfg,
        compile_s)``; ``batch`` is on the device and ``state`` is donated by a call.
    """
    import jax

    from mpjax.pc import step as step_lib
    from mpjax.pc import train

    cfg = train_config(args)
    cfg, source, pi_cfg, place_cfg = train.prepare_source(cfg)
    setup = step_lib.Setup(cfg, 10_000, pi_cfg, place_cfg)
    hparams = train.hparams_from_config(cfg)
    state = train.make_init(cfg.model, cfg.optimizer)(
        jax.random.key(0, impl="rbg"), hparams
    )
    step = train.make_train_step(setup)
    device_batch = jax.device_put(batch)
    start = time.perf_counter()
    compiled = step.lower(state, device_batch, source, hparams).compile()
    return {
        "compiled": compiled,
        "jitted": step,
        "state": state,
        "batch": device_batch,
        "source": source,
        "hparams": hparams,
        "setup": setup,
        "cfg": cfg,
        "compile_s": time.perf_counter() - start,
    }


def bench_jax(args, batch):
    """Times the JAX step, the ``--chunk`` scan of it and the ``--profile`` trace."""
    import jax

    from mpjax.pc import step as step_lib

    built = build_step(args, batch)
    compiled, state = built["compiled"], built["state"]
    device_batch, source, hparams = built["batch"], built["source"], built["hparams"]
    setup, cfg, compile_s = built["setup"], built["cfg"], built["compile_s"]
    weights = jax.tree.map(np.asarray, (state.params, state.model_state))
    carry = {"state": state}

    def run():
        carry["state"], metrics = compiled(
            carry["state"], device_batch, source, hparams
        )
        jax.block_until_ready(metrics["loss"])
        return metrics

    first_loss = float(run()["loss"])
    steady = median_time(run, args.repeats)
    flops = compiled_flops(compiled)
    if args.profile:
        with jax.profiler.trace(args.profile):
            for _ in range(3):
                run()
    # a scan of the same step: XLA's cost analysis counts a loop body once
    chunk = {"compile_s": float("nan"), "step_s": float("nan"), "flops": flops}
    if args.chunk > 1:
        # the training's program: the batch's windows are the "trajectories" on the
        # device (robot b = window b, from frame 0), gathered inside the scan
        chunk_fn = step_lib.make_train_gathered(setup, args.seq)
        robot = np.tile(np.arange(args.batch, dtype=np.int32), (args.chunk, 1))
        start_frames = np.zeros_like(robot)
        start = time.perf_counter()
        compiled_chunk = chunk_fn.lower(
            carry["state"], device_batch, robot, start_frames, source, hparams
        ).compile()
        chunk["compile_s"] = time.perf_counter() - start

        def run_chunk():
            carry["state"], metrics = compiled_chunk(
                carry["state"], device_batch, robot, start_frames, source, hparams
            )
            jax.block_until_ready(metrics["loss"])

        run_chunk()
        chunk["step_s"] = median_time(run_chunk, max(1, args.repeats // 2)) / args.chunk
    # XLA's own count, not the process peak (which grows with whatever ran before)
    memory = compiled_memory_mib(compiled)
    return {
        "compile_s": compile_s,
        "step_s": steady,
        "flops": flops,
        "first_loss": first_loss,
        "memory_mib": memory,
        "device": str(jax.devices()[0].device_kind),
        "weights": weights,
        "cfg": cfg,
        "chunk": {
            **chunk,
            "memory_mib": memory,
            "device": str(jax.devices()[0].device_kind),
        },
    }


def bench_torch(args, batch, weights, cfg, form="eager"):
    """Times the PyTorch model's step in ``form`` (:data:`torch_forms.FORMS`)."""
    import torch
    from torch import nn

    from benchmarks import _torch_reference as torch_reference
    from mpjax.nn import torch_compat

    device = "cuda" if torch.cuda.is_available() else "cpu"
    mcfg = cfg.model
    h, w, c = mcfg.latent_shape
    heads = mcfg.num_heads

    class MapAttention(nn.Module):
        def __init__(self):
            super().__init__()
            self.in_proj = nn.Linear(c, 3 * c)
            self.out_proj = nn.Linear(c, c)

        def forward(self, x):  # [B, T, P, C]
            b, t, p, _ = x.shape
            q, k, v = self.in_proj(x).chunk(3, dim=-1)
            q, k, v = (a.reshape(b, t, p, heads, c // heads) for a in (q, k, v))
            scores = torch.einsum("btphc,bsphc->bhts", q, k) / math.sqrt(p * c / heads)
            mask = torch.ones(t, t, dtype=torch.bool, device=x.device).tril()
            weights_ = scores.masked_fill(~mask, float("-inf")).softmax(-1)
            out = torch.einsum("bhts,bsphc->btphc", weights_, v).reshape(b, t, p, c)
            return self.out_proj(out)

    class Block(nn.Module):
        def __init__(self):
            super().__init__()
            self.attn = MapAttention()
            self.ln1 = nn.LayerNorm(h * w * c)
            self.ffn1, self.ffn2 = nn.Linear(c, c), nn.Linear(c, c)
            self.ln2 = nn.LayerNorm(h * w * c)

        def step_ln(self, ln, x):
            b, t = x.shape[:2]
            return ln(x.reshape(b, t, -1)).reshape(x.shape)

        def forward(self, f):
            f = self.step_ln(self.ln1, f + self.attn(f))
            return self.step_ln(self.ln2, f + self.ffn2(torch.relu(self.ffn1(f))))

    class PC(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = torch_reference.ResNetEncoder(mcfg.encoder)
            self.decoder = torch_reference.ResNetDecoder(mcfg.encoder)
            self.blocks = nn.ModuleList(Block() for _ in range(mcfg.num_blocks))
            self.pos_conv = nn.Conv2d(c, mcfg.pos_conv_channels, 3, padding=1)
            self.fc1 = nn.Linear(mcfg.pooled_size, mcfg.pos_hidden)
            self.fc2 = nn.Linear(mcfg.pos_hidden, mcfg.n_place)

        def forward(self, x):  # [B, T, 3, H, W]
            b, t = x.shape[:2]
            z = self.encoder(x.flatten(0, 1).contiguous(memory_format=memory_format))
            f = z.reshape(b, t, c, h * w).transpose(2, 3)  # [B, T, P, C]
            for block in self.blocks:
                f = block(f)
            used = f[:, :-1].transpose(2, 3).reshape(b * (t - 1), c, h, w)
            image = self.decoder(used)
            pooled = nn.functional.max_pool2d(torch.relu(self.pos_conv(used)), 2)
            logits = self.fc2(torch.relu(self.fc1(pooled.flatten(1))))
            return image.reshape(b, t - 1, *image.shape[1:]), logits.reshape(
                b, t - 1, -1
            )

    model = PC()
    params, state = weights
    model.encoder.load_state_dict(
        {
            k: torch.from_numpy(np.array(v))
            for k, v in torch_compat.to_state_dict(
                params["encoder"], state["encoder"]
            ).items()
        },
        strict=False,
    )
    sd = torch_compat.to_state_dict(
        params["image_decoder"],
        state["image_decoder"],
        transposed=torch_compat.resnet_decoder_transposed(mcfg.encoder),
    )
    model.decoder.load_state_dict(
        {k: torch.from_numpy(np.array(v)) for k, v in sd.items()}, strict=False
    )
    memory_format = torch_forms.prepare(form, device)
    model = model.to(device).train()
    model.encoder.to(memory_format=memory_format)
    model.decoder.to(memory_format=memory_format)
    forward = torch_forms.compile_model(model, form)
    opt = torch.optim.SGD(
        model.parameters(), lr=0.1, momentum=0.9, nesterov=True, weight_decay=5e-6
    )
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=0.1, total_steps=10_000)
    frames = torch.from_numpy(batch["frames"]).to(device)
    position = torch.from_numpy(batch["position"]).to(device)
    heading = torch.from_numpy(batch["heading"]).to(device)
    side = math.isqrt(mcfg.n_place)
    axis = -0.6 + (torch.arange(side, dtype=torch.float32) + 0.5) * 1.2 / side
    centres = torch.stack(torch.meshgrid(axis, axis, indexing="xy"), -1).reshape(-1, 2)
    centres = centres.to(device)
    autocast = args.dtype == "bfloat16"

    def oracle_log_prob():
        rel = position[:, 1:] - position[:, :1]
        c0, s0 = torch.cos(-heading[:, :1, None]), torch.sin(-heading[:, :1, None])
        rel = torch.cat(
            [
                c0 * rel[..., :1] - s0 * rel[..., 1:],
                s0 * rel[..., :1] + c0 * rel[..., 1:],
            ],
            -1,
        )
        d2 = ((rel[..., None, :] - centres) ** 2).sum(-1)
        u = (-d2 / (2 * 0.06**2)).softmax(-1) - (-d2 / (2 * 0.12**2)).softmax(-1)
        u = u - u.min(-1, keepdim=True).values
        code = (u / u.sum(-1, keepdim=True)).clamp_min(1e-8)
        return code.log() - code.sum(-1, keepdim=True).log()

    def sync():
        if device == "cuda":
            torch.cuda.synchronize()

    def run():
        torch_forms.begin_step(form)
        opt.zero_grad(set_to_none=True)
        x = frames.permute(0, 1, 4, 2, 3).float() / 255.0
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=autocast):
            image, logits = forward(x)
        l_img = ((image.float() - x[:, 1:]) ** 2).mean((2, 3, 4)).sum(1).mean()
        log_p = oracle_log_prob()
        log_q = logits.float().log_softmax(-1)
        l_geo = (log_p.exp() * (log_p - log_q)).sum(-1).sum(1).mean()
        (l_img + 0.2 * l_geo).backward()
        opt.step()
        sched.step()
        sync()

    start = time.perf_counter()
    run()
    first = time.perf_counter() - start
    steady = median_time(run, args.repeats)
    memory = torch.cuda.max_memory_allocated() / 2**20 if device == "cuda" else None
    name = torch.cuda.get_device_name() if device == "cuda" else "cpu"
    return {
        "compile_s": max(first - steady, 0.0),
        "step_s": steady,
        "memory_mib": memory,
        "device": name,
    }


def main(argv=None):
    args = parse_args(argv)
    batch = make_batch(args)
    jax_res = bench_jax(args, batch)
    rows = [("mpjax (JAX)", jax_res)]
    if args.chunk > 1:
        rows.append((f"mpjax (JAX, {args.chunk}-step scan)", jax_res["chunk"]))
    torch_rows = []
    if not args.no_torch:
        try:
            import torch  # noqa: F401
        except ImportError:
            print("(torch not installed: PyTorch baseline skipped)")
        else:
            for form in args.torch_forms:
                result = bench_torch(
                    args, batch, jax_res["weights"], jax_res["cfg"], form
                )
                # the same model and step: XLA's count of the JAX program
                result["flops"] = jax_res["flops"]
                torch_rows.append((torch_forms.label(form), result))
    frames = args.batch * args.seq
    print(
        f"\nPC train step on {device_line()}: batch {args.batch} x {args.seq} frames "
        f"of {args.size}x{args.size}, {args.n_place} place cells, {args.dtype}"
        f"{' (smoke)' if args.smoke else ''}\n"
    )
    print(
        "| impl | device | compile s | ms/step | steps/s | frames/s | GFLOP/step "
        "| TFLOP/s | peak MiB | vs PyTorch | vs mpjax | first-step loss |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    best_torch = min((r["step_s"] for _, r in torch_rows), default=None)

    def row(name, r):
        mem = "n/a" if r["memory_mib"] is None else f"{r['memory_mib']:.0f}"
        vs_torch = "" if best_torch is None else f"{best_torch / r['step_s']:.2f}x"
        vs_default = f"{jax_res['step_s'] / r['step_s']:.2f}x"
        loss = f"{r['first_loss']:.6f}" if "first_loss" in r else ""
        print(
            f"| {name} | {r['device']} | {r['compile_s']:.1f} "
            f"| {1e3 * r['step_s']:.2f} | {1 / r['step_s']:.1f} "
            f"| {frames / r['step_s']:.0f} | {r['flops'] / 1e9:.2f} "
            f"| {r['flops'] / r['step_s'] / 1e12:.2f} | {mem} | {vs_torch} "
            f"| {vs_default} | {loss} |"
        )

    for name, r in rows + torch_rows:
        row(name, r)
    print(
        "\ncompile = lower + compile (JAX), first-step excess (PyTorch); "
        f"steady state = median of {args.repeats} steps; GFLOP/step: XLA's cost "
        "analysis of the compiled step (the scan and PyTorch rows: the JAX default "
        "program's count, the same step); vs PyTorch: against the fastest PyTorch "
        "row (TF32 convolutions and matmuls, as XLA); vs mpjax: against the "
        "one-step JAX row; MiB: XLA's temp + argument bytes of the compiled step "
        "(JAX), peak allocated (PyTorch); first-step loss: the loss of the first "
        "step at the initial weights."
    )
    if args.profile:
        print(f"jax.profiler trace of 3 JAX steps: {args.profile}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
