"""Device time of each part of a PI training step, each timed on its own.

    python benchmarks/pi_parts.py                 # hidden 256, 3600 cells, batch 200
    python benchmarks/pi_parts.py --smoke         # tiny CPU check

Complements ``profile_pi.py`` (which lists kernels) by answering "what would the step
cost without this part": every part runs ``--inner`` times inside one jitted
``lax.fori_loop`` (so the host dispatch is paid once), its inputs perturbed by the loop
carry so XLA cannot hoist the work out of the loop, and every output summed so it
cannot drop any (each time includes one read of the part's outputs). Parts, at the
training sizes (``B`` trajectories of ``T`` steps, ``n_h`` units, ``n_p`` cells):

- ``sampler``: one batch of trajectories (:func:`mpjax.motion.sample_trajectories`).
- ``targets``: the place code ``[B, T, n_p]`` of the positions (normalisers + code).
- ``loss``: the fused cross-entropy and its gradient w.r.t. the ``[B, T, n_p]`` logits.
- ``decoder``: ``latent @ W_dec`` forward + both backward matmuls.
- ``decoder + loss (XLA)``: both together, as the step runs them; on a GPU also
  ``decoder + loss, Pallas kernels`` (:mod:`mpjax.pi.decoder_kernel`, no stored
  logits).
- ``recurrence``: the fused recurrent core, forward + backward (``lax.scan``); on a
  GPU also ``recurrence, Pallas kernels`` (:mod:`mpjax.pi.recurrence_kernel`).
- ``logits: ...``: passes over the ``[B, T, n_p]`` logits alone, the loss passes'
  yardsticks: a plain sum (one read: the memory floor as XLA reaches it), a maximum,
  the log-sum-exp as a maximum then a sum of ``exp`` (two reads), and the fused
  loss's forward alone (``loss forward``).
- ``adam``: one Adam update of the whole parameter tree.
- ``step``: the whole training step (:func:`mpjax.pi.train.update_on_batch`) on a fixed
  batch; ``step, batch sampled inside``: the same with its batch drawn in the step.
- ``train_chunk``: the real training program (:func:`mpjax.pi.train.make_train_chunk`
  of ``--inner`` steps, state donated), per step. Its gap to ``step`` is the cost of
  the training loop around the step (GPU run 7: 0.95 ms vs 0.73 ms in ``pi_train``).

The parts' sum exceeding the step means XLA fuses across them; a part far above its
memory/FLOP floor is the one to rewrite.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _pi_step import add_step_arguments, step_setup  # noqa: E402
from _timing import median_time  # noqa: E402


def _looped(part, inner):
    """Jitted ``inputs -> scalar``: ``part`` run ``inner`` times in a fori_loop."""
    import jax
    import jax.numpy as jnp

    def run(inputs):
        def body(_, carry):
            nudged = jax.tree.map(
                lambda x: (
                    x + (carry * 1e-30).astype(x.dtype)
                    if jnp.issubdtype(x.dtype, jnp.floating)
                    else x
                ),
                inputs,
            )
            out = part(nudged)
            # every output element is consumed: reading one element only would let
            # XLA drop most of the work (a gradient matmul becomes one dot product)
            return carry + sum(
                jnp.sum(leaf.astype(jnp.float32)) for leaf in jax.tree.leaves(out)
            )

        return jax.lax.fori_loop(0, inner, body, jnp.zeros((), jnp.float32))

    return jax.jit(run)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_step_arguments(parser)
    parser.add_argument("--inner", type=int, default=50, help="runs per timed call")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--only",
        default="",
        metavar="WORD[,WORD]",
        help="time only the parts whose names contain one of these words (and the "
        "step, the shares' reference)",
    )
    args = parser.parse_args(argv)
    if args.smoke:
        args.inner, args.repeats = 3, 2
    for name in ("inner", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1")
    cfg, traj_cfg, hparams = step_setup(parser, args)

    import jax
    import jax.numpy as jnp

    from mpjax import optim
    from mpjax.motion import sample_trajectories
    from mpjax.pi import decoder_kernel, fused, model, recurrence_kernel, train

    key_params, key_traj, key_logits, key_bar = jax.random.split(jax.random.key(0), 4)
    state = train.init_train_state(key_params, cfg, hparams)
    params = state.params
    traj = sample_trajectories(key_traj, traj_cfg, args.batch)
    steps = traj.velocity.shape[1]
    place_cfg = cfg.place_cell_config()
    shape = (args.batch, steps, args.place_cells)
    logits = jax.random.normal(key_logits, shape).astype(
        jnp.bfloat16 if args.decoder_dtype == "bfloat16" else jnp.float32
    )
    position = traj.position[:, 1:]
    start_code = train.batch_targets(hparams, cfg, traj.position[:, 0])
    latent0 = model.initial_latent(params, hparams, start_code)
    outputs = model.apply(params, hparams, cfg, traj.velocity, start_code)
    latent = outputs.latent[:, 1:]
    cell, drive_in = model.core_inputs(params, hparams, traj.velocity, latent0)
    cot = [jax.random.normal(k, drive_in.shape) for k in jax.random.split(key_bar, 3)]
    opt = train.make_optimizer(hparams)

    def sample(inp):  # the key depends on the loop carry: not hoisted
        key = jax.random.fold_in(key_traj, inp["x"].astype(jnp.int32))
        return sample_trajectories(key, traj_cfg, args.batch)

    def p_sampler(inp):
        return sample(inp).position

    def p_targets(inp):
        return train.batch_targets(hparams, cfg, inp["position"])

    def cross_entropy(logits, position):  # the fused training loss's own call
        return train.fused_cross_entropy(logits, position, hparams, cfg)

    def p_loss(inp):
        return jax.value_and_grad(cross_entropy)(inp["logits"], inp["position"])

    def p_loss_forward(inp):
        return cross_entropy(inp["logits"], inp["position"])

    def p_logits_sum(inp):
        return jnp.sum(fused.widen(inp["logits"]), axis=-1)

    def p_logits_max(inp):
        return jnp.max(fused.widen(inp["logits"]), axis=-1)

    def p_logits_lse(inp):
        wide = fused.widen(inp["logits"])
        top = jnp.max(wide, axis=-1, keepdims=True)
        return top + jnp.log(jnp.sum(jnp.exp(wide - top), axis=-1, keepdims=True))

    def p_decoder(inp):
        def f(w, lat):
            out = model.decode_logits(
                {"decoder": {"w": w}}, hparams, cfg, lat, mask=False
            )
            return jnp.sum(out.astype(jnp.float32) * inp["logits"])

        return jax.grad(f, argnums=(0, 1))(inp["w"], inp["latent"])

    def decoder_loss(kernel, blocks=decoder_kernel.BLOCKS):
        def f(w, lat):
            if kernel:
                return decoder_kernel.cross_entropy(
                    lat,
                    w,
                    position,
                    hparams.centres,
                    hparams.place_mask,
                    place_cfg,
                    cfg.decoder_dtype,
                    blocks,
                )
            logits = model.decode_logits(
                {"decoder": {"w": w}}, hparams, cfg, lat, mask=False
            )
            return cross_entropy(logits, position)

        return lambda inp: jax.value_and_grad(f, argnums=(0, 1))(
            inp["w"], inp["latent"]
        )

    def p_recurrence(inp):
        def f(c, d, g0):
            outs = fused.recurrence(c, d, g0, cfg.surrogate, cfg.unroll)
            return sum(jnp.sum(o * b) for o, b in zip(outs, cot, strict=True))

        return jax.grad(f, argnums=(0, 1, 2))(inp["cell"], inp["drive"], inp["g0"])

    def p_recurrence_pallas(inp, cols=recurrence_kernel.COLUMNS):
        def f(c, d, g0):
            outs = recurrence_kernel.recurrence(c, d, g0, cfg.surrogate, cols)
            return sum(jnp.sum(o * b) for o, b in zip(outs, cot, strict=True))

        return jax.grad(f, argnums=(0, 1, 2))(inp["cell"], inp["drive"], inp["g0"])

    def p_adam(inp):
        updates, opt_state = opt.update(inp["grads"], inp["opt"], inp["params"])
        return optim.apply_updates(inp["params"], updates), opt_state

    def p_step(inp):
        new, loss, _ = train.update_on_batch(inp["state"], hparams, cfg, inp["traj"])
        return new.params, loss

    def p_step_sampled(inp):  # the batch drawn inside the step, as one sampler call
        new, loss, _ = train.update_on_batch(inp["state"], hparams, cfg, sample(inp))
        return new.params, loss

    parts = {
        "sampler": (p_sampler, {"x": jnp.zeros(())}),
        "targets": (p_targets, {"position": position}),
        "loss": (p_loss, {"logits": logits, "position": position}),
        "loss forward": (p_loss_forward, {"logits": logits, "position": position}),
        "logits: sum over the cells (one read)": (p_logits_sum, {"logits": logits}),
        "logits: maximum over the cells": (p_logits_max, {"logits": logits}),
        "logits: log-sum-exp, maximum then sum of exp": (
            p_logits_lse,
            {"logits": logits},
        ),
        "decoder": (
            p_decoder,
            {"w": params["decoder"]["w"], "latent": latent, "logits": logits},
        ),
        "decoder + loss (XLA)": (
            decoder_loss(False),
            {"w": params["decoder"]["w"], "latent": latent},
        ),
        "decoder + loss, Pallas kernels": (
            decoder_loss(True),
            {"w": params["decoder"]["w"], "latent": latent},
        ),
        "recurrence": (
            p_recurrence,
            {"cell": cell, "drive": drive_in, "g0": latent0},
        ),
        "recurrence, Pallas kernels": (
            p_recurrence_pallas,
            {"cell": cell, "drive": drive_in, "g0": latent0},
        ),
        "adam": (
            p_adam,
            {"grads": params, "opt": state.opt_state, "params": params},
        ),
        "step": (p_step, {"state": state, "traj": traj}),
        "step, batch sampled inside": (
            p_step_sampled,
            {"state": state, "x": jnp.zeros(())},
        ),
    }
    print(
        f"{jax.devices()[0].device_kind}: {args.variant}, hidden {args.hidden}, "
        f"{args.place_cells} cells, batch {args.batch}, T {steps}, unroll "
        f"{args.unroll}, decoder {args.decoder_dtype}, recurrence {args.recurrence}; "
        f"{args.inner} runs per timed "
        f"call, median of {args.repeats}\n"
    )
    words = [w for w in args.only.split(",") if w]
    pallas = not words or any(w in "Pallas kernels" for w in words)
    if jax.default_backend() != "gpu" or not pallas:  # (off a GPU: interpreted)
        del parts["recurrence, Pallas kernels"]
        del parts["decoder + loss, Pallas kernels"]
    else:  # other block sizes of both kernel families
        other = decoder_kernel.Blocks(64, 64, 32)  # half the programs of the default
        parts["decoder + loss, Pallas kernels, blocks 64/64/32"] = (
            decoder_loss(True, other),
            parts["decoder + loss (XLA)"][1],
        )
        for cols in (32, 128):
            parts[f"recurrence, Pallas kernels, {cols}-unit blocks"] = (
                functools.partial(p_recurrence_pallas, cols=cols),
                parts["recurrence"][1],
            )
        try:
            # the two recurrences on the same inputs, before timing either
            args_ = (cell, drive_in, latent0)
            scan_out = jax.jit(
                lambda *a: fused.recurrence(*a, cfg.surrogate, cfg.unroll)
            )
            kernel_out = jax.jit(
                lambda *a: recurrence_kernel.recurrence(*a, cfg.surrogate)
            )
            a, b = scan_out(*args_), kernel_out(*args_)
            ga = jax.jit(p_recurrence)(parts["recurrence"][1])
            gb = jax.jit(p_recurrence_pallas)(parts["recurrence"][1])
            rel = [
                float(jnp.max(jnp.abs(x - y)) / jnp.maximum(jnp.max(jnp.abs(x)), 1e-30))
                for x, y in zip(jax.tree.leaves(ga), jax.tree.leaves(gb), strict=True)
            ]
            print(
                "Pallas vs scan recurrence, same inputs: membrane max |diff| "
                f"{float(jnp.max(jnp.abs(a[0] - b[0]))):.2e}, spikes differing "
                f"{float(jnp.mean(a[1] != b[1])):.2e} of elements, gradients max "
                f"relative diff {max(rel):.2e} (per leaf: "
                + ", ".join(f"{r:.1e}" for r in rel)
                + ")\n"
            )
        except Exception as err:  # noqa: BLE001 - report the kernel failure, go on
            print(f"Pallas recurrence failed: {type(err).__name__}: {err}"[:2000])
            for name in [n for n in parts if "Pallas" in n]:
                del parts[name]
            if cfg.recurrence == "pallas":
                raise
    if words:
        parts = {
            n: p for n, p in parts.items() if n == "step" or any(w in n for w in words)
        }
    print("| part | compile (s) | us / run | share of step |")
    print("|---|---:|---:|---:|")
    runs = {}  # name -> a blocking call of --inner training steps (or part runs)
    for name, (part, inputs) in parts.items():
        fn = _looped(part, args.inner)
        runs[name] = lambda f=fn, x=inputs: jax.block_until_ready(f(x))
    # the real training program: train_chunk of --inner steps (state threaded and
    # donated, batches drawn in blocks, metrics once per chunk); and the same with the
    # hparams folded in as constants (as the parts above have them), to see whether
    # the gap is XLA simplifying masks and variant flags it can see
    chunk = train.make_train_chunk(cfg, traj_cfg, args.batch, args.inner)
    chunk_const = jax.jit(
        lambda st, key: train.train_chunk(
            st, key, hparams, cfg, traj_cfg, args.batch, args.inner
        ),
        donate_argnums=(0,),
    )
    programs = {
        "train_chunk (the training program)": lambda st: chunk(st, key_traj, hparams),
        "train_chunk, hparams as constants": lambda st: chunk_const(st, key_traj),
    }
    if words:
        programs = {n: p for n, p in programs.items() if any(w in n for w in words)}
    for name, program in programs.items():
        carry = {"state": jax.tree.map(jnp.copy, state)}

        def run_chunk(program=program, carry=carry):
            carry["state"], metrics = program(carry["state"])
            jax.block_until_ready(metrics)

        runs[name] = run_chunk
    # the step first, so that every row prints (with its share) as soon as it is
    # measured: a run cut off at its time limit keeps the rows it finished
    step_us = None
    for name in ["step"] + [n for n in runs if n != "step"]:
        start = time.perf_counter()
        runs[name]()  # the first call compiles; then the median
        compile_s = time.perf_counter() - start
        us = 1e6 * median_time(runs[name], args.repeats) / args.inner
        step_us = step_us or us
        print(f"| {name} | {compile_s:.1f} | {us:.1f} | {100 * us / step_us:.0f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
