"""Throughput of the MJX quadruped and the ray-cast camera vs batch size, with MuJoCo C
physics and MuJoCo's OpenGL renderer as baselines measured in the same run.

    python -m benchmarks.sim                 # full: batch 1..4096 (GPU)
    python -m benchmarks.sim --scene eden    # one of the paper scenes instead
    python -m benchmarks.sim --smoke         # CPU check: batch 1, the camera row
    python -m benchmarks.sim --smoke --rows physics,camera,walk   # every row (minutes:
                                             # MJX compiles dominate on a CPU)

Rows (all after ``block_until_ready``; compile = first call minus a steady call;
steady = median of ``--repeats`` timed calls):

* ``physics``: ``jit(vmap(step))`` scanned over ``--chunk`` control periods (50 Hz,
  4 physics substeps each). env-steps/s counts control periods.
* ``camera``: ``jit(vmap(render))`` of the 64 x 64 first-person view (frames/s).
* ``walk+camera``: walking with a frame every ``--render-every`` control periods
  (10 fps data collection), frames/s and env-steps/s of the whole loop.
* baselines: MuJoCo C ``mj_step`` of one robot (single thread), and
  ``mujoco.Renderer`` 64 x 64 first-person frames (shadows off), if GL works here.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time

from benchmarks._timing import device_line

BENCH_SCENE = "\n".join(
    [
        '<geom name="tiles_floor" class="terrain" type="plane" size="20 20 0.1" '
        'rgba="0.55 0.55 0.5 1"/>',
    ]
    + [
        f'<geom name="brick_wall_{side}" class="wall" type="box" size="{size}" '
        f'pos="{pos}" rgba="0.7 0.3 0.2 1"/>'
        for side, size, pos in (
            ("n", "10 0.1 0.6", "0 10 0.6"),
            ("s", "10 0.1 0.6", "0 -10 0.6"),
            ("e", "0.1 10 0.6", "10 0 0.6"),
            ("w", "0.1 10 0.6", "-10 0 0.6"),
        )
    ]
)


def _bench_scene_xml(n_objects: int = 16) -> str:
    import numpy as np

    rng = np.random.default_rng(0)
    lines = [BENCH_SCENE]
    for i in range(n_objects):
        x, y = rng.uniform(-8, 8, 2)
        colour = " ".join(f"{c:.2f}" for c in rng.uniform(0.1, 0.9, 3))
        kind = ("sphere", "box", "capsule", "ellipsoid")[i % 4]
        size = {
            "sphere": "0.3",
            "box": "0.3 0.3 0.4",
            "capsule": "0.15 0.6",
            "ellipsoid": "0.4 0.3 0.5",
        }[kind]
        name = ("bark_" if kind == "capsule" else "obj_") + str(i)
        lines.append(
            f'<geom name="{name}" type="{kind}" size="{size}" '
            f'pos="{x:.2f} {y:.2f} 0.6" '
            f'rgba="{colour} 1"/>'
        )
    return "\n".join(lines)


def _timed(fn, *args, repeats: int):
    import jax

    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    steady = statistics.median(times)
    return out, max(first - steady, 0.0), steady


def _measure(rows, name, batch, fn, args, repeats, steps=None, frames=None):
    """Time ``fn(*args)``, append a table row; an out-of-memory error becomes a row."""
    try:
        out, compile_s, steady = _timed(fn, *args, repeats=repeats)
    except Exception as err:  # noqa: BLE001 -- XLA raises its own runtime error types
        text = str(err)
        if "RESOURCE_EXHAUSTED" not in text and "out of memory" not in text.lower():
            raise
        rows.append(
            (f"{name} (out of memory)", batch, float("nan"), float("nan"), None, None)
        )
        return None
    rows.append(
        (
            name,
            batch,
            compile_s,
            steady,
            None if steps is None else steps / steady,
            None if frames is None else frames / steady,
        )
    )
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.sim", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="CPU-sized run (batch 1, 5 control periods, camera row, --fast-compile)",
    )
    parser.add_argument("--batches", type=str, default=None, help="e.g. 1,64,1024")
    parser.add_argument(
        "--chunk", type=int, default=None, help="control periods per call"
    )
    parser.add_argument(
        "--render-every", type=int, default=5, help="walk+camera: frame every N"
    )
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument(
        "--ray-batch", type=int, default=0, help="camera rays per block (0 = all)"
    )
    parser.add_argument("--scene", type=str, default=None, help="a paper scene name")
    parser.add_argument("--no-gl", action="store_true", help="skip the OpenGL baseline")
    parser.add_argument(
        "--rows",
        type=str,
        default=None,
        help="which MJX rows, of physics,camera,walk (each is one compile per batch "
        "size; default all, --smoke: camera)",
    )
    parser.add_argument(
        "--fast-compile",
        action="store_true",
        help="XLA backend optimisation level 0 (CPU: ~30 %% faster MJX compiles)",
    )
    args = parser.parse_args(argv)

    from mpjax.errors import UserError, require

    try:
        batches = (
            [int(b) for b in args.batches.split(",")]
            if args.batches
            else ([1] if args.smoke else [1, 16, 64, 256, 1024, 4096])
        )
        require(all(b >= 1 for b in batches), f"--batches must be >= 1, got {batches}")
        chunk = args.chunk or (5 if args.smoke else 50)
        repeats = args.repeats or (2 if args.smoke else 5)
        require(
            chunk >= args.render_every >= 1, "--chunk must be >= --render-every >= 1"
        )
        args.rows = args.rows or ("camera" if args.smoke else "physics,camera,walk")
        args.fast_compile = args.fast_compile or args.smoke
        wanted = set(args.rows.split(","))
        require(
            wanted <= {"physics", "camera", "walk"},
            f"--rows must be a subset of physics,camera,walk, got {args.rows!r}",
        )
        require(
            8 <= args.resolution <= 512,
            f"--resolution {args.resolution} not in [8, 512]",
        )
    except (UserError, ValueError) as err:
        print(f"python -m benchmarks.sim: error: {err}", file=sys.stderr)
        return 2

    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from mpjax.sim import camera, gait, render_gl, world
    from mpjax.sim import quadruped as qd

    robot_cfg = qd.QuadrupedConfig()
    cam_cfg = camera.CameraConfig(
        width=args.resolution, height=args.resolution, ray_batch=args.ray_batch
    )
    if args.scene:
        from mpjax.sim.scenes import build_scene

        scene = build_scene(args.scene)
        scene_xml, assets = scene.worldbody_xml, scene.assets_xml
        occ = scene.occupancy
        cells = np.argwhere(scene.spawn_region)
        spawn_xy = occ.cell_center(cells[:: max(1, len(cells) // 4096)])
    else:
        scene_xml, assets = _bench_scene_xml(), ""
        spawn_xy = np.stack(
            np.meshgrid(np.linspace(-8, 8, 64), np.linspace(-8, 8, 64)), -1
        )
        spawn_xy = spawn_xy.reshape(-1, 2)
    mj_model, mjx_model = world.load_world(
        world.compose_world(scene_xml, robot_cfg, assets_xml=assets)
    )
    print(
        f"Simulation on {device_line()}; mujoco {mujoco.__version__}; "
        f"scene {args.scene or 'bench'} "
        f"({mj_model.ngeom} geoms); camera {cam_cfg.width}x{cam_cfg.height}; "
        f"control {1 / robot_cfg.control_dt:.0f} Hz x {robot_cfg.substeps} substeps; "
        f"float32"
    )

    step_one = functools.partial(world.step, cfg=robot_cfg)

    def physics_chunk(data, state, command):
        def body(carry, _):
            d, s = carry
            return step_one(mjx_model, d, command, s), None

        (data, state), _ = jax.lax.scan(body, (data, state), None, length=chunk)
        return data, state

    def render_one(data):
        return camera.render(mjx_model, data, cam_cfg)[0]

    def walk_render_chunk(data, state, command):
        def body(carry, _):
            d, s = carry

            def inner(c, _):
                return step_one(mjx_model, c[0], command, c[1]), None

            (d, s), _ = jax.lax.scan(inner, (d, s), None, length=args.render_every)
            return (d, s), render_one(d)

        (data, state), frames = jax.lax.scan(
            body, (data, state), None, length=chunk // args.render_every
        )
        return data, state, frames

    options = {"xla_backend_optimization_level": 0} if args.fast_compile else None
    physics_b = jax.jit(jax.vmap(physics_chunk), compiler_options=options)
    render_b = jax.jit(jax.vmap(render_one), compiler_options=options)
    walk_b = jax.jit(jax.vmap(walk_render_chunk), compiler_options=options)
    init_b = jax.jit(jax.vmap(lambda k, s: world.init(mjx_model, k, s, robot_cfg)))

    rows = []
    for batch in batches:
        idx = np.arange(batch) % len(spawn_xy)
        spawns = np.concatenate(
            [spawn_xy[idx], np.linspace(-np.pi, np.pi, batch, endpoint=False)[:, None]],
            -1,
        ).astype(np.float32)
        if args.smoke:  # host init: saves one MJX compile per batch size on CPU
            data = world.stack_data(
                [world.init_host(mj_model, s, robot_cfg)[0] for s in spawns]
            )
        else:
            keys = jax.random.split(jax.random.key(batch), batch)
            data = jax.block_until_ready(init_b(keys, jnp.asarray(spawns)))
        state = jax.vmap(lambda _: gait.controller_init(robot_cfg))(jnp.arange(batch))
        command = jnp.tile(jnp.asarray([[0.5, 0.3]], jnp.float32), (batch, 1))
        frames = batch * (chunk // args.render_every)
        data2 = data
        if "physics" in wanted:
            out = _measure(
                rows,
                "physics (MJX)",
                batch,
                physics_b,
                (data, state, command),
                repeats,
                steps=batch * chunk,
            )
            data2 = out[0] if out is not None else data
        if "camera" in wanted:
            _measure(
                rows,
                "camera (mjx.ray)",
                batch,
                render_b,
                (data2,),
                repeats,
                frames=batch,
            )
        if "walk" in wanted:
            _measure(
                rows,
                "walk+camera",
                batch,
                walk_b,
                (data, state, command),
                repeats,
                steps=batch * chunk,
                frames=frames,
            )
        print(f"  batch {batch}: done", file=sys.stderr, flush=True)

    # baselines: MuJoCo C physics, OpenGL renderer (one thread, one robot)
    _, mj_data = world.init_host(mj_model, (0.0, 0.0, 0.0), robot_cfg)
    n_steps = 200 if args.smoke else 2000
    start = time.perf_counter()
    for _ in range(n_steps):
        for _ in range(robot_cfg.substeps):
            mujoco.mj_step(mj_model, mj_data)
    elapsed = time.perf_counter() - start
    rows.append(
        (
            "physics (MuJoCo C, 1 thread)",
            1,
            0.0,
            elapsed / n_steps,
            n_steps / elapsed,
            None,
        )
    )
    gl_note = ""
    reason = None if not args.no_gl else "skipped (--no-gl)"
    if reason is None:
        reason = render_gl.gl_unavailable_reason()
    if reason is None:
        with render_gl.GLCamera(mj_model, cam_cfg.width, cam_cfg.height) as gl:
            gl.first_person(mj_data, cam_cfg)
            n_frames = 50 if args.smoke else 500
            start = time.perf_counter()
            for _ in range(n_frames):
                mujoco.mj_step(mj_model, mj_data)
                gl.first_person(mj_data, cam_cfg)
            elapsed = time.perf_counter() - start
        rows.append(
            (
                f"OpenGL mujoco.Renderer ({render_gl.use_backend()})",
                1,
                0.0,
                elapsed / n_frames,
                None,
                n_frames / elapsed,
            )
        )
    else:
        gl_note = f"OpenGL baseline: {reason}"

    print()
    print("| what | batch | compile s | steady s/call | env-steps/s | frames/s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, batch, compile_s, steady, steps, fps in rows:
        steps_s = f"{steps:,.0f}" if steps is not None else ""
        fps_s = f"{fps:,.0f}" if fps is not None else ""
        print(
            f"| {name} | {batch} | {compile_s:.1f} | {steady:.4f} "
            f"| {steps_s} | {fps_s} |"
        )
    if gl_note:
        print(f"\n{gl_note}")
    print(
        f"\nchunk = {chunk} control periods per call; walk+camera renders every "
        f"{args.render_every} "
        f"({1 / (robot_cfg.control_dt * args.render_every):.0f} fps of "
        "simulated time)."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
