"""The four scenes of the paper as seeded, parameterised MJCF (see each module).

``build_scene(name, seed=0, **params) -> Scene``; parameters are the fields of the
scene's ``*Params`` dataclass (unknown names are a :class:`~mpjax.errors.UserError`).

==================  ============================================================
``aliased``         two identical, partially overlapping rooms, four flags each
``dynamic_indoor``  glass-roofed hall, day/weather light cycle, cart on a loop
``forest_cave_river``  cave (global landmark), forest, river crossed by a bridge
``eden``            curved garden trail with five landmark regions
==================  ============================================================
"""

from __future__ import annotations

import functools

from mpjax.config import from_dict
from mpjax.errors import UserError
from mpjax.sim.scenes import aliased, dynamic_indoor, eden, forest_cave_river
from mpjax.sim.scenes.base import Scene
from mpjax.sim.scenes.geoms import Geom, MocapBody
from mpjax.sim.scenes.occupancy import Occupancy

#: name -> (params dataclass, builder)
SCENES = {
    "aliased": (aliased.AliasedParams, aliased.build),
    "dynamic_indoor": (dynamic_indoor.DynamicIndoorParams, dynamic_indoor.build),
    "forest_cave_river": (
        forest_cave_river.ForestCaveRiverParams,
        forest_cave_river.build,
    ),
    "eden": (eden.EdenParams, eden.build),
}


def scene_params(name: str, **params):
    """The ``*Params`` of scene ``name`` with ``params`` replaced (checked)."""
    if name not in SCENES:
        raise UserError(f"unknown scene {name!r} (known: {', '.join(SCENES)})")
    cls, _ = SCENES[name]
    return from_dict(cls, params, where=f"{name}.")


def build_scene(name: str, seed: int = 0, **params) -> Scene:
    """Build scene ``name`` from ``seed`` and parameter overrides.

    Args:
        name: one of :data:`SCENES`.
        seed: seed of the scene's random layout (trees, crates, flag jitter, weather).
        **params: overrides of the scene's ``*Params`` fields.

    Returns:
        The :class:`~mpjax.sim.scenes.base.Scene`.
    """
    cls_params = scene_params(name, **params)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise UserError(f"scene seed must be a non-negative integer, got {seed!r}")
    return _build_cached(name, seed, cls_params)


@functools.lru_cache(maxsize=8)
def _build_cached(name, seed, params) -> Scene:
    # Scenes are deterministic in (name, seed, params); callers must not mutate the
    # returned arrays.
    _, builder = SCENES[name]
    return builder(params, seed)


__all__ = [
    "SCENES",
    "Geom",
    "MocapBody",
    "Occupancy",
    "Scene",
    "build_scene",
    "scene_params",
]
