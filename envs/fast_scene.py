"""Fast scene construction for the sample generator: the Scene that
`envs.scene.build_scene` makes, for specs the generator made itself
(landmarks known to fit), with cached ground (tests compare the two paths)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from envs.families import curbside, get_family, parking
from envs.scene import Scene, TargetRegion
from envs.spec import ScenarioSpec


@lru_cache(maxsize=None)
def _ground(family: str):
    return tuple(get_family(family).ground())


def fast_scene(spec: ScenarioSpec, placed=None) -> Scene:
    """The Scene `build_scene(spec)` makes, for specs this generator made
    (landmarks already known to fit; targets known valid): no O(n^2) checks,
    cached ground. `build_scene` stays the validating path (tests compare)."""
    mod = get_family(spec.family)
    if placed is None:
        placed = [mod.place_landmark(i, lm, "") for i, lm in enumerate(spec.landmarks)]
    by_id = {p.id: p for p in placed}
    regions = [TargetRegion(i, t.relation, t.landmark, mod.region_polygon(by_id[t.landmark], t.relation, ""))
               for i, t in enumerate(spec.targets)]
    if spec.family == "curbside":
        props = curbside._buildings(np.random.default_rng([spec.seed, 1]))
        start = (float(spec.ego.s_m), curbside.LANE_W / 2, 0.0)
        extent = (curbside.X_MIN, curbside.X_MAX, -curbside.WALK_OUT, curbside.WALK_OUT)
    else:
        props = parking._props()
        start = (float(spec.ego.s_m), 0.0, 0.0)
        extent = (parking.X_MIN, parking.X_MAX, -parking.LOT_Y, parking.LOT_Y)
    return Scene(spec, spec.family, list(_ground(spec.family)), props, placed, regions, start, 0.0, extent)


def ego_start(family: str, s_m: float) -> tuple[float, float, float]:
    return (float(s_m), curbside.LANE_W / 2 if family == "curbside" else 0.0, 0.0)
