"""``mpjax metrics ...``: map metrics on any arrays a user brings.

- ``mpjax metrics neighborhood LATENTS.npy POSITIONS.npy --k 5,10,20`` prints a table of
  T(k), C(k), H(k) and LCMC(k) and writes ``neighborhood.json``, ``neighborhood.csv``
  and ``neighborhood.png`` (H(k) and LCMC(k) curves) to ``--out``.
- ``mpjax metrics gridness POSITIONS.npy ACTIVATIONS.npy`` bins the activations into
  rate maps, prints the units with the highest hexagonal grid scores and writes
  ``gridness.json`` and ``gridness.png`` (rate maps of the top units) to ``--out``.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from mpjax.errors import UserError, require

DEFAULT_KS = tuple(range(5, 101, 5))


def parse_ks(text: str) -> tuple[int, ...]:
    """``"5,10,20"`` or ``"5:100:5"`` (start:stop:step, stop included) -> ints."""
    text = text.strip()
    try:
        if ":" in text:
            parts = [int(p) for p in text.split(":")]
            require(len(parts) == 3 and parts[2] > 0, "bad range")
            return tuple(range(parts[0], parts[1] + 1, parts[2]))
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except (ValueError, UserError):
        raise UserError(
            f"--k must be a list like 5,10,20 or a range like 5:100:5, got {text!r}"
        ) from None
    require(len(values) > 0, "--k is empty")
    return values


def load_array(spec: str, what: str) -> np.ndarray:
    """Load ``FILE.npy``, ``FILE.npz`` (one array) or ``FILE.npz:KEY``.

    Raises:
        UserError: missing, unreadable or ambiguous files.
    """
    path, key = spec, None
    if ".npz:" in spec:
        path, key = spec.rsplit(":", 1)
    p = Path(path)
    require(p.is_file(), f"{what} file not found: {p}")
    try:
        data = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
        raise UserError(f"cannot read {what} file {p}: {err}") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        with data:
            names = list(data.files)
            if key is None:
                require(
                    len(names) == 1,
                    f"{what} file {p} holds {len(names)} arrays {names}; "
                    f"name one as {p}:KEY",
                )
                key = names[0]
            require(key in names, f"{what} file {p} has no array {key!r} ({names})")
            try:
                arr = data[key]
            except (ValueError, OSError, zipfile.BadZipFile) as err:
                raise UserError(f"cannot read {what} array {key!r}: {err}") from None
    else:
        arr = data
    require(
        np.issubdtype(arr.dtype, np.number) and not np.iscomplexobj(arr),
        f"{what} must be a real numeric array, got dtype {arr.dtype} in {p}",
    )
    return arr


def _plot(path: Path, ks, scores, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_figure

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key, label in (
        (axes[0], "H", "H(k) (harmonic mean of T and C)"),
        (axes[1], "LCMC", "LCMC(k)"),
    ):
        ax.plot(ks, scores[key], marker="o", ms=3)
        ax.set_xlabel("neighbourhood size k")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[1].axhline(0.0, color="grey", lw=0.8, ls="--")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_write_figure(path, fig, dpi=120, bbox_inches=None)
    plt.close(fig)


def run_neighborhood(args) -> int:
    from mpjax.io import atomic_write_json, atomic_write_text

    latents = load_array(args.latents, "latents")
    positions = load_array(args.positions, "positions")
    require(latents.ndim >= 1 and latents.shape[0] > 0, "latents array is empty")
    require(
        positions.ndim == 2,
        f"positions must be a 2-D array [n, d], got shape {positions.shape}",
    )
    require(
        latents.shape[0] == positions.shape[0],
        f"latents have {latents.shape[0]} samples but positions have "
        f"{positions.shape[0]}",
    )
    latents = latents.reshape(latents.shape[0], -1)
    n_total = latents.shape[0]
    max_samples = 500 if args.smoke else args.max_samples
    if max_samples is not None:
        require(max_samples >= 3, f"--max-samples must be >= 3, got {max_samples}")
    if max_samples is not None and n_total > max_samples:
        pick = np.sort(
            np.random.default_rng(args.seed).choice(n_total, max_samples, replace=False)
        )
        latents, positions = latents[pick], positions[pick]
    n = latents.shape[0]
    if args.k is None:
        ks = tuple(k for k in DEFAULT_KS if k < n / 2) or (max(1, (n - 1) // 2),)
    else:
        ks = parse_ks(args.k)

    from mpjax.metrics.neighborhood import neighborhood_scores, validate_inputs

    ks = validate_inputs(positions, latents, ks)
    scores = neighborhood_scores(
        positions, latents, ks, block_size=args.block_size, method=args.method
    )
    scores = {key: np.asarray(v, np.float64) for key, v in scores.items()}
    lines = [f"n = {n} samples (of {n_total}), latent dim {latents.shape[1]}", ""]
    lines.append("| k | T(k) | C(k) | H(k) | LCMC(k) |")
    lines.append("|---:|---:|---:|---:|---:|")
    for i, k in enumerate(ks):
        lines.append(
            f"| {k} | {scores['T'][i]:.4f} | {scores['C'][i]:.4f} | "
            f"{scores['H'][i]:.4f} | {scores['LCMC'][i]:.4f} |"
        )
    lines.append(
        f"| mean | {scores['T'].mean():.4f} | {scores['C'].mean():.4f} | "
        f"{scores['H'].mean():.4f} | {scores['LCMC'].mean():.4f} |"
    )
    print("\n".join(lines))
    out = Path(args.out)
    record = {
        "latents": str(args.latents),
        "positions": str(args.positions),
        "n": n,
        "n_total": n_total,
        "k": list(ks),
        **{key: scores[key].tolist() for key in ("T", "C", "H", "LCMC")},
    }
    atomic_write_json(out / "neighborhood.json", record)
    csv = ["k,T,C,H,LCMC"] + [
        f"{k},{scores['T'][i]:.6f},{scores['C'][i]:.6f},{scores['H'][i]:.6f},"
        f"{scores['LCMC'][i]:.6f}"
        for i, k in enumerate(ks)
    ]
    atomic_write_text(out / "neighborhood.csv", "\n".join(csv) + "\n")
    _plot(out / "neighborhood.png", ks, scores, f"{Path(args.latents).name} (n={n})")
    print(f"\nwrote {out / 'neighborhood.json'}, .csv and .png")
    return 0


def parse_bounds(text: str | None, positions: np.ndarray):
    """``"xmin,xmax,ymin,ymax"`` (metres) or, if None, the positions' extent."""
    if text is None:
        finite = positions[np.all(np.isfinite(positions), axis=1)]
        require(len(finite) > 0, "positions contain no finite sample")
        lo, hi = finite.min(0), finite.max(0)
        return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    require(
        len(values) == 4 and values[0] < values[1] and values[2] < values[3],
        f"--bounds must be xmin,xmax,ymin,ymax with min < max, got {text!r}",
    )
    return values


