"""The scene record: geoms, moving bodies, lighting, landmarks and the walkable grid.

A scene is a list of :class:`~mpjax.sim.scenes.geoms.Geom` records. From that one list
:func:`finish` derives, so that they can never disagree:

* the MJCF ``<worldbody>`` children (``Scene.worldbody_xml``),
* the walkable-region grid (``Scene.occupancy``, :mod:`mpjax.sim.scenes.occupancy`)
  used by the planner,
* a z-buffered top-down picture (``Scene.map_image()``).

Lighting and moving bodies are functions of time (jittable), so they can change during
a run. Lengths are metres, times seconds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import numpy as np

from mpjax.config import to_dict
from mpjax.errors import UserError
from mpjax.sim.camera import Light
from mpjax.sim.scenes.geoms import Geom, MocapBody, shifted
from mpjax.sim.scenes.occupancy import (
    Occupancy,
    grid_centres,
    rasterize_walkable,
    render_map,
)


def make_light(direction, colour, intensity, ambient) -> Light:
    """A :class:`mpjax.sim.camera.Light` (direction, colour, intensity, ambient)."""
    return Light(direction, colour, intensity, ambient)


def constant_light(
    direction=(-0.4, -0.3, -1.0), colour=(1.0, 1.0, 1.0), intensity=1.0, ambient=0.35
) -> Callable:
    """A time-independent light: ``light_at(t)`` returns the same light for any
    ``t``."""
    d = np.asarray(direction, np.float32)
    d = d / np.linalg.norm(d)

    def light_at(t):
        del t
        return make_light(
            jnp.asarray(d),
            jnp.asarray(colour, jnp.float32),
            jnp.asarray(intensity, jnp.float32),
            jnp.asarray(ambient, jnp.float32),
        )

    return light_at


def no_mocap(t):
    """``mocap_at`` of a scene without moving bodies: empty ``[0, 3]`` and ``[0,
    4]``."""
    del t
    return jnp.zeros((0, 3), jnp.float32), jnp.zeros((0, 4), jnp.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A generated scene.

    Attributes:
        name: scene name (``aliased``, ``dynamic_indoor``, ``forest_cave_river``,
        ``eden``).
        params: the documented parameters it was generated from (a frozen dataclass).
        seed: the seed of its random layout.
        geoms: the static geoms (world frame).
        mocap_bodies: moving bodies (driven by :meth:`mocap_at`).
        bounds: ``(xmin, xmax, ymin, ymax)`` of the scene, metres.
        occupancy: the walkable region (before inflating by the robot's radius).
        landmarks: name -> ``(x, y)`` world position, metres.
        spawn_region: bool grid like ``occupancy.walkable`` where robots may start.
        light_fn: ``t [s] -> Light`` (jittable).
        mocap_fn: ``t [s] -> (pos [M, 3], quat [M, 4])`` (jittable).
        assets_xml: MJCF ``<asset>`` children (may be empty).
    """

    name: str
    params: Any
    seed: int
    geoms: tuple[Geom, ...]
    mocap_bodies: tuple[MocapBody, ...]
    bounds: tuple[float, float, float, float]
    occupancy: Occupancy
    landmarks: dict[str, tuple[float, float]]
    spawn_region: np.ndarray
    light_fn: Callable = dataclasses.field(default=None, repr=False)
    mocap_fn: Callable = dataclasses.field(default=no_mocap, repr=False)
    assets_xml: str = ""

    @property
    def worldbody_xml(self) -> str:
        """The ``<worldbody>`` children: static geoms then mocap bodies."""
        lines = [g.xml() for g in self.geoms] + [b.xml() for b in self.mocap_bodies]
        return "\n".join(lines)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` for ``imshow(..., extent=scene.extent)``."""
        return self.bounds

    def light_at(self, t):
        """Light at time ``t`` (seconds, scalar; jittable)."""
        return self.light_fn(t)

    def mocap_at(self, t):
        """Mocap poses at ``t`` seconds: ``(pos [M, 3] m, quat [M, 4])`` (jittable)."""
        return self.mocap_fn(t)

    def map_image(self, resolution: float | None = None) -> np.ndarray:
        """Top-down RGB picture (uint8 ``[ny, nx, 3]``, row 0 at ``bounds`` ymin).

        Args:
            resolution: metres per pixel (default: the occupancy resolution).
        """
        res = self.occupancy.resolution if resolution is None else float(resolution)
        geoms = list(self.geoms)
        for body in self.mocap_bodies:  # drawn at their initial pose
            geoms += [shifted(g, body.pos) for g in body.geoms]
        return render_map(geoms, self.bounds, res)

    def describe(self) -> dict:
        """JSON-ready record of the scene (name, seed, parameters, landmarks, sizes)."""
        return {
            "name": self.name,
            "seed": self.seed,
            "params": to_dict(self.params),
            "bounds": list(self.bounds),
            "landmarks": {k: list(v) for k, v in self.landmarks.items()},
            "n_geoms": len(self.geoms),
            "n_mocap": len(self.mocap_bodies),
            "occupancy_resolution": self.occupancy.resolution,
        }


def finish(
    name,
    params,
    seed,
    geoms,
    bounds,
    resolution,
    landmarks,
    *,
    spawn=None,
    mocap_bodies=(),
    light_fn=None,
    mocap_fn=no_mocap,
    assets_xml="",
) -> Scene:
    """Assemble a :class:`Scene`: check names, rasterize the walkable region.

    Args:
        spawn: optional bool grid (same shape as the occupancy) or a function
            ``(X, Y) -> bool`` of cell centres restricting where robots start.
    """
    names = [g.name for g in geoms] + [g.name for b in mocap_bodies for g in b.geoms]
    dupes = {n for n in names if names.count(n) > 1}
    if dupes:
        raise UserError(f"scene {name}: duplicate geom names {sorted(dupes)}")
    occupancy = rasterize_walkable(geoms, bounds, resolution)
    if spawn is None:
        spawn_region = occupancy.walkable.copy()
    elif callable(spawn):
        X, Y = grid_centres(bounds, resolution)
        spawn_region = np.asarray(spawn(X, Y), bool) & occupancy.walkable
    else:
        spawn_region = np.asarray(spawn, bool) & occupancy.walkable
    return Scene(
        name=name,
        params=params,
        seed=int(seed),
        geoms=tuple(geoms),
        mocap_bodies=tuple(mocap_bodies),
        bounds=tuple(float(b) for b in bounds),
        occupancy=occupancy,
        landmarks={k: (float(v[0]), float(v[1])) for k, v in landmarks.items()},
        spawn_region=spawn_region,
        light_fn=light_fn if light_fn is not None else constant_light(),
        mocap_fn=mocap_fn,
        assets_xml=assets_xml,
    )
