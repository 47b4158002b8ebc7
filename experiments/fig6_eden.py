"""Figure 6 (offline part): EDEN, the real-world garden trail, here the simulated
``eden`` scene. Two PC models trained with the real-world recipe (Adam 1e-3, OneCycle,
50 epochs; the paper's ImageNet-initialised encoder is not available offline, so the
encoder trains from scratch), without and with the brain-inspired PI constraint (KL,
lambda 0.2). Reported: next-image error and H(k) / LCMC(k) (Fig. 6b-c), position probe
error, and landmark identification: the latents of training frames within ``--radius``
of four predefined landmarks (bridge, pond, gravel piles, vegetation) form a memory
bank; each held-out frame near a landmark is assigned the landmark of its nearest bank
embedding (``mpjax.metrics.landmarks``). Paper (robot, online): 9/10 vs 4/10 successful
trials; offline the constrained model has lower next-image error and higher H/LCMC.
The online navigation part of Fig. 6d-f needs the physical robot and is not reproduced.

    python experiments/fig6_eden.py            # full (GPU)
    python experiments/fig6_eden.py --smoke    # CPU pipeline check
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from mpjax.pc import experiment as X  # noqa: E402

NAME = "fig6_eden"
LANDMARKS = ("bridge", "pond", "gravel", "vegetation")


def landmark_scores(run: Path, landmarks: np.ndarray, radius: float) -> dict:
    import jax.numpy as jnp

    from mpjax.io import load_npz
    from mpjax.metrics import landmarks as lm

    z = load_npz(run / "latents.npz")
    bank = lm.build_memory_bank(
        z["train_latent"], z["train_position"], landmarks, radius
    )
    near = (
        np.asarray(
            lm.landmark_labels(
                jnp.asarray(z["val_position"]), jnp.asarray(landmarks), radius
            )
        )
        >= 0
    )
    if not near.any() or not (np.asarray(bank.labels) >= 0).any():
        return {"success_rate": float("nan"), "n_queries": 0, "confusion": []}
    out = lm.landmark_identification(
        bank, z["val_latent"][near], z["val_position"][near], landmarks
    )
    return {
        "success_rate": float(out["success_rate"]),
        "n_queries": int(out["n_queries"]),
        "confusion": np.asarray(out["confusion"]).tolist(),
    }


def main(argv=None):
    p = X.parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument(
        "--radius",
        type=float,
        default=None,
        help="landmark radius (m; default 1, --smoke 3)",
    )
    args = p.parse_args(argv)
    if args.radius is None:
        args.radius = 3.0 if args.smoke else 1.0
    from mpjax.sim import scenes

    sz = X.sizes(args, real=True)
    work, report = X.dirs(NAME, args)
    progress = not args.no_progress
    data = X.ensure_dataset("eden", work, sz, args.seed, progress)
    pi = X.ensure_pi("brain", work, sz, args.smoke, progress, args.pi_brain)
    scene = scenes.build_scene("eden")
    marks = np.asarray([scene.landmarks[n] for n in LANDMARKS], np.float64)
    rows, ident = [], []
    for source in ("none", "brain-pi"):
        run = work / ("pc" if source == "none" else "pc_brain")
        summary = X.run_pc(
            data,
            run,
            constraint=source,
            pi=pi if source != "none" else None,
            sz=sz,
            smoke=args.smoke,
            recipe="real",
            seed=args.seed,
            progress=progress,
            save_latents=True,
        )
        rows.append((X.LABELS[source], summary))
        ident.append((X.LABELS[source], landmark_scores(run, marks, args.radius)))
    report.mkdir(parents=True, exist_ok=True)
    X.curves_figure(report / "neighborhood.png", [("eden", rows)])
    lines = [
        "| model | success rate | queries | confusion (rows: true) |",
        "|---|---|---|---|",
    ]
    for label, r in ident:
        lines.append(
            f"| {label} | {r['success_rate']:.3f} | {r['n_queries']} | "
            f"{r['confusion']} |"
        )
    body = (
        f"Scene eden: {sz.robots} robots x {sz.steps} frames at {sz.resolution} px; "
        f"real-world recipe, {sz.epochs} epochs; brain PI pretrained {sz.pi_steps} "
        f"steps. Landmarks {', '.join(LANDMARKS)}, radius {args.radius} m.\n\n"
        "## Offline metrics (Fig. 6b-c)\n\n"
        + X.results_table(rows, rows[0][1])
        + "\n\n## Landmark identification (offline stand-in for Fig. 6d-f)\n\n"
        + "\n".join(lines)
        + "\n\n![H(k), LCMC(k)](neighborhood.png)\n"
    )
    path = X.write_report(
        report,
        "Figure 6: EDEN offline evaluation and landmark identification",
        body,
        args.smoke,
    )
    print(f"report: {path}")


if __name__ == "__main__":
    main()
