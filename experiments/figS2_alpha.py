"""Supplementary Figure 2: brain-inspired PI across the latent integration factor alpha.

Error and ratemaps per alpha (256 hidden / 3600 cells). Paper: the error stays low over
a broad range of alpha, and spatial responses change smoothly from grid-like to
place-like as alpha increases. The paper does not list its alpha values; we use
0.1 .. 0.9 (our default alpha is 0.5).

    python -m experiments.figS2_alpha            # full (GPU)
    python -m experiments.figS2_alpha --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments import _common as C
from experiments import _style as style

NAME = "figS2_alpha"
ALPHAS = (0.1, 0.3, 0.5, 0.7, 0.8, 0.9)


def configs() -> list[dict]:
    return [
        {"variant": "brain", "n_hidden": 256, "n_place": 3600, "alpha": a}
        for a in ALPHAS
    ]


def report(results: list, meta: dict, out_dir: Path) -> str:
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
    C.store_figure_data(out_dir, results, ratemap_units=8)
    names = figures(C.load_figure_data(out_dir), out_dir)
    lines += [
        "## Figures",
        "",
        "Error vs alpha (Supp. Fig. 2a; mean over seeds, 95 % t interval, each seed): "
        f"![error]({names['error']})",
        "",
        "Ratemaps of the 8 most hexagonal units per alpha, seed 0 (Supp. Fig. 2b): "
        f"![ratemaps]({names['ratemaps']})",
        "",
    ]
    text = "\n".join(lines)
    C.write_report(out_dir, text)
    return text


def error_figure(rows, out_dir: Path, seeds=None) -> str:
    """``error_vs_alpha.png``: the test error per alpha, mean over seeds with its
    95 % t interval; ``rows`` is ``[(alpha, interval)]``, ``seeds`` optionally
    ``[(alpha, [error per seed])]`` drawn as faint points (at most five seeds)."""
    fig, axes = style.figure(1, 1, width=4.6, panel_height=2.7)
    ax = axes[0, 0]
    ax.errorbar(
        [a for a, _ in rows],
        [e.mean for _, e in rows],
        yerr=[C.half_width(e) for _, e in rows],
        marker="o",
        color=style.PI_COLORS["brain"],
        capsize=2.5,
        ms=4.5,
        label="brain-inspired",
    )
    for a, values in seeds or ():
        if len(values) <= style.SEED_POINTS:
            ax.plot([a] * len(values), values, "o", color="black", alpha=0.3, ms=2.5)
    ax.set(xlabel="alpha", ylabel="test error (cm)")
    return C.save_figure(fig, out_dir / "error_vs_alpha.png")


def figures(results: list, out_dir: Path) -> dict[str, str]:
    """Draw the report's figures from ``results`` (a sweep's or
    :func:`experiments._common.load_figure_data`'s) into ``out_dir``; returns
    ``{figure: file name}``."""
    C.pyplot()
    alphas = [a for a in ALPHAS if C.select(results, alpha=a)]
    errors = [
        (a, [C.final_error(r) for r in C.select(results, alpha=a)]) for a in alphas
    ]
    names = {
        "error": error_figure(
            [(a, C.seed_interval(e)) for a, e in errors], out_dir, errors
        )
    }
    fig, axes = style.figure(len(alphas), 8, width=5.6, panel_height=0.68)
    for row, a in zip(axes, alphas, strict=True):
        rs = C.select(results, alpha=a, seed=0)
        if rs and rs[0].evals:
            C.plot_ratemaps(row, rs[0].evals[-1][1], 8, f"alpha {a:g}")
    names["ratemaps"] = C.save_figure(fig, out_dir / "ratemaps.png")
    return names


def redraw(out_dir: Path) -> list[str]:
    """Redraw the figures of the report in ``out_dir`` from its figure data; a report
    without it gets its error-vs-alpha figure redrawn from its table (no seed points;
    the ratemaps stay as they are)."""
    out_dir = Path(out_dir)
    if C.has_figure_data(out_dir):
        return list(figures(C.load_figure_data(out_dir), out_dir).values())
    C.pyplot()
    n = C.report_seeds(out_dir)
    rows = [
        (float(row["alpha"]), C.parse_interval(row["test error (cm)"], n))
        for row in C.report_table(out_dir, "Test error")
    ]
    return [error_figure(rows, out_dir)]


def main(argv=None) -> int:
    return C.main(NAME, __doc__, configs, report, argv, redraw=redraw)


if __name__ == "__main__":
    from mpjax.errors import run_script

    sys.exit(run_script(main, NAME))
