"""Steady-state PI training throughput per variant vs a PyTorch rate-based reference.

    python benchmarks/pi_train.py          # hidden 256, 3600 cells, batch 200, T 20
    python benchmarks/pi_train.py --smoke  # CPU check in about a minute

Each JAX case jits a chunk of ``--chunk`` training steps (trajectory sampling on device,
place code, forward, backward, Adam) with donated state; compile time is measured apart
(lower + compile), steady state is the median over ``--repeats`` chunks after
``block_until_ready``. The PyTorch reference (same model as the rate variant: linear
encoder, ReLU ``nn.RNN`` without bias, linear decoder, CE to the place code +
lambda ||W_rec||^2, Adam; trajectories and place codes generated on the same device with
torch ops, timed both with its trajectory loop in the step and with trajectories drawn
before timing) runs in the same process; ratios are against the fastest PyTorch row.
Prints a markdown table with the device, and a roofline estimate (matmul FLOPs and
the bytes of the ``[B, T, n_p]`` elementwise passes).
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
import time
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class Case(NamedTuple):
    """One timed mpjax configuration of the brain (or other) variant."""

    unroll: int
    dtype: str  # decoder dtype
    gradient: str
    pad_place: int = 0  # pad the decoder to a multiple of this many cells (0: no)
    reduction: str = "separate"  # PIConfig.loss_reduction
    recurrence: str = "scan"  # PIConfig.recurrence
    loss_kernel: str = "xla"  # PIConfig.loss_kernel
    xla: tuple = ()  # extra XLA compiler options, ((name, value), ...)
    loss_fence: bool = False  # PIConfig.loss_fence
    time_major: bool = False  # PIConfig.time_major


def jax_case(
    variant, cfg, traj_cfg, batch, chunk, repeats, seed=0, pad_place=0, xla=()
):
    import dataclasses

    import jax

    from mpjax.pi import model, sweep, train

    hparams = model.hparams_for_variant(variant, cfg)
    if pad_place:  # the same cells, the decoder padded with masked columns
        n_place = -(-cfg.n_place // pad_place) * pad_place
        cfg = dataclasses.replace(cfg, n_place=n_place)
        hparams = sweep.pad_hparams(hparams, cfg.n_hidden, n_place)
    state = train.init_train_state(jax.random.key(seed), cfg, hparams)
    step_fn = train.make_train_chunk(cfg, traj_cfg, batch, chunk)
    key = jax.random.key(seed + 1)
    t0 = time.perf_counter()
    compiled = step_fn.lower(state, key, hparams).compile(
        compiler_options=dict(xla) or None
    )
    compile_s = time.perf_counter() - t0
    state, metrics = compiled(state, key, hparams)  # warm-up
    jax.block_until_ready((state, metrics))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, metrics = compiled(state, key, hparams)
        jax.block_until_ready((state, metrics))
        times.append(time.perf_counter() - t0)
    per_step = statistics.median(times) / chunk
    return dict(
        compile_s=compile_s,
        step_ms=1e3 * per_step,
        steps_per_s=1.0 / per_step,
        loss=float(metrics["loss"]),
    )


def torch_reference(
    n_hidden,
    n_place,
    batch,
    n_steps,
    repeats,
    steps_per_repeat,
    device,
    compiled=False,
    pregenerated=False,
):
    """Idiomatic PyTorch rate-based PI (Sorscher et al. style), data made on device.

    ``compiled``: wrap the model and the place code in ``torch.compile`` (default
    inductor backend; the trajectory loop stays eager). Its compile time is the excess
    of the warm-up steps over steady steps.

    ``pregenerated``: the trajectories (a Python loop of T small steps, launch-bound
    on a GPU) are drawn before timing, a pool of ``steps_per_repeat`` batches cycled
    through, so the timed step is only place code + forward + backward + Adam: the
    strongest baseline, as a PyTorch user with a data loader would run it (mpjax's
    timed step still samples its own trajectories).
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

    module = RatePI().to(dev)
    net = module
    if compiled:
        net = torch.compile(module)
        place_code = torch.compile(place_code)
    opt = torch.optim.Adam(module.parameters(), lr=1e-4)

    if pregenerated:
        batch_data = itertools.cycle(
            [trajectories() for _ in range(steps_per_repeat)]
        ).__next__
    else:
        batch_data = trajectories

    def step():
        velocity, position = batch_data()
        codes = place_code(position)
        logits = net(velocity, codes[0])
        ce = -(codes[1:] * torch.log_softmax(logits, -1)).sum(-1).mean()
        loss = ce + 1e-4 * (module.rnn.weight_hh_l0**2).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    t0 = time.perf_counter()
    for _ in range(3):
        step()
    sync()
    warmup_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps_per_repeat):
            loss = step()
        sync()
        times.append(time.perf_counter() - t0)
    per_step = statistics.median(times) / steps_per_repeat
    return dict(
        compile_s=warmup_s - 3 * per_step,
        step_ms=1e3 * per_step,
        steps_per_s=1.0 / per_step,
        loss=loss.item(),
    )