def _plot_maps(path: Path, maps, hexagonal, square, order) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_figure

    cols = min(8, len(order))
    rows = -(-len(order) // cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(1.6 * cols, 1.8 * rows), squeeze=False
    )
    for ax in axes.ravel():
        ax.axis("off")
    for ax, u in zip(axes.ravel(), order, strict=False):
        ax.imshow(maps[u].T, origin="lower", cmap="jet")
        ax.set_title(f"{u}: {hexagonal[u]:.2f}/{square[u]:.2f}", fontsize=7)
    fig.suptitle("unit: hexagonal/square grid score", fontsize=8)
    fig.tight_layout()
    atomic_write_figure(path, fig, dpi=110, bbox_inches=None)
    plt.close(fig)


def run_gridness(args) -> int:
    from mpjax.io import atomic_write_json

    positions = load_array(args.positions, "positions")
    activations = load_array(args.activations, "activations")
    require(
        positions.ndim == 2 and positions.shape[1] == 2,
        f"positions must be [N, 2], got shape {positions.shape}",
    )
    if activations.ndim == 1:
        activations = activations[:, None]
    require(
        activations.ndim == 2 and activations.shape[0] == positions.shape[0],
        f"activations must be [N, U] with N = {positions.shape[0]}, got shape "
        f"{activations.shape}",
    )
    n_bins = 10 if args.smoke else args.bins
    require(n_bins >= 4, f"--bins must be >= 4, got {n_bins}")
    require(args.top >= 1, f"--top must be >= 1, got {args.top}")
    if args.smoke:
        activations = activations[:, :16]
    bounds = parse_bounds(args.bounds, positions)

    from mpjax.metrics import gridness

    maps = gridness.ratemaps(positions, activations, bounds, n_bins)
    hexagonal, square = (np.asarray(v, np.float64) for v in gridness.grid_scores(maps))
    maps = np.asarray(maps)
    order = np.argsort(-hexagonal, kind="stable")[: args.top]
    print(f"{activations.shape[1]} units, {n_bins} x {n_bins} bins, bounds {bounds}")
    print("| unit | hexagonal | square |\n|---:|---:|---:|")
    for u in order:
        print(f"| {u} | {hexagonal[u]:.3f} | {square[u]:.3f} |")
    frac = float(np.mean(hexagonal > args.threshold))
    print(f"\nfraction of units with hexagonal score > {args.threshold}: {frac:.3f}")
    out = Path(args.out)
    atomic_write_json(
        out / "gridness.json",
        {
            "bounds": list(bounds),
            "n_bins": n_bins,
            "hexagonal": hexagonal.tolist(),
            "square": square.tolist(),
            "threshold": args.threshold,
            "fraction_above_threshold": frac,
        },
    )
    _plot_maps(out / "gridness.png", maps, hexagonal, square, order)
    print(f"wrote {out / 'gridness.json'} and gridness.png")
    return 0


