"""The grid scorer on synthetic maps: what hexagonal and square scores maps without and
with a grid get, on the whole box (Banino et al.'s scorer) and on the inscribed disc
(mpjax's default).

Families of 32 x 32 maps, each with its own seed: single Gaussian fields (sigma 1-5
bins) at random places, smooth Gaussian noise (white noise blurred by sigma 1-4 bins),
three-wave hexagonal and two-wave square grids (period 6-19 bins, random orientation
and phase) with white noise of 0.5 the wave amplitude. The report gives each family's
mean score and fraction above the 0.3 cut-off, and the single field at the box's
centre and near a corner.
"""

from __future__ import annotations

import sys

import jax.numpy as jnp
import numpy as np
import scipy.ndimage

from experiments import _common as C
from mpjax.metrics import gridness

N_BINS = 32
SIZES = {"full": 300, "smoke": 20}


def _grid_xy():
    xs = np.arange(N_BINS) + 0.5
    return np.meshgrid(xs, xs, indexing="ij")


def field(cx, cy, sigma):
    x, y = _grid_xy()
    return np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2))


def waves(angles_deg, period, phases):
    """Sum of plane waves ``cos(k . r + phase)`` (period in bins)."""
    x, y = _grid_xy()
    th = np.deg2rad(np.asarray(angles_deg))[:, None, None]
    k = 2 * np.pi / period
    return np.cos(k * (np.cos(th) * x + np.sin(th) * y) + phases[:, None, None]).sum(0)


def families(n: int) -> dict[str, np.ndarray]:
    """``name -> [n, 32, 32]`` synthetic maps (see the module docstring)."""
    out = {}
    rng = np.random.default_rng(0)
    out["single field (sigma 1-5 bins)"] = np.stack(
        [field(*rng.uniform(0, N_BINS, 2), rng.uniform(1, 5)) for _ in range(n)]
    )
    rng = np.random.default_rng(1)
    out["smooth noise (sigma 1-4 bins)"] = np.stack(
        [
            scipy.ndimage.gaussian_filter(
                rng.normal(size=(N_BINS, N_BINS)), rng.uniform(1, 4)
            )
            for _ in range(n)
        ]
    )
    for seed, (name, angles) in enumerate(
        [("hexagonal grid + noise", (0, 60, 120)), ("square grid + noise", (0, 90))],
        start=2,
    ):
        rng = np.random.default_rng(seed)
        out[name] = np.stack(
            [
                waves(
                    rng.uniform(0, 90) + np.asarray(angles),
                    rng.uniform(6, 19),
                    rng.uniform(0, 2 * np.pi, len(angles)),
                )
                + 0.5 * rng.normal(size=(N_BINS, N_BINS))
                for _ in range(n)
            ]
        )
    return out


def scores(maps: np.ndarray, support: str) -> tuple[np.ndarray, np.ndarray]:
    config = gridness.GridScoreConfig(support=support)
    hexa, square = gridness.grid_scores(jnp.asarray(maps, jnp.float32), config)
    return np.asarray(hexa), np.asarray(square)


def _cell(values: np.ndarray) -> str:
    return f"{values.mean():.2f} ({100 * np.mean(values > 0.3):.0f} %)"


def main(argv=None) -> int:
    args = C.parser("gridness_scorer", __doc__.split("\n\n")[0], None).parse_args(argv)
    size = "smoke" if args.smoke else "full"
    n = SIZES[size]
    rows = [
        "| maps | box: hexagonal | box: square | disc: hexagonal | disc: square |",
        "|---|---|---|---|---|",
    ]
    singles = {
        "one field, sigma 1.5 bins, box centre": field(16, 16, 1.5)[None],
        "one field, sigma 1.5 bins, near a corner": field(4.8, 4.8, 1.5)[None],
    }
    for name, maps in singles.items():
        cells = [f"{v[0]:.2f}" for s in ("box", "disc") for v in scores(maps, s)]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    for name, maps in families(n).items():
        cells = [_cell(v) for s in ("box", "disc") for v in scores(maps, s)]
        rows.append(f"| {name}: {n} maps | " + " | ".join(cells) + " |")
    meta = C.provenance("gridness_scorer", args, size, [("maps", f"{n} per family")])
    text = C.header("The grid scorer on synthetic maps", meta)
    text += "\n".join(
        [
            f"Mean score (fraction above 0.3) on {N_BINS} x {N_BINS} maps; "
            "`mpjax.metrics.gridness` with its default ring masks, `support` box or "
            "disc.",
            "",
            *rows,
            "",
        ]
    )
    report = C.write_report(C.report_dir("gridness_scorer", args), text)
    print(text)
    print(f"report -> {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
