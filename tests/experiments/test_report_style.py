"""The report figures, rendered from tiny fake results: every file is written, the
spread over seeds is drawn where there are several seeds (error bars, bands) and not
where there is one, no two text labels overlap, and the PI figures redraw from their
stored figure data without a sweep."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.container import ErrorbarContainer

from experiments import _common as C
from experiments import _style as style
from experiments import fig3_pi_variants as F3
from experiments import fig4_capacity as F4
from experiments import figS1_convergence as S1
from experiments import figS2_alpha as S2
from mpjax.pc import summary as S


def fake_pi_results(configs, seeds, eval_steps, n_chunks=12, units=12, bins=6):
    """ConfigResults as a sweep returns them, with random but plausible values."""
    rng = np.random.default_rng(0)
    step = np.arange(1, n_chunks + 1) * 5000
    out = []
    for config in configs:
        level = rng.uniform(1.0, 3.0)
        for seed in range(seeds):
            history = {
                "error_cm": level * (1 + 20 * np.exp(-step / 1e4))
                + rng.uniform(0, 0.2, n_chunks),
                "loss_mean": 4.4
                + 3 * np.exp(-step / 1e4)
                + rng.uniform(0, 0.05, n_chunks),
            }
            evals = []
            for s in eval_steps:
                values = {
                    "error_cm": np.float32(level + rng.uniform(0, 0.3)),
                    "hex": rng.uniform(-0.5, 0.8, units).astype(np.float32),
                    "square": rng.uniform(-0.5, 0.8, units).astype(np.float32),
                    "ratemaps": rng.random((units, bins, bins)).astype(np.float32),
                }
                evals.append((s, values))
            if seed == 0:  # a decoded trajectory, as store_figure_data keeps it
                walk = np.cumsum(rng.normal(0, 0.05, (1, 11, 2)), axis=1)
                evals[-1][1].update(
                    trajectory_true=walk,
                    trajectory_decoded=walk[:, 1:] + 0.02,
                    arena_size=2.2,
                )
            out.append(
                C.ConfigResult(
                    len(out),
                    f"c{len(out)}",
                    {**config, "seed": seed},
                    step,
                    history,
                    evals,
                )
            )
    return out


def fake_pc_rows(seeds):
    """``[(label, {seed: summary})]`` of the five self-motion sources."""
    rng = np.random.default_rng(1)
    ks = [5, 10, 20, 50]
    rows = []
    for i, kind in enumerate(("none", "velocity", "rate-pi", "brain-pi", "oracle")):
        per_seed = {}
        for seed in range(seeds):
            h = (np.linspace(0.2, 0.8, 4) + 0.05 * i + rng.uniform(0, 0.03, 4)).tolist()
            lcmc = np.linspace(0.1, 0.3, 4) + 0.04 * i + rng.uniform(0, 0.02, 4)
            lcmc = lcmc.tolist()
            per_seed[seed] = dict(
                ks=ks,
                H=h,
                LCMC=lcmc,
                H_mean=float(np.mean(h)),
                LCMC_mean=float(np.mean(lcmc)),
                position_error_m=0.5 - 0.04 * i + rng.uniform(0, 0.03),
                next_image_error=1e-4 * (1 + 0.1 * i + rng.uniform(0, 0.05)),
            )
        rows.append((S.LABELS[kind], per_seed))
    return rows


def _texts(fig):
    """The figure's drawn, non-empty text labels."""
    texts = list(fig.texts)
    for legend in fig.legends:
        texts += legend.get_texts()
    for ax in fig.axes:
        texts += [ax.title, ax._left_title, ax._right_title]
        texts += [ax.xaxis.label, ax.yaxis.label, *ax.texts]
        for axis in (ax.xaxis, ax.yaxis):
            texts += _drawn_tick_labels(axis)
            texts.append(axis.get_offset_text())
        if ax.get_legend() is not None:
            texts += ax.get_legend().get_texts()
    return [t for t in texts if t.get_visible() and t.get_text().strip()]


def _drawn_tick_labels(axis):
    """The tick labels of ``axis`` inside its view (matplotlib keeps labels of
    ticks outside it, which are not drawn)."""
    low, high = sorted(axis.get_view_interval())
    span = (high - low) * 1e-9
    out = []
    for tick in axis.get_major_ticks() + axis.get_minor_ticks():
        if low - span <= tick.get_loc() <= high + span:
            out += [t for t in (tick.label1, tick.label2) if t.get_visible()]
    return out