def register(subparsers) -> None:
    """Add ``mpjax metrics ...`` to the ``mpjax`` command."""
    parser = subparsers.add_parser(
        "metrics", help="cognitive-map metrics on saved arrays"
    )
    sub = parser.add_subparsers(dest="metrics_command", metavar="METRIC")
    sub.required = True
    nb = sub.add_parser(
        "neighborhood",
        help="T(k), C(k), H(k), LCMC(k) of latents against positions",
        description=(
            "Neighbourhood preservation of LATENTS ([n, ...], flattened per sample) "
            "with respect to POSITIONS ([n, d]): prints a table and writes "
            "neighborhood.json/.csv/.png to --out. Files: .npy, .npz with one array, "
            "or FILE.npz:KEY."
        ),
    )
    nb.add_argument("latents", help="latent states, .npy/.npz, shape [n, ...]")
    nb.add_argument("positions", help="true positions, .npy/.npz, shape [n, d]")
    nb.add_argument(
        "--k",
        default=None,
        help="neighbourhood sizes: 5,10,20 or 5:100:5 (default 5..100 step 5, < n/2)",
    )
    nb.add_argument("--out", default="mpjax-metrics", help="output folder")
    nb.add_argument(
        "--max-samples",
        type=int,
        default=None,
        help="evaluate a random subset of this many samples (default: all)",
    )
    nb.add_argument("--seed", type=int, default=0, help="seed of --max-samples")
    nb.add_argument("--block-size", type=int, default=None, help="rows per block")
    nb.add_argument(
        "--method",
        choices=("auto", "count", "sort"),
        default="auto",
        help="rank kernel (same result; count is faster on CPU, sort on GPU)",
    )
    nb.add_argument(
        "--smoke", action="store_true", help="tiny run: a random subset of 500 samples"
    )
    nb.set_defaults(func=run_neighborhood)

    gr = sub.add_parser(
        "gridness",
        help="rate maps and hexagonal/square grid scores of unit activations",
        description=(
            "Bin ACTIVATIONS [N, U] at POSITIONS [N, 2] into rate maps and score each "
            "unit (Banino et al. 2018 ring-mask method); prints the top units and "
            "writes gridness.json/.png to --out."
        ),
    )
    gr.add_argument("positions", help="positions, .npy/.npz, shape [N, 2] (metres)")
    gr.add_argument("activations", help="activations, .npy/.npz, shape [N, U]")
    gr.add_argument(
        "--bounds", default=None, help="xmin,xmax,ymin,ymax (default: data extent)"
    )
    gr.add_argument("--bins", type=int, default=20, help="bins per axis")
    gr.add_argument("--top", type=int, default=16, help="units to list and plot")
    gr.add_argument("--threshold", type=float, default=0.3, help="grid-cell cut-off")
    gr.add_argument("--out", default="mpjax-metrics", help="output folder")
    gr.add_argument("--smoke", action="store_true", help="16 units, 10 x 10 bins")
    gr.set_defaults(func=run_gridness)
