"""``mpjax data generate`` and ``mpjax data show``.

``generate`` writes a dataset (:mod:`mpjax.sim.generate`; layout in
:mod:`mpjax.sim.dataset`) and resumes an interrupted run; ``show`` draws a contact
sheet of frames, an MP4 of the first robot (when OpenCV can write one) and the robots'
trajectories over the scene's map.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

from mpjax.errors import UserError, require

SCENES = ("aliased", "dynamic_indoor", "forest_cave_river", "eden")


def register(subparsers) -> None:
    """Add ``data generate`` and ``data show`` to the ``mpjax`` command."""
    data = subparsers.add_parser(
        "data",
        help="simulated quadruped datasets",
        description="Simulated quadruped datasets.",
    )
    sub = data.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    sub.required = True
    gen = sub.add_parser(
        "generate",
        help="walk robots between random waypoints and record what they see",
        description="Generate (or resume) a dataset: frames, ego-motion velocities, "
        "positions, headings and times, in atomic shards.",
    )
    gen.add_argument("--scene", required=True, choices=SCENES)
    gen.add_argument("--robots", type=int, default=64, help="robots (default 64)")
    gen.add_argument(
        "--steps", type=int, default=2000, help="frames per robot (default 2000)"
    )
    gen.add_argument("--fps", type=float, default=10.0, help="frames per second (10)")
    gen.add_argument("--resolution", type=int, default=64, help="frame size (64)")
    gen.add_argument("--seed", type=int, default=0, help="seed of robots/goals/noise")
    gen.add_argument("--scene-seed", type=int, default=0, help="seed of the layout")
    gen.add_argument(
        "--scene-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scene parameter override (repeatable)",
    )
    gen.add_argument("--chunk", type=int, default=100, help="frames per shard (100)")
    gen.add_argument(
        "--noise-std",
        type=float,
        nargs=3,
        default=None,
        metavar=("FWD", "LAT", "YAW"),
        help="ego-motion noise std",
    )
    gen.add_argument(
        "--noise-bias",
        type=float,
        nargs=3,
        default=None,
        metavar=("FWD", "LAT", "YAW"),
        help="ego-motion bias",
    )
    gen.add_argument("--out", required=True, help="dataset folder")
    gen.add_argument(
        "--smoke", action="store_true", help="tiny run (2 robots, 12 frames of 16 x 16)"
    )
    gen.add_argument("--no-progress", action="store_true", help="no progress bar")
    gen.set_defaults(func=run_generate)
    show = sub.add_parser(
        "show",
        help="contact sheet, video and trajectory map",
        description="Draw a dataset's frames and trajectories.",
    )
    show.add_argument("data_dir", help="dataset folder")
    show.add_argument("--out", required=True, help="folder for the pictures")
    show.add_argument("--robots", type=int, default=4, help="robots on the sheet (4)")
    show.add_argument("--columns", type=int, default=10, help="frames per robot (10)")
    show.add_argument(
        "--video-frames",
        type=int,
        default=300,
        help="frames of robot 0 in the MP4 (300, 0: none)",
    )
    show.set_defaults(func=run_show)


def config_from_args(args) -> object:
    """The :class:`~mpjax.sim.generate.GenerateConfig` of parsed arguments."""
    from mpjax.sim.generate import GenerateConfig, smoke_config, validate_config

    cfg = GenerateConfig(
        scene=args.scene,
        scene_seed=args.scene_seed,
        scene_params=tuple(args.scene_param),
        robots=args.robots,
        steps=args.steps,
        fps=args.fps,
        resolution=args.resolution,
        seed=args.seed,
        chunk=args.chunk,
    )
    if args.noise_std is not None:
        cfg = dataclasses.replace(cfg, noise_std=tuple(args.noise_std))
    if args.noise_bias is not None:
        cfg = dataclasses.replace(cfg, noise_bias=tuple(args.noise_bias))
    if args.smoke:
        cfg = smoke_config(cfg)
    validate_config(cfg)
    return cfg


def run_generate(args) -> int:
    from mpjax.sim import dataset, generate
    from mpjax.sim.scenes import scene_params

    cfg = config_from_args(args)
    scene_params(cfg.scene, **generate.parse_scene_params(cfg.scene_params))  # check
    root = generate.generate(cfg, args.out, progress=not args.no_progress)
    ds = dataset.open_dataset(root)
    stats = ds.meta.get("stats", {})
    print(
        f"wrote {root}: {ds.n_robots} robots x {ds.n_steps} frames "
        f"{ds.resolution[0]}x{ds.resolution[1]} in {len(ds.shards)} shards; "
        f"goals reached {stats.get('goals_reached', 0)}, "
        f"re-plans {stats.get('replans', 0)}, fallen {stats.get('fallen', 0)}"
    )
    t = stats.get("last_run")
    if t:
        print(
            f"this run on {stats.get('device')}: compile {t['compile_s']:.1f} s, "
            f"simulate+render {t['simulate_s']:.1f} s for {t['frames']} frames "
            f"({t['frames_per_s']} frames/s), write {t['write_s']:.1f} s"
        )
    return 0


def run_show(args) -> int:
    from mpjax.sim import dataset

    require(args.robots >= 1, f"--robots must be >= 1, got {args.robots}")
    require(args.columns >= 1, f"--columns must be >= 1, got {args.columns}")
    require(
        args.video_frames >= 0, f"--video-frames must be >= 0, got {args.video_frames}"
    )
    ds = dataset.open_dataset(args.data_dir)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        contact_sheet(ds, out / "contact_sheet.png", args.robots, args.columns),
        trajectory_map(ds, out / "trajectories.png"),
    ]
    if args.video_frames:
        video = write_video(ds, out / "robot0.mp4", args.video_frames)
        if video is not None:
            written.append(video)
    for path in written:
        print(f"wrote {path}")
    return 0


def contact_sheet(ds, path, n_robots: int = 4, columns: int = 10) -> Path:
    """A grid of frames: one row per robot, ``columns`` frames evenly spaced in time."""
    import numpy as np

    from mpjax.io import atomic_write_bytes

    rows = min(n_robots, ds.n_robots)
    times = np.linspace(0, ds.n_steps - 1, min(columns, ds.n_steps)).round().astype(int)
    h, w = ds.resolution
    scale = max(1, 96 // h)
    pad = 2
    sheet = np.full(
        (rows * (h * scale + pad) + pad, len(times) * (w * scale + pad) + pad, 3),
        255,
        np.uint8,
    )
    for r in range(rows):
        for c, t in enumerate(times):
            frame = ds.read(r, int(t), 1)["frames"][0]
            frame = np.repeat(np.repeat(frame, scale, 0), scale, 1)
            y0 = pad + r * (h * scale + pad)
            x0 = pad + c * (w * scale + pad)
            sheet[y0 : y0 + h * scale, x0 : x0 + w * scale] = frame
    return atomic_write_bytes(path, _png(sheet))


def _png(rgb) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", rgb[..., ::-1])
    if not ok:
        raise UserError("could not encode a PNG")
    return buf.tobytes()


def trajectory_map(ds, path) -> Path:
    """Trajectories of every robot over the scene's top-down map (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpjax.io import atomic_write_figure
    from mpjax.sim.generate import parse_scene_params
    from mpjax.sim.scenes import build_scene

    cfg = ds.meta["config"]
    scene = build_scene(
        cfg["scene"],
        int(cfg["scene_seed"]),
        **parse_scene_params(cfg["scene_params"]),
    )
    position = ds.array("position")
    fig, ax = plt.subplots(
        figsize=(
            8,
            8
            * (scene.bounds[3] - scene.bounds[2])
            / max(scene.bounds[1] - scene.bounds[0], 1e-6)
            + 0.5,
        )
    )
    ax.imshow(
        scene.map_image(min(scene.occupancy.resolution, 0.05)),
        origin="lower",
        extent=scene.extent,
    )
    for r in range(min(ds.n_robots, 32)):
        ax.plot(position[r, :, 0], position[r, :, 1], lw=0.8)
        ax.plot(position[r, 0, 0], position[r, 0, 1], "wo", ms=3)
    for name, (x, y) in scene.landmarks.items():
        ax.plot(x, y, "w+", ms=6)
        ax.annotate(name, (x, y), color="white", fontsize=6)
    ax.set_title(
        f"{scene.name}: {ds.n_robots} robots x {ds.n_steps} frames "
        f"({ds.n_steps / ds.fps:.0f} s)"
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    written = atomic_write_figure(path, fig, dpi=120)
    plt.close(fig)
    return written


def write_video(ds, path, n_frames: int = 300):
    """MP4 of robot 0's first ``n_frames`` frames (None if OpenCV cannot encode)."""
    import os
    import tempfile

    import cv2
    import numpy as np

    frames = ds.read(0, 0, min(n_frames, ds.n_steps))["frames"]
    h, w = ds.resolution
    scale = max(1, int(math.ceil(256 / h)))
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".mp4")
    os.close(fd)
    try:
        writer = cv2.VideoWriter(
            tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(ds.fps), (w * scale, h * scale)
        )
        if not writer.isOpened():
            return None
        for frame in frames:
            big = np.repeat(np.repeat(frame, scale, 0), scale, 1)
            writer.write(np.ascontiguousarray(big[..., ::-1]))
        writer.release()
        if os.path.getsize(tmp) == 0:
            return None
        os.replace(tmp, path)
        return path
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def main(argv=None) -> int:  # pragma: no cover - convenience for python -m
    parser = argparse.ArgumentParser(prog="mpjax")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)