def _overlaps(fig):
    """Pairs of text labels whose tight bounding boxes overlap (by > 0.5 px)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas
    if not isinstance(canvas, FigureCanvasAgg):
        canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in _texts(fig)]
    out = []
    for (ta, a), (tb, b) in itertools.combinations(boxes, 2):
        dx = min(a.x1, b.x1) - max(a.x0, b.x0)
        dy = min(a.y1, b.y1) - max(a.y0, b.y0)
        if dx > 0.5 and dy > 0.5:
            out.append((ta, tb))
    return out


class Drawn:
    """Per written file: its figure's error-bar containers with a non-zero bar,
    bands, texts and overlapping text pairs (checked before the figure closes)."""

    def __init__(self):
        self.figures = {}

    def record(self, fig, path):
        overlaps = _overlaps(fig)  # draws the figure: its ticks are then placed
        errorbars = [
            c
            for ax in fig.axes
            for c in ax.containers
            if isinstance(c, ErrorbarContainer)
            and c.lines[2]
            and any(np.ptp(seg[:, 1]) > 0 for seg in c.lines[2][0].get_segments())
        ]
        bands = [
            c
            for ax in fig.axes
            for c in ax.collections
            if isinstance(c, PolyCollection)
        ]
        self.figures[path.name] = dict(
            errorbars=len(errorbars),
            bands=len(bands),
            texts=[t.get_text() for t in _texts(fig)],
            overlaps=overlaps,
        )


@pytest.fixture
def drawn(monkeypatch):
    record = Drawn()
    save_figure, save_summary = C.save_figure, S.save

    def saving(fig, path):
        record.record(fig, path)
        return save_figure(fig, path)

    def saving_summary(fig, path):
        record.record(fig, path)
        return save_summary(fig, path)

    monkeypatch.setattr(C, "save_figure", saving)
    monkeypatch.setattr(S, "save", saving_summary)
    return record


def _check(drawn, tmp_path, names, spread):
    """Every figure written and without overlaps; ``spread``: figure -> the
    (errorbars, bands) it must at least have."""
    for name in names:
        assert (tmp_path / name).is_file(), name
        assert drawn.figures[name]["overlaps"] == [], name
    for name, (errorbars, bands) in spread.items():
        got = drawn.figures[name]
        assert got["errorbars"] >= errorbars, (name, got["errorbars"])
        assert got["bands"] >= bands, (name, got["bands"])


def test_compact_tick_numbers():
    assert [style.compact_number(v) for v in (50_000, 150_000, 1.5e6, 0.25, 4e-5)] == [
        "50k",
        "150k",
        "1.5M",
        "0.25",
        "4e-5",
    ]
    assert style.compact_number(0) == "0"


def test_one_colour_per_variant_and_source_in_the_paper_order():
    assert tuple(style.PI_COLORS) == style.PI_ORDER == F3.VARIANTS
    assert tuple(style.PC_COLORS) == style.PC_ORDER
    assert len(set(style.PI_COLORS.values())) == 5
    assert len(set(style.PC_COLORS.values())) == 5
    assert style.PC_COLORS["brain-pi"] == style.PI_COLORS["brain"]
    assert style.PC_COLORS["rate-pi"] == style.PI_COLORS["rate"]
    assert S.color_of(S.LABELS["oracle"]) == style.PC_COLORS["oracle"]


def test_fig3_figures_draw_spread_and_redraw(drawn, tmp_path):
    results = fake_pi_results(F3.configs(), seeds=3, eval_steps=(60_000,))
    names = F3.figures(results, tmp_path)
    files = [names[k] for k in ("errors", "curves", "ratemaps", "gridness")]
    # 5 variants' test errors and 4 paired changes; 2 bands per variant
    _check(drawn, tmp_path, files, {"errors.png": (9, 0), "curves.png": (0, 10)})
    ticks = drawn.figures["curves.png"]["texts"]
    assert "40k" in ticks and not any("000" in t for t in ticks), str(ticks)
    C.store_figure_data(tmp_path, results, ratemap_units=16)
    for name in files:
        (tmp_path / name).unlink()
    assert sorted(F3.redraw(tmp_path)) == sorted(files)
    _check(drawn, tmp_path, files, {"errors.png": (9, 0), "curves.png": (0, 10)})


def test_one_seed_draws_no_spread(drawn, tmp_path):
    results = fake_pi_results(F3.configs(), seeds=1, eval_steps=(60_000,))
    names = F3.figures(results, tmp_path)
    for key in ("errors", "curves"):
        got = drawn.figures[names[key]]
        assert got["errorbars"] == 0 and got["bands"] == 0 and not got["overlaps"]
    S.bar_figure(
        tmp_path / "bars.png",
        fake_pc_rows(1),
        [("H_mean", "H(k) mean")],
        baseline=S.LABELS["none"],
    )
    assert drawn.figures["bars.png"]["errorbars"] == 0


def test_fig4_heatmap_convergence_and_trajectories(drawn, tmp_path):
    results = fake_pi_results(F4.configs(), seeds=3, eval_steps=(60_000,))
    names = F4.figures(results, tmp_path)
    assert set(names) == {"grid", "convergence", "trajectories"}
    _check(drawn, tmp_path, names.values(), {"convergence.png": (0, 24)})
    cells = [t for t in drawn.figures["error_grid.png"]["texts"] if "[" in t]
    assert len(cells) == 24  # every cell carries its mean and interval
    C.store_figure_data(tmp_path, results, trajectories=True)
    assert sorted(F4.redraw(tmp_path)) == sorted(names.values())


def test_figS1_and_figS2_figures(drawn, tmp_path):
    steps = (1_000, 5_000, 10_000, 60_000)
    names = S1.figures(fake_pi_results(S1.configs(), 3, steps), tmp_path)
    _check(drawn, tmp_path, names.values(), {"convergence.png": (2, 2)})
    out = tmp_path / "s2"
    out.mkdir()
    names = S2.figures(fake_pi_results(S2.configs(), 3, (60_000,)), out)
    _check(drawn, out, names.values(), {"error_vs_alpha.png": (1, 0)})


def test_pc_figures_draw_bands_bars_and_changes(drawn, tmp_path):
    rows = fake_pc_rows(3)
    S.curves_figure(tmp_path / "neighborhood.png", [("aliased", rows)])
    keys = [
        ("H_mean", "H(k) mean"),
        ("LCMC_mean", "LCMC(k) mean"),
        ("position_error_m", "position error (m)"),
        ("next_image_error", "next-image error"),
    ]
    S.bar_figure(tmp_path / "metrics.png", rows, keys, baseline=S.LABELS["none"])
    S.grouped_bar_figure(
        tmp_path / "errors.png",
        [(scene, [rows[0], rows[3]]) for scene in ("aliased", "two-room", "open")],
        keys[2:],
        baseline=S.LABELS["none"],
    )
    _check(
        drawn,
        tmp_path,
        ["neighborhood.png", "metrics.png", "errors.png"],
        {
            "neighborhood.png": (0, 10),  # H and LCMC bands of 5 models
            "metrics.png": (4 * 5 + 4 * 4, 0),  # raw values and changes from PC
            "errors.png": (2 * 3 * 2 + 2 * 3, 0),
        },
    )
    # one summary per model (the older call) still draws, without bands
    S.curves_figure(
        tmp_path / "means.png",
        [("aliased", [(label, S.mean_summary(r)) for label, r in rows])],
    )
    assert drawn.figures["means.png"]["bands"] == 0


def test_the_overlap_check_sees_overlapping_labels():
    fig, axes = style.figure(1, 1)
    axes[0, 0].text(0.5, 0.5, "one label")
    axes[0, 0].text(0.52, 0.5, "another")
    assert _overlaps(fig) == [("one label", "another")]


@pytest.mark.parametrize(
    ("module", "figure_file"),
    [(F4, "error_grid.png"), (S2, "error_vs_alpha.png")],
    ids=["fig4", "figS2"],
)
def test_a_report_without_figure_data_redraws_its_table_figure(
    drawn, tmp_path, module, figure_file
):
    """A report that kept only its markdown table gets the table's figure back with the
    same means and intervals (the heatmap's cell texts, the error bars)."""
    results = fake_pi_results(module.configs(), seeds=3, eval_steps=(60_000,))
    meta = dict(
        size="reduced",
        command="test",
        device="cpu",
        date="today",
        jax="0",
        python="3",
        details=[("seeds per configuration", 3)],
    )
    module.report(results, meta, tmp_path)
    before = drawn.figures[figure_file]
    (tmp_path / C.FIGURE_DATA).unlink()
    (tmp_path / figure_file).unlink()
    assert module.redraw(tmp_path) == [figure_file]
    after = drawn.figures[figure_file]
    _check(drawn, tmp_path, [figure_file], {})
    assert after["errorbars"] == before["errorbars"]
    assert [t for t in after["texts"] if "[" in t] == [
        t for t in before["texts"] if "[" in t
    ]