def roofline(n_hidden, n_place, batch, n_steps):
    """Matmul FLOPs and elementwise bytes of one training step (fwd + bwd)."""
    bt = batch * n_steps
    flops = 6 * bt * n_hidden * n_place  # decoder fwd + 2 bwd matmuls
    flops += 6 * batch * n_place * n_hidden  # encoder
    flops += 6 * bt * n_hidden * n_hidden  # recurrence
    # elementwise [B, T(+1), n_p] f32 passes: distances, 2 softmaxes, code, logits,
    # log-softmax, CE grad (~12 reads/writes)
    bytes_ = 12 * batch * (n_steps + 1) * n_place * 4
    return flops, bytes_


def run_case(args, variant, case, rows, measured):
    """Time one ``Case``; append ``(name, result)`` to rows and ``(case, result)`` to
    measured. A Pallas case that fails to build is reported in one line and skipped."""
    from mpjax.motion import TrajectoryConfig
    from mpjax.pi.model import PIConfig

    unroll, dtype, gradient, pad_place, reduction, recurrence, loss_k, xla, fence = (
        case[:9]
    )
    cfg = PIConfig(
        n_hidden=args.hidden,
        n_place=args.place_cells,
        unroll=unroll,
        decoder_dtype=dtype,
        gradient=gradient,
        loss_reduction=reduction,
        recurrence=recurrence,
        loss_kernel=loss_k,
        loss_fence=fence,
        time_major=case.time_major,
    )
    traj_cfg = TrajectoryConfig(n_steps=args.steps, unroll=unroll)
    padded = f", cells padded to x{pad_place}" if pad_place else ""
    plural = "s" if reduction == "separate" else ""
    padded += f", {reduction} loss reduction{plural}"
    padded += ", Pallas recurrence" if recurrence == "pallas" else ""
    padded += ", steps behind barriers" if recurrence == "scan-barrier" else ""
    padded += "".join(f", {k}={v}" for k, v in xla)
    padded += ", Pallas decoder + loss" if loss_k == "pallas" else ""
    padded += ", loss backward fenced" if fence else ""
    padded += ", time-major loss" if case.time_major else ""
    name = f"mpjax {variant} ({gradient}, unroll {unroll}, decoder {dtype}"
    name += f"{padded})"
    try:
        r = jax_case(
            variant,
            cfg,
            traj_cfg,
            args.batch,
            args.chunk,
            args.repeats,
            pad_place=pad_place,
            xla=xla,
        )
    except Exception as err:  # noqa: BLE001 - a kernel or option that fails
        if not (recurrence == "pallas" or loss_k == "pallas" or xla):
            raise
        print(f"# FAILED {name}: {type(err).__name__}: {err}"[:3000])
        return
    rows.append((name, r))
    measured.append((case, r))
    print(f"# {rows[-1][0]}: {r}", file=sys.stderr, flush=True)


def fastest(measured) -> Case:
    """The ``Case`` of the most steps/s among ``measured`` ``(case, result)`` pairs:
    the case later options stack on."""
    return max(measured, key=lambda m: m[1]["steps_per_s"])[0]


