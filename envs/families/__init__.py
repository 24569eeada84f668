"""Scene families: one module per family (its scene builder, region geometry
and placement rules), each ending with its `Family` record; this registry
lists them, and `make_world` is the one way to build a family's highway-env
world from a scenario (docs/scenarios.md, "Scene families")."""
from __future__ import annotations

import numpy as np

from envs.config import ConfigError, at
from envs.families import curbside, parking
from envs.families.family import Family
from envs.scene import Scene
from envs.spec import ScenarioSpec

FAMILIES: dict[str, Family] = {f.name: f for f in (curbside.FAMILY, parking.FAMILY)}


def get_family(name: str, path: str = "") -> Family:
    """The registered family `name`; a one-line error naming the allowed ones."""
    try:
        return FAMILIES[name]
    except (KeyError, TypeError):
        raise ConfigError(at(path, "family"), f"{name!r} is not allowed; allowed: {', '.join(FAMILIES)}") from None


def make_world(spec: ScenarioSpec, scene: Scene | None = None, render_mode: str | None = None):
    """The highway-env world of `spec`, reset: its scene (built here unless
    given), the traffic drawn from [seed, 11], highway-env seeded with the seed."""
    family = get_family(spec.family)
    scene = family.build_scene(spec, "") if scene is None else scene
    world = family.world_class()(scene, np.random.default_rng([spec.seed, 11]), render_mode=render_mode)
    world.reset(seed=int(spec.seed))
    return world
