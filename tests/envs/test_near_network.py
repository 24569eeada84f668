"""NearNetwork.get_closest_lane_index (only the lanes that can win are
scored) answers exactly as highway-env's full scan, ties included."""
import math

import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.road.road import RoadNetwork

from envs.config import from_dict
from envs.families import get_family
from envs.highway import NearNetwork
from envs.spec import ScenarioSpec


def _parking_network():
    spec = from_dict(ScenarioSpec, {"id": "p", "family": "parking", "landmarks": [], "targets": [],
                                    "instruction": "Stop here."})
    world = get_family("parking").world_class()(get_family("parking").build_scene(spec), np.random.default_rng(0))
    world.reset(seed=0)
    net = world.road.network
    world.close()
    return net


def _grid_network():
    """Parallel lanes 1 m apart and one shared start: many exact ties."""
    net = NearNetwork()
    for i in range(10):
        net.add_lane("a", "b", StraightLane([0.0, float(i)], [20.0, float(i)], width=1.0))
    net.add_lane("b", "c", StraightLane([20.0, 0.0], [20.0, 30.0], width=1.0))
    return net


def _check(net, points):
    assert type(net) is NearNetwork and sum(len(ls) for d in net.graph.values() for ls in d.values()) >= 8
    for p, h in points:
        assert net.get_closest_lane_index(p, h) == RoadNetwork.get_closest_lane_index(net, p, h), (p, h)


def test_same_lane_as_the_full_scan():
    rng = np.random.default_rng(0)
    for net in (_parking_network(), _grid_network()):
        pts = [(rng.uniform(-60, 60, 2), float(rng.uniform(-math.pi, math.pi))) for _ in range(400)]
        pts += [(rng.uniform(-60, 60, 2), None) for _ in range(100)]
        pts += [(np.array([x, y]), h) for x in (-5.0, 0.0, 10.0, 20.0, 25.0) for y in (0.0, 0.5, 4.5, 9.0, 12.0)
                for h in (None, 0.0, math.pi / 2, math.pi)]     # on lanes, halfway between, at shared ends
        _check(net, pts)


def test_lanes_added_later_are_seen():
    net = _grid_network()
    net.get_closest_lane_index(np.array([5.0, 50.0]), 0.0)
    net.add_lane("x", "y", StraightLane([0.0, 50.0], [10.0, 50.0], width=1.0))
    assert net.get_closest_lane_index(np.array([5.0, 50.0]), 0.0) == ("x", "y", 0)
    _check(net, [(np.array([5.0, 49.0]), 0.0), (np.array([5.0, 40.0]), None)])
