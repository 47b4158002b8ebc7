"""Supplementary Figure 2: brain-inspired PI across the latent integration factor alpha.

Error and ratemaps per alpha (256 hidden / 3600 cells). Paper: the error stays low over
a broad range of alpha, and spatial responses change smoothly from grid-like to
place-like as alpha increases. The paper does not list its alpha values; we use
0.1 .. 0.9 (our default alpha is 0.5).

    python experiments/figS2_alpha.py            # full (GPU)
    python experiments/figS2_alpha.py --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import _common as C  # noqa: E402

NAME = "figS2_alpha"
ALPHAS = (0.1, 0.3, 0.5, 0.7, 0.8, 0.9)


def configs() -> list[dict]:
    return [
        {"variant": "brain", "n_hidden": 256, "n_place": 3600, "alpha": a}
        for a in ALPHAS
    ]


def report(results: list, meta: dict, out_dir: Path) -> str:
    plt = C.pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [
        C.header(
            "Supplementary Figure 2: alpha sweep (brain-inspired, 256 / 3600)", meta
        )
    ]
    lines += [
        "## Test error and spatial structure per alpha",
        "",
        "| alpha | test error (cm) | hex gridness (mean / frac > 0.3) | square "
        "gridness (mean) "
        "| field fraction (place-like = small) |",
        "| --- | --- | --- | --- | --- |",
    ]
    rows = []
    for a in ALPHAS:
        rs = C.select(results, alpha=a)
        if not rs:
            continue
        err = C.seed_interval([C.final_error(r) for r in rs])
        grid = [C.gridness_summary(r.evals[-1][1]) for r in rs if r.evals]
        field = C.seed_interval(
            [C.place_field_fraction(r.evals[-1][1]) for r in rs if r.evals]
        )
        hm = C.seed_interval([g["hex_mean"] for g in grid])[0]
        hf = C.seed_interval([g["hex_frac"] for g in grid])[0]
        sm = C.seed_interval([g["square_mean"] for g in grid])[0]
        rows.append((a, err))
        lines.append(
            f"| {a:g} | {C.fmt_interval(err)} | {C.fmt(hm)} / {C.fmt(hf)} "
            f"| {C.fmt(sm)} | {C.fmt_interval(field, digits=3)} |"
        )
    lines += [
        "",
        "Field fraction: mean over units of the fraction of the arena where the "
        "ratemap "
        "exceeds half its range (our measure of place-likeness; the paper shows "
        "ratemaps).",
        "",
        "Paper (Supp. Fig. 2a): error stays consistently low across alpha; (2b) "
        "responses "
        "go smoothly from grid-like to place-like as alpha increases.",
        "",
    ]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.errorbar(
        [a for a, _ in rows],
        [e.mean for _, e in rows],
        yerr=[C.half_width(e) for _, e in rows],
        marker="o",
        capsize=2,
    )
    ax.set(xlabel="alpha", ylabel="test error (cm)")
    err_png = C.save_figure(fig, out_dir / "error_vs_alpha.png")
    fig, axes = plt.subplots(len(rows), 8, figsize=(8, 1.1 * len(rows)), squeeze=False)
    for row, (a, _) in zip(axes, rows, strict=True):
        rs = C.select(results, alpha=a, seed=0)
        if rs and rs[0].evals:
            C.plot_ratemaps(row, rs[0].evals[-1][1], 8, f"alpha {a:g}")
    maps = C.save_figure(fig, out_dir / "ratemaps.png")
    lines += [
        "## Figures",
        "",
        f"Error vs alpha (Supp. Fig. 2a): ![error]({err_png})",
        "",
        "Ratemaps of the 8 most hexagonal units per alpha, seed 0 (Supp. Fig. 2b): "
        f"![ratemaps]({maps})",
        "",
    ]
    text = "\n".join(lines)
    C.write_report(out_dir, text)
    return text


def main(argv=None) -> int:
    return C.main(NAME, __doc__, configs, report, argv)


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
