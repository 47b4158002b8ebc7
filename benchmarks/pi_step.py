"""Benchmark: the PI training step (the library's default, fused path) vs PyTorch.

    python -m benchmarks.pi_step                  # 256 hidden, 3600 cells, batch 200
    python -m benchmarks.pi_step --variants rate,spike,spike-lt,spike-am,brain
    python -m benchmarks.pi_step --profile /tmp/pi_trace   # + a jax.profiler trace
    python -m benchmarks.pi_step --torch-forms all        # every PyTorch form
    python -m benchmarks.pi_step --smoke          # seconds on CPU

Each JAX row jits a chunk of ``--chunk`` training steps of ``mpjax.pi.step``
(trajectory sampling on device, place code, forward, backward, Adam; state donated).
Compile time is lower + compile, measured apart; steady state is the median of
``--repeats`` chunks after ``block_until_ready``. The PyTorch reference (the rate
variant's model: linear encoder, ReLU ``nn.RNN`` without bias, linear decoder,
cross-entropy to the place code + lambda ||W_rec||^2, Adam; trajectories and place
codes made on the same device with torch ops) runs in the same process in each
``--torch-forms`` form (eager; ``torch.compile`` default / ``max-autotune``; CUDA
graphs, ``reduce-overhead``; TF32 matmuls as XLA uses them): eager twice, with its
trajectory loop inside the timed step and with trajectories drawn before timing (the
stronger baseline), the compiled forms on pre-drawn trajectories. Ratios are against
the fastest row. Prints the device, dtype, sizes and a markdown table.
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
import time

from benchmarks import _torch_forms as torch_forms
from benchmarks._timing import compile_timed, device_line, median_time

VARIANTS = ("rate", "spike", "spike-lt", "spike-am", "brain")
DTYPES = ("float32", "bfloat16")


def jax_case(variant, cfg, traj_cfg, batch, chunk, repeats, profile_dir=None):
    """Time ``chunk``-step training chunks of one variant; ``profile_dir``: also
    trace two chunks there with ``jax.profiler``."""
    import jax

    from mpjax.pi import model, step

    hparams = model.hparams_for_variant(variant, cfg)
    state = step.init_train_state(jax.random.key(0), cfg, hparams)
    key = jax.random.key(1)
    jitted = step.make_train_chunk(cfg, traj_cfg, batch, chunk)
    compiled, compile_s = compile_timed(jitted, state, key, hparams)
    carry = {"state": state}

    def run():
        carry["state"], metrics = compiled(carry["state"], key, hparams)
        jax.block_until_ready((carry["state"], metrics))
        return metrics

    run()  # warm-up
    per_step = median_time(run, repeats) / chunk
    if profile_dir:
        with jax.profiler.trace(profile_dir):
            for _ in range(2):
                run()
    return dict(
        compile_s=compile_s,
        step_ms=1e3 * per_step,
        steps_per_s=1.0 / per_step,
        loss=float(run()["loss"]),
    )


def torch_reference(
    n_hidden,
    n_place,
    batch,
    n_steps,
    repeats,
    steps_per_repeat,
    device,
    pregenerated,
    form="eager",
):
    """Idiomatic PyTorch rate-based PI (Sorscher et al. style), data made on device,
    the model run as ``form`` (:data:`benchmarks._torch_forms.FORMS`).

    ``pregenerated``: the trajectories (a Python loop of T small steps, launch-bound
    on a GPU) are drawn before timing, a pool of ``steps_per_repeat`` batches cycled
    through, so the timed step is only place code + forward + backward + Adam, as a
    PyTorch user with a data loader would run it (mpjax's timed step still samples
    its own trajectories).
    """
    import torch

    torch.manual_seed(0)
    dev = torch.device(device)
    side = int(math.isqrt(n_place))
    axis = -0.6 + (torch.arange(side, dtype=torch.float32) + 0.5) * 1.2 / side
    ys, xs = torch.meshgrid(axis, axis, indexing="ij")
    centres = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1).to(dev)

    class RatePI(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = torch.nn.Linear(n_place, n_hidden, bias=False)
            self.rnn = torch.nn.RNN(2, n_hidden, nonlinearity="relu", bias=False)
            self.decoder = torch.nn.Linear(n_hidden, n_place, bias=False)

        def forward(self, velocity, start_code):  # velocity [T, B, 2]
            g, _ = self.rnn(velocity, self.encoder(start_code)[None])
            return self.decoder(g)

    def place_code(pos):  # [..., 2] -> [..., n_p], clip convention
        d2 = ((pos[..., None, :] - centres) ** 2).sum(-1)
        u = torch.softmax(-d2 / (2 * 0.06**2), -1) - torch.softmax(
            -d2 / (2 * 0.12**2), -1
        )
        u = u.clamp_min(0)
        return u / u.sum(-1, keepdim=True)

    def trajectories():
        half, bound, dt = 0.6, 0.6 - 1e-4, 0.1
        pos = (torch.rand(batch, 2, device=dev) - 0.5) * 2 * bound
        head = torch.rand(batch, device=dev) * 2 * math.pi
        speed = 0.18 * torch.sqrt(
            -2 * torch.log1p(-torch.rand(n_steps, batch, device=dev))
        )
        omega = 2.304 * torch.randn(n_steps, batch, device=dev)
        positions, velocities = [pos], []
        normals = torch.arange(4, device=dev) * (math.pi / 2)
        for t in range(n_steps):
            dists = torch.stack(
                [
                    half - pos[:, 0],
                    half - pos[:, 1],
                    half + pos[:, 0],
                    half + pos[:, 1],
                ],
                -1,
            )
            d, idx = dists.min(-1)
            to_wall = (
                torch.remainder(head - normals[idx] + math.pi, 2 * math.pi) - math.pi
            )
            near = (d < 0.03) & (to_wall.abs() < math.pi / 2)
            side_ = torch.where(to_wall >= 0, 1.0, -1.0)
            turn = torch.where(near, side_ * (math.pi / 2 - to_wall.abs()), 0.0)
            s = torch.where(near, speed[t] * 0.25, speed[t])
            direction = head + turn
            unit = torch.stack([torch.cos(direction), torch.sin(direction)], -1)
            room = torch.where(unit > 0, bound - pos, bound + pos).clamp_min(0)
            cap = (
                torch.where(
                    unit.abs() > 1e-12, room / unit.abs().clamp_min(1e-12), torch.inf
                )
                .min(-1)
                .values
            )
            step = torch.minimum(s * dt, cap)[:, None] * unit
            pos = pos + step
            head = direction + dt * omega[t]
            positions.append(pos)
            velocities.append(step)
        return torch.stack(velocities), torch.stack(positions)  # [T,B,2], [T+1,B,2]

    torch_forms.prepare(form, device)
    net = RatePI().to(dev)
    forward = torch_forms.compile_model(net, form)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    if pregenerated:
        pool = [trajectories() for _ in range(steps_per_repeat)]
        batch_data = itertools.cycle(pool).__next__
    else:
        batch_data = trajectories

    def step():
        torch_forms.begin_step(form)
        velocity, position = batch_data()
        codes = place_code(position)
        logits = forward(velocity, codes[0])
        ce = -(codes[1:] * torch.log_softmax(logits, -1)).sum(-1).mean()
        loss = ce + 1e-4 * (net.rnn.weight_hh_l0**2).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    start = time.perf_counter()
    for _ in range(3):
        step()
    sync()
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps_per_repeat):
            loss = step()
        sync()
        times.append(time.perf_counter() - start)
    per_step = statistics.median(times) / steps_per_repeat
    return dict(
        compile_s=float("nan") if form == "eager" else max(first - 3 * per_step, 0.0),
        step_ms=1e3 * per_step,
        steps_per_s=1.0 / per_step,
        loss=loss.item(),
    )


def matmul_flops(n_hidden, n_place, batch, n_steps):
    """Matmul FLOPs of one training step (forward + two backward matmuls each)."""
    rows = batch * n_steps
    return 6 * (
        rows * n_hidden * n_place  # decoder
        + batch * n_place * n_hidden  # encoder on the start code
        + rows * n_hidden * (n_hidden + 2)  # recurrence and velocity input
    )


def torch_rows(args, jax_platform):
    """``[(name, result)]`` of the PyTorch reference, or ``[]`` without torch."""
    try:
        import torch
    except ImportError:
        print("# torch not installed: no PyTorch reference", file=sys.stderr)
        return []
    cuda = torch.cuda.is_available() and jax_platform == "gpu"
    device = "cuda" if cuda else "cpu"
    if not cuda:  # shared cores: more threads oversubscribe them
        torch.set_num_threads(1)
    threads = "" if cuda else f", {torch.get_num_threads()} thread(s)"
    rows = []
    for form in args.torch_forms:
        for pregenerated in (False, True) if form == "eager" else (True,):
            result = torch_reference(
                args.hidden,
                args.place_cells,
                args.batch,
                args.steps,
                args.repeats,
                max(5, args.chunk // 4),
                device,
                pregenerated,
                form,
            )
            data = (
                "trajectories pre-generated" if pregenerated else "trajectories in step"
            )
            how = torch_forms.describe(form, layout=False)
            name = (
                f"PyTorch {torch.__version__} rate reference ({device}{threads}, {how}"
            )
            rows.append((f"{name}, {data})", result))
            print(f"# {rows[-1][0]}: {result}", file=sys.stderr, flush=True)
    return rows


def parse_args(parser, argv):
    parser.add_argument("--smoke", action="store_true", help="tiny CPU sizes")
    parser.add_argument("--variants", default="brain", help="comma list of variants")
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--place-cells", type=int, default=3600)
    parser.add_argument("--batch", type=int, default=200)
    parser.add_argument("--steps", type=int, default=20, help="trajectory length T")
    parser.add_argument("--unroll", type=int, default=20, help="lax.scan unroll")
    parser.add_argument("--chunk", type=int, default=200, help="steps per call")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--decoder-dtype",
        default="float32,bfloat16",
        help="comma list of PIConfig.decoder_dtype values, one row each",
    )
    parser.add_argument(
        "--autodiff",
        action="store_true",
        help="also time the plain path (gradient='autodiff', the parity reference)",
    )
    parser.add_argument("--no-torch", action="store_true", help="skip the baseline")
    torch_forms.add_argument(parser)
    parser.add_argument(
        "--profile", metavar="DIR", help="also write a jax.profiler trace of 2 chunks"
    )
    args = parser.parse_args(argv)
    # the PI model has no convolution: channels_last lays out nothing
    forms = [
        f for f in torch_forms.parse(args.torch_forms, parser) if f != "channels-last"
    ]
    if not forms:
        parser.error("--torch-forms: channels-last has no convolution to lay out here")
    args.torch_forms = forms
    if args.smoke:
        args.hidden, args.place_cells, args.batch, args.steps = 16, 36, 8, 5
        args.unroll, args.chunk, args.repeats = 1, 4, 2
        args.decoder_dtype = args.decoder_dtype.split(",")[0]
    args.variants = args.variants.split(",")
    args.decoder_dtype = args.decoder_dtype.split(",")
    for name in args.variants:
        if name not in VARIANTS:
            parser.error(f"--variants: unknown {name!r} (known: {', '.join(VARIANTS)})")
    for name in args.decoder_dtype:
        if name not in DTYPES:
            parser.error(
                f"--decoder-dtype: unknown {name!r} (known: {', '.join(DTYPES)})"
            )
    for name in ("hidden", "batch", "steps", "unroll", "chunk", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1")
    if math.isqrt(args.place_cells) ** 2 != args.place_cells:
        parser.error(f"--place-cells must be a perfect square, got {args.place_cells}")
    return args


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.pi_step", description=__doc__.split("\n\n")[0]
    )
    args = parse_args(parser, argv)

    import jax

    from mpjax.motion import TrajectoryConfig
    from mpjax.pi.model import PIConfig

    traj_cfg = TrajectoryConfig(n_steps=args.steps, unroll=args.unroll)
    cases = [("fused", dtype) for dtype in args.decoder_dtype]
    if args.autodiff:
        cases.append(("autodiff", args.decoder_dtype[0]))
    rows = []
    profile_dir = args.profile
    for gradient, dtype in cases:
        cfg = PIConfig(
            n_hidden=args.hidden,
            n_place=args.place_cells,
            unroll=args.unroll,
            decoder_dtype=dtype,
            gradient=gradient,
        )
        for variant in args.variants:
            result = jax_case(
                variant,
                cfg,
                traj_cfg,
                args.batch,
                args.chunk,
                args.repeats,
                profile_dir,
            )
            profile_dir = None  # one trace: the first case
            name = f"mpjax {variant} ({gradient} gradient, decoder {dtype})"
            rows.append((name, result))
            print(f"# {name}: {result}", file=sys.stderr, flush=True)
    baseline = [] if args.no_torch else torch_rows(args, jax.devices()[0].platform)
    rows += baseline
    best = max((r["steps_per_s"] for _, r in baseline), default=None)
    flops = matmul_flops(args.hidden, args.place_cells, args.batch, args.steps)
    print(
        f"\nPI training step on {device_line()}: hidden {args.hidden}, "
        f"{args.place_cells} place cells, batch {args.batch}, T {args.steps}, unroll "
        f"{args.unroll}, float32 (decoder dtype per row), {args.chunk} steps per "
        f"call, median of {args.repeats}{' (smoke)' if args.smoke else ''}\n"
    )
    print(
        "| case | compile (s) | ms / step | steps / s | vs fastest PyTorch "
        "| matmul TFLOP/s |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in rows:
        ratio = f"{r['steps_per_s'] / best:.1f}x" if best else "n/a"
        tflops = flops * r["steps_per_s"] / 1e12
        print(
            f"| {name} | {r['compile_s']:.1f} | {r['step_ms']:.3f} | "
            f"{r['steps_per_s']:,.0f} | {ratio} | {tflops:.1f} |"
        )
    print(
        "\nCompile 0.0 s: the program of an earlier variant was reused (variants "
        f"differ only by hparam data). {flops / 1e9:.2f} GFLOP of matmuls per step."
    )
    if args.profile:
        print(f"jax.profiler trace of the first case: {args.profile}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
