"""Benchmark: T(k), C(k), H(k), LCMC(k) for all k = 5..100 (step 5) vs sklearn.

    python -m benchmarks.metrics                # n = 10,000, 256-d latents
    python -m benchmarks.metrics --n 20000      # memory check at n = 20,000
    python -m benchmarks.metrics --smoke        # seconds on CPU

Prints a markdown table: device, compile time apart from steady state (median of
repeats after ``block_until_ready``; wall and process CPU seconds, the latter telling
more on a shared CPU) for each rank kernel, the compiled temporary memory, and the
sklearn baseline measured in the same run (``trustworthiness`` for T and, with the
arguments swapped, for C, at one k; ``--sklearn-ks`` times more k values).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks._timing import device_line


def make_data(n: int, dim: int, seed: int = 0):
    """Positions ``[n, 2]`` in a 2 m arena and a noisy nonlinear 256-d code of them."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, 2.0, size=(n, 2)).astype(np.float32)
    freqs = rng.normal(scale=2.0, size=(2, dim)).astype(np.float32)
    phases = rng.uniform(0, 2 * np.pi, size=(dim,)).astype(np.float32)
    latent = np.cos(pos @ freqs + phases) + 0.3 * rng.normal(size=(n, dim))
    return pos, latent.astype(np.float32)


def time_ours(X, Z, ks, method, block_size, repeats):
    import jax

    from mpjax.metrics.neighborhood import auto_block_size, neighborhood_scores

    n = X.shape[0]
    block = block_size or auto_block_size(n)
    Xd, Zd = jax.device_put(X), jax.device_put(Z)
    t0 = time.perf_counter()
    out = neighborhood_scores(Xd, Zd, ks, block_size=block, method=method)
    jax.block_until_ready(out)
    first = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = neighborhood_scores(Xd, Zd, ks, block_size=block, method=method)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    steady = statistics.median(times)
    scores = {k: np.asarray(v) for k, v in out.items()}
    return scores, first - steady, steady, statistics.median(cpu), block


def temp_memory_bytes(n, dim, ks, method, block_size):
    """Compiled temporary memory of the kernel (no run), or None if unavailable."""
    import jax
    import jax.numpy as jnp

    from mpjax.metrics.neighborhood import auto_block_size, per_sample_sums

    block = block_size or auto_block_size(n)
    x = jax.ShapeDtypeStruct((n, 2), jnp.float32)
    z = jax.ShapeDtypeStruct((n, dim), jnp.float32)
    try:
        compiled = per_sample_sums.lower(x, z, ks, block, method).compile()
        stats = compiled.memory_analysis()
        return int(stats.temp_size_in_bytes + stats.output_size_in_bytes)
    except Exception:  # noqa: BLE001 - memory analysis is backend-dependent
        return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.metrics", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--dim", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", default="count,sort")
    parser.add_argument("--block-size", type=int, default=None)
    parser.add_argument(
        "--sklearn-ks",
        type=int,
        default=1,
        help="how many of the k values sklearn is timed on (each: T and C)",
    )
    parser.add_argument("--no-sklearn", action="store_true")
    parser.add_argument("--smoke", action="store_true", help="n = 500, 1 repeat")
    args = parser.parse_args(argv)
    if args.smoke:
        args.n, args.dim, args.repeats = 500, 32, 1
    if args.n < 101:
        parser.error(f"--n must be > 100 (k goes to 100), got {args.n}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")

    from mpjax.metrics.neighborhood import resolve_method

    ks = tuple(range(5, 101, 5))
    X, Z = make_data(args.n, args.dim)
    print(
        f"Neighbourhood metrics on {device_line()}: n = {args.n}, latent dim = "
        f"{args.dim}, float32, k = 5..100 step 5 (20){' (smoke)' if args.smoke else ''}"
        "\n"
    )

    rows, ours = [], {}
    for method in args.methods.split(","):
        method = resolve_method(method.strip())
        scores, compile_s, steady_s, cpu_s, block = time_ours(
            X, Z, ks, method, args.block_size, args.repeats
        )
        mem = temp_memory_bytes(args.n, args.dim, ks, method, args.block_size)
        ours[method] = scores
        mem_text = f"{mem / 2**30:.2f} GiB" if mem is not None else "n/a"
        rows.append(
            f"| mpjax `{method}` (block {block}), all 20 k: T, C, H, LCMC "
            f"| {compile_s:.2f} | {steady_s:.3f} | {cpu_s:.2f} | {mem_text} |"
        )
    sk_rows, parity = [], []
    try:
        from sklearn.manifold import trustworthiness
    except ImportError:
        if not args.no_sklearn:
            print(
                "scikit-learn is not installed: no baseline (pip install scikit-learn)"
            )
        args.no_sklearn = True
    if not args.no_sklearn:
        total = 0.0
        for k in ks[-args.sklearn_ks :][::-1]:
            t0, c0 = time.perf_counter(), time.process_time()
            t_val = trustworthiness(X, Z, n_neighbors=k)
            t_time, t_cpu = time.perf_counter() - t0, time.process_time() - c0
            t0, c0 = time.perf_counter(), time.process_time()
            c_val = trustworthiness(Z, X, n_neighbors=k)
            c_time, c_cpu = time.perf_counter() - t0, time.process_time() - c0
            total += t_time + c_time
            i = ks.index(k)
            for method, scores in ours.items():
                parity.append(
                    (
                        method,
                        k,
                        abs(scores["T"][i] - t_val),
                        abs(scores["C"][i] - c_val),
                    )
                )
            sk_rows.append(
                f"| sklearn, k = {k}: T only | - | {t_time:.3f} | {t_cpu:.2f} "
                "| n x n int64 |"
            )
            sk_rows.append(
                f"| sklearn, k = {k}: T and C | - | {t_time + c_time:.3f} "
                f"| {t_cpu + c_cpu:.2f} | - |"
            )
        if args.sklearn_ks < len(ks):
            per_k = total / args.sklearn_ks
            sk_rows.append(
                f"| sklearn, all 20 k: T and C (extrapolated: 20 x measured mean) "
                f"| - | {20 * per_k:.1f} (not measured) | - | - |"
            )
        else:
            sk_rows.append(f"| sklearn, all 20 k: T and C | - | {total:.1f} | - | - |")
    print(
        "| computation | compile (s) | steady wall (s) | steady CPU (s) | temp memory |"
    )
    print("|---|---:|---:|---:|---:|")
    print("\n".join(rows + sk_rows))
    if parity:
        print("\nparity with sklearn (|ours - sklearn|; float32 distances vs float64):")
        for method, k, dt, dc in parity:
            print(f"- {method}, k = {k}: T {dt:.2e}, C {dc:.2e}")
    if len(ours) > 1:
        a, b = list(ours.values())[:2]
        diff = max(float(np.max(np.abs(a[key] - b[key]))) for key in a)
        print(f"\nmax |count - sort| over T, C, H, LCMC and all k: {diff:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