def xla_options(text: str) -> tuple:
    """``"a=false,b=3"`` -> ``(("a", False), ("b", 3))`` (bools and ints parsed)."""
    out = []
    for item in text.split(","):
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {item!r}")
        value = value.strip()
        if value.lower() in ("true", "false"):
            parsed = value.lower() == "true"
        else:
            try:
                parsed = int(value)
            except ValueError:
                parsed = value
        out.append((name.strip(), parsed))
    return tuple(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny CPU sizes")
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--place-cells", type=int, default=3600)
    parser.add_argument("--batch", type=int, default=200)
    parser.add_argument("--steps", type=int, default=20, help="trajectory length T")
    parser.add_argument(
        "--chunk", type=int, default=200, help="training steps per chunk"
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--variants", default="rate,spike,spike-lt,spike-am,brain")
    parser.add_argument(
        "--unroll",
        default="20,1",
        help="comma list of scan unrolls; all variants get the first, brain gets all",
    )
    parser.add_argument(
        "--bf16",
        action="store_true",
        help="also time bf16 logits (on the fastest step asked for: Pallas > online)",
    )
    parser.add_argument(
        "--gradient",
        default="fused,autodiff",
        help="comma list: all variants get the first, brain also the others",
    )
    parser.add_argument(
        "--pad-place",
        type=int,
        default=0,
        help="also time brain with the decoder padded to a multiple of this many "
        "place cells (the padding masked, as in sweeps)",
    )
    parser.add_argument(
        "--online-loss",
        action="store_true",
        help="also time brain with loss_reduction='online' (one variadic reduction)",
    )
    parser.add_argument(
        "--pallas",
        action="store_true",
        help="also time brain with recurrence='pallas' (persistent recurrence "
        "kernels) and the online loss reduction",
    )
    parser.add_argument(
        "--pallas-loss",
        action="store_true",
        help="also time brain with loss_kernel='pallas' on top of the fastest step "
        "(decoder + cross-entropy kernels that never store the logits)",
    )
    parser.add_argument(
        "--barrier",
        action="store_true",
        help="also time the fastest scan case with recurrence='scan-barrier' (each "
        "step's results behind an optimization barrier)",
    )
    parser.add_argument(
        "--lattice-loss",
        action="store_true",
        help="also time the fastest case with loss_reduction='lattice' (closed-form "
        "normalisers from the lattice's axes, one pass over the cells)",
    )
    parser.add_argument(
        "--window-loss",
        action="store_true",
        help="also time the fastest case with loss_reduction='window' (the code on "
        "each position's window of cells: one pass over the cells, for the "
        "log-sum-exp; the window gathered forward, scattered backward)",
    )
    parser.add_argument(
        "--loss-fence",
        action="store_true",
        help="also time the fastest case with loss_fence=True (the loss backward "
        "rebuilds the place code behind a barrier instead of sharing the forward's)",
    )
    parser.add_argument(
        "--time-major",
        action="store_true",
        help="also time the fastest case with time_major=True (the loss decodes the "
        "recurrence's time-major states: no transposes)",
    )
    parser.add_argument(
        "--xla-option",
        action="append",
        default=[],
        type=xla_options,
        metavar="NAME=VALUE[,NAME=VALUE]",
        help="also time the fastest case compiled with these XLA compiler options "
        "(repeatable: one case each; an option this XLA lacks is reported, skipped)",
    )
    parser.add_argument("--no-torch", action="store_true")
    parser.add_argument(
        "--torch-compile",
        action="store_true",
        help="also time the PyTorch reference under torch.compile",
    )
    args = parser.parse_args(argv)
    if args.smoke:
        args.hidden, args.place_cells, args.batch = 32, 144, 32
        args.chunk, args.repeats = 20, 3

    import jax

    device = jax.devices()[0]
    unrolls = [int(u) for u in args.unroll.split(",")]
    rows = []
    gradients = args.gradient.split(",")
    for variant in args.variants.split(","):
        brain = variant == "brain"
        first = Case(unrolls[0], "float32", gradients[0])
        cases = [first._replace(unroll=u) for u in (unrolls if brain else [])]
        cases = cases or [first]
        if brain:
            cases += [first._replace(gradient=g) for g in gradients[1:]]
        if brain and args.pad_place:
            cases.append(first._replace(pad_place=args.pad_place))
        if brain and args.online_loss:
            cases.append(first._replace(reduction="online"))
        if brain and args.pallas:  # with the online loss reduction (GPU default)
            cases.append(first._replace(recurrence="pallas", reduction="online"))
        measured = []  # (case, result) of this variant: later options stack on the best
        for case in cases:
            run_case(args, variant, case, rows, measured)
        if brain and args.pallas_loss and measured:  # + decoder/loss kernels
            best = fastest(measured)
            run_case(args, variant, best._replace(loss_kernel="pallas"), rows, measured)
        if brain and args.bf16 and measured:  # bf16 logits on the fastest step measured
            best = fastest(measured)
            run_case(args, variant, best._replace(dtype="bfloat16"), rows, measured)
        if brain and args.barrier and measured:  # the fastest scan, steps fenced
            scans = [m for m in measured if m[0].recurrence == "scan"]
            best = fastest(scans or measured)
            barrier = best._replace(recurrence="scan-barrier")
            run_case(args, variant, barrier, rows, measured)
        if brain and args.loss_fence and measured:  # the fastest step, loss fenced
            best = fastest(measured)
            run_case(args, variant, best._replace(loss_fence=True), rows, measured)
        if brain and args.lattice_loss and measured:  # the fastest, lattice loss
            best = fastest(measured)
            # with and without the fence: the lattice loss's single forward pass and
            # its backward build the same Gaussians, which XLA may share again
            for fence in sorted({best.loss_fence, True}):
                lattice = best._replace(reduction="lattice", loss_fence=fence)
                run_case(args, variant, lattice, rows, measured)
        if brain and args.window_loss and measured:  # the fastest, window loss
            best = fastest(measured)  # (no fence: its backward builds no dense code)
            window = best._replace(reduction="window", loss_fence=False)
            run_case(args, variant, window, rows, measured)
        if brain and args.time_major and measured:  # the fastest, time-major loss
            best = fastest(measured)
            run_case(args, variant, best._replace(time_major=True), rows, measured)
        for options in args.xla_option if brain and measured else []:
            best = fastest(measured)
            run_case(args, variant, best._replace(xla=options), rows, measured)
    torch_row = None
    if not args.no_torch:
        try:
            import torch
        except ImportError:
            print("# torch not installed: no PyTorch reference", file=sys.stderr)
        else:
            tdev = (
                "cuda"
                if torch.cuda.is_available() and device.platform == "gpu"
                else "cpu"
            )
            if tdev == "cpu":  # 2 busy cores: more threads oversubscribe (10x slower)
                torch.set_num_threads(1)
            threads = f", {torch.get_num_threads()} thread(s)" if tdev == "cpu" else ""
            modes = ("eager", "torch.compile") if args.torch_compile else ("eager",)
            for mode in modes:
                for pregenerated in (False, True):
                    r = torch_reference(
                        args.hidden,
                        args.place_cells,
                        args.batch,
                        args.steps,
                        args.repeats,
                        max(5, args.chunk // 4),
                        tdev,
                        compiled=mode != "eager",
                        pregenerated=pregenerated,
                    )
                    if mode == "eager":
                        r["compile_s"] = float("nan")
                    data = ", trajectories pre-generated" if pregenerated else ""
                    name = f"PyTorch {torch.__version__} rate reference ({tdev}"
                    rows.append((name + f"{threads}, {mode}{data})", r))
                    print(f"# {rows[-1][0]}: {r}", file=sys.stderr, flush=True)
                    # ratios against the FASTEST PyTorch reference of the run
                    best_torch = torch_row["steps_per_s"] if torch_row else 0.0
                    if r["steps_per_s"] > best_torch:
                        torch_row = r
    flops, bytes_ = roofline(args.hidden, args.place_cells, args.batch, args.steps)
    print(
        f"\nDevice: {device.device_kind} ({device.platform}), jax {jax.__version__}; "
        f"hidden {args.hidden}, {args.place_cells} place cells, batch {args.batch}, "
        f"T {args.steps}, {args.chunk} steps per chunk, median of {args.repeats}; "
        f"{time.strftime('%Y-%m-%d')}\n"
    )
    print(
        "Compile 0.0 s = the program compiled for an earlier variant was reused (the "
        "variants differ only by hparam data).\n"
    )
    print(
        "| case | compile (s) | ms / step | steps / s | vs fastest PyTorch "
        "| TFLOP/s (matmul) |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in rows:
        ratio = (
            (r["steps_per_s"] / torch_row["steps_per_s"]) if torch_row else float("nan")
        )
        tflops = flops * r["steps_per_s"] / 1e12
        print(
            f"| {name} | {r['compile_s']:.1f} | {r['step_ms']:.3f} | "
            f"{r['steps_per_s']:.0f} | {ratio:.1f}x | {tflops:.1f} |"
        )
    print(
        f"\nPer step: {flops / 1e9:.1f} GFLOP of matmuls and ~{bytes_ / 1e6:.0f} MB of "
        "elementwise [B, T, n_p] traffic. On an H100 SXM (~3.35 TB/s HBM, ~400 dense "
        "TF32 TFLOP/s) that bounds a step at about "
        f"{1e3 * (bytes_ / 3.35e12 + flops / 4e14):.3f} ms "
        f"(~{1 / (bytes_ / 3.35e12 + flops / 4e14):.0f} steps/s): "
        "the gap to it is the sum of ~100-250 medium kernels per step (20 sequential "
        "recurrent matmuls each way, the [B, T, n_p] passes): measure it with "
        "benchmarks/profile_pi.py."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
