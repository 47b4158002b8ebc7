"""Benchmark: one PC training step (paper recipe), JAX vs a PyTorch reference.

One step = encoder on all B x T frames (BatchNorm in train mode), the causal map
attention S, image decoder on the T - 1 predicted frames, position head (3600 place
cells), ``L_img + lambda KL`` against the oracle place code of the window's true
displacement, backward, SGD with Nesterov momentum + weight decay + OneCycle. The JAX
side is exactly ``mpjax.pc.train.make_train_step`` (oracle constraint, so the target is
computed inside the step from the batch positions). The baseline is a PyTorch model of
the same architecture (``mpjax.nn.torch_reference`` encoder/decoder loaded with the same
weights, plus the same map attention and position head written below) doing the same
work, in the same run on the same device. Data: random frames/velocities, fixed across
steps (host->device transfer excluded on both sides).

    python benchmarks/pc_train.py                    # batch 16 x 10 frames of 64 x 64
    python benchmarks/pc_train.py --dtype bfloat16   # bf16 activations (both sides)
    python benchmarks/pc_train.py --profile DIR      # + a jax.profiler trace
    python benchmarks/pc_train.py --models 8         # + groups of 1, 2 and 8 models
    python benchmarks/pc_train.py --smoke            # seconds on CPU

``--models N`` also times ``mpjax.pc.group``'s program (one ``jit(vmap)`` of
``--chunk`` steps per model, batches gathered on the device) for groups of 1, 2 and
``N`` models (the PC study's groups have 8, 2, 2, 2 and 1), in model-steps/s, and
projects the whole PC study at paper sizes (64 robots x 2000 frames per scene, 200
epochs; EDEN 50) from those rates: each group at the rate of the largest measured size
not above it, one group after another.

The ``--chunk`` row (a ``lax.scan`` of steps per call) is meant for GPUs, where it
removes the per-step dispatch; on CPU it is several times slower per step than the
single step (XLA:CPU runs convolutions inside a loop body on a slow path,
jax-ml/jax#12868), so ``--smoke`` leaves it out unless ``--chunk`` is given.

Prints a markdown table: device, dtype, batch, compile time apart from the steady state
(median of ``--repeats`` steps after ``block_until_ready`` / ``cuda.synchronize``),
ms/step, steps/s, memory (XLA's temp + argument bytes of the compiled step; PyTorch's
peak allocation) and the speed-up over PyTorch.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
from _timing import compiled_memory_mib, device_line, median_time

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog="benchmarks/pc_train.py", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--smoke", action="store_true", help="tiny CPU run")
    p.add_argument("--batch", type=int, default=16, help="windows per step")
    p.add_argument("--seq", type=int, default=10, help="frames per window")
    p.add_argument("--size", type=int, default=64, help="frame side (pixels)")
    p.add_argument("--n-place", type=int, default=3600)
    p.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--no-torch", action="store_true", help="skip the baseline")
    p.add_argument(
        "--profile", metavar="DIR", help="also write a jax.profiler trace of 3 steps"
    )
    p.add_argument(
        "--chunk",
        type=int,
        default=None,
        help="also time a lax.scan of this many steps per call (default 10; 0: off)",
    )
    p.add_argument(
        "--models",
        type=int,
        default=0,
        help="also time groups of 1, 2 and N models in one program (0: off)",
    )
    args = p.parse_args(argv)
    if args.smoke:
        args.batch, args.seq, args.size, args.n_place, args.repeats = 2, 3, 32, 16, 2
    if args.models < 0:
        p.error(f"--models must be >= 0, got {args.models}")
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
    return train.TrainConfig(
        model=pc,
        constraint=constraint.ConstraintConfig(kind="oracle", n_place=args.n_place),
        geo_loss="kl",
        kl_direction="forward",
        lambda_geo=0.2,
        batch_size=args.batch,
    )


def bench_jax(args, batch):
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
    weights = jax.tree.map(np.asarray, (state.params, state.model_state))
    step = train.make_train_step(setup)
    device_batch = jax.device_put(batch)
    start = time.perf_counter()
    compiled = step.lower(state, device_batch, source, hparams).compile()
    compile_s = time.perf_counter() - start
    carry = {"state": state}

    def run():
        carry["state"], metrics = compiled(
            carry["state"], device_batch, source, hparams
        )
        jax.block_until_ready(metrics["loss"])

    run()
    steady = median_time(run, args.repeats)
    if args.profile:
        with jax.profiler.trace(args.profile):
            for _ in range(3):
                run()
    chunk = {"compile_s": float("nan"), "step_s": float("nan")}
    if args.chunk > 1:
        chunk_fn = step_lib.make_train_chunk(setup)
        stacked = jax.device_put(
            {k: np.stack([v] * args.chunk) for k, v in batch.items()}
        )
        start = time.perf_counter()
        compiled_chunk = chunk_fn.lower(
            carry["state"], stacked, source, hparams
        ).compile()
        chunk["compile_s"] = time.perf_counter() - start

        def run_chunk():
            carry["state"], metrics = compiled_chunk(
                carry["state"], stacked, source, hparams
            )
            jax.block_until_ready(metrics["loss"])

        run_chunk()
        chunk["step_s"] = median_time(run_chunk, max(1, args.repeats // 2)) / args.chunk
    # XLA's own count, not the process peak (which grows with whatever ran before)
    memory = compiled_memory_mib(compiled)
    return {
        "compile_s": compile_s,
        "step_s": steady,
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


def group_sizes(n_models: int) -> list[int]:
    """The group sizes ``--models N`` times: 1, 2 and N."""
    return sorted({1, min(2, n_models), n_models})


def bench_group(args, n_models: int, chunk: int):
    """model-steps/s of ``n_models`` oracle-KL models (lambdas 0.1, 0.2, ..., seeds
    0..) trained as one :mod:`mpjax.pc.group` program, ``chunk`` steps per call."""
    import jax

    from mpjax.pc import group, train
    from mpjax.pc import step as step_lib

    cfg = train_config(args)
    cfg, source, _, place_cfg = train.prepare_source(cfg)
    gsetup = group.GroupSetup(
        step_lib.Setup(cfg, 10_000, None, place_cfg), has_oracle=True
    )
    mesh = group.make_mesh()
    n_total = group.padded_count(n_models, mesh)
    init = train.make_init(cfg.model, cfg.optimizer)
    configs = [
        dataclasses.replace(cfg, seed=i, lambda_geo=0.1 * (i + 1))
        for i in range(n_models)
    ]
    states = group.stack_trees(
        [
            jax.device_get(
                init(jax.random.key(c.seed, impl="rbg"), train.hparams_from_config(c))
            )
            for c in configs
        ],
        n_total,
    )
    hparams = group.stack_trees([group.model_hparams(c) for c in configs], n_total)
    sources = group.GroupSource(None, group.stack_trees([source] * n_models, n_total))
    robots, frames_per_robot = 4, 8 * args.seq
    rng = np.random.default_rng(1)
    episode = make_batch(
        argparse.Namespace(batch=robots, seq=frames_per_robot, size=args.size)
    )
    data = group.WindowData(*(episode[k] for k in group.WindowData._fields))
    shape = (n_total, chunk, args.batch)
    robot = rng.integers(0, robots, shape).astype(np.int32)
    start = rng.integers(0, frames_per_robot - args.seq + 1, shape).astype(np.int32)
    inputs = list(
        group.place_inputs(mesh, states, robot, start, data, sources, hparams)
    )
    program = group.make_group_chunk(gsetup, mesh)
    begin = time.perf_counter()
    compiled = program.lower(*inputs).compile()
    compile_s = time.perf_counter() - begin
    carry = {"states": inputs[0]}

    def run():
        carry["states"], metrics = compiled(carry["states"], *inputs[1:])
        jax.block_until_ready(metrics["loss"])

    run()
    call_s = median_time(run, max(1, args.repeats // 2))
    return {
        "models": n_models,
        "compile_s": compile_s,
        "model_steps_per_s": n_models * chunk / call_s,
        "memory_mib": compiled_memory_mib(compiled),
        "device": str(jax.devices()[0].device_kind),
    }


def paper_study_steps() -> list[tuple[int, int]]:
    """``(models, steps per model)`` of each group of the PC study at paper sizes:
    64 robots x 2000 frames, 10 % held-out robots, windows of 10, batch 16, 200
    epochs (EDEN: 50)."""
    from mpjax.pc import study

    train_robots = 64 - math.ceil(0.1 * 64)
    per_epoch = train_robots * (2000 // 10) // 16
    out = []
    for models in study.groups(study.paper_union()).values():
        epochs = 50 if models[0].recipe == "real" else 200
        out.append((len(models), per_epoch * epochs))
    return out


def projected_hours(rates: dict[int, float]) -> float:
    """The PC study's training hours at the measured ``{group size: model-steps/s}``
    (a group at the rate of the largest measured size not above it)."""
    seconds = 0.0
    for models, steps in paper_study_steps():
        size = max(s for s in rates if s <= models)
        seconds += models * steps / rates[size]
    return seconds / 3600


def bench_torch(args, batch, weights, cfg):
    import torch
    from torch import nn

    from mpjax.nn import torch_compat, torch_reference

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
            z = self.encoder(x.flatten(0, 1))  # [B T, C, h, w]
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
    model = model.to(device).train()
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
        opt.zero_grad(set_to_none=True)
        x = frames.permute(0, 1, 4, 2, 3).float() / 255.0
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=autocast):
            image, logits = model(x)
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
    torch_res = None
    if not args.no_torch:
        try:
            import torch  # noqa: F401
        except ImportError:
            print("(torch not installed: PyTorch baseline skipped)")
        else:
            torch_res = bench_torch(args, batch, jax_res["weights"], jax_res["cfg"])
    frames = args.batch * args.seq
    print(
        f"\nPC train step on {device_line()}: batch {args.batch} x {args.seq} frames "
        f"of {args.size}x{args.size}, {args.n_place} place cells, {args.dtype}"
        f"{' (smoke)' if args.smoke else ''}\n"
    )
    print(
        "| impl | device | compile s | ms/step | steps/s | frames/s | peak MiB |"
        " speed-up |"
    )
    print("|---|---|---|---|---|---|---|---|")

    def row(name, r, base):
        mem = "n/a" if r["memory_mib"] is None else f"{r['memory_mib']:.0f}"
        speed = "" if base is None else f"{base['step_s'] / r['step_s']:.2f}x"
        print(
            f"| {name} | {r['device']} | {r['compile_s']:.1f} "
            f"| {1e3 * r['step_s']:.1f} | {1 / r['step_s']:.1f} "
            f"| {frames / r['step_s']:.0f} | {mem} | {speed} |"
        )

    row("mpjax (JAX)", jax_res, torch_res)
    if args.chunk > 1:
        row(f"mpjax (JAX, {args.chunk}-step scan)", jax_res["chunk"], torch_res)
    if torch_res is not None:
        row("PyTorch reference", torch_res, None)
    print(
        "\ncompile = lower + compile (JAX), first-step excess (PyTorch eager); "
        f"steady state = median of {args.repeats} steps; MiB: XLA's temp + argument "
        "bytes of the compiled step (JAX), peak allocated (PyTorch)."
    )
    if args.profile:
        print(f"jax.profiler trace of 3 JAX steps: {args.profile}")
    if args.models:
        chunk = max(args.chunk, 2)
        groups = [bench_group(args, n, chunk) for n in group_sizes(args.models)]
        one = groups[0]["model_steps_per_s"]
        print(
            f"\nPC models in one program (mpjax.pc.group), {chunk} steps per call, "
            "oracle KL constraint, same batch shape\n"
        )
        print("| models | device | compile s | model-steps/s | vs 1 model | MiB |")
        print("|---|---|---|---|---|---|")
        for g in groups:
            mem = "n/a" if g["memory_mib"] is None else f"{g['memory_mib']:.0f}"
            print(
                f"| {g['models']} | {g['device']} | {g['compile_s']:.1f} | "
                f"{g['model_steps_per_s']:.1f} | {g['model_steps_per_s'] / one:.2f}x | "
                f"{mem} |"
            )
        rates = {g["models"]: g["model_steps_per_s"] for g in groups}
        plan = ", ".join(f"{m} x {s:,}" for m, s in paper_study_steps())
        print(
            f"\nprojected PC study training at paper sizes (groups of models x steps: "
            f"{plan}): {projected_hours(rates):.2f} h at these rates"
            f"{' (smoke sizes: not the paper model)' if args.smoke else ''}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
