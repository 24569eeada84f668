"""NearRoad (only objects that can pass highway-env's own pre-check) crashes
exactly where highway-env's Road does."""
import numpy as np
from highway_env.road.road import Road

import envs.highway as highway
from envs.config import from_dict
from envs.families import get_family
from envs.spec import ScenarioSpec
from sim_eval.bench import STANDARD_CURBSIDE

NEAR = highway.NearRoad


def _drive(monkeypatch, road_cls, steer: float):
    monkeypatch.setattr(highway, "NearRoad", road_cls)
    scene = get_family("curbside").build_scene(from_dict(ScenarioSpec, STANDARD_CURBSIDE))
    world = get_family("curbside").world_class()(scene, np.random.default_rng(0))
    world.reset(seed=0)
    assert type(world.road) is road_cls
    trace = []
    for _ in range(80):
        world.advance(np.array([0.4, steer]))
        trace.append([float(world.vehicle.position[0]), float(world.vehicle.position[1]),
                      bool(world.vehicle.crashed)] + [bool(v.crashed) for v in world.road.vehicles])
        if world.vehicle.crashed:
            break
    world.close()
    return trace


def test_same_crashes_as_highway_env(monkeypatch):
    crashed = 0
    for steer in (0.08, -0.08, 0.0):
        near = _drive(monkeypatch, NEAR, steer)
        ref = _drive(monkeypatch, Road, steer)
        assert near == ref
        crashed += near[-1][2]
    assert crashed >= 1          # the test drives into something
