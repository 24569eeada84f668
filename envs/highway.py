"""highway-env worlds populated from a Scene: roads, the ego (kinematic
bicycle, continuous actions), parked landmarks as obstacles, traffic.

`CurbsideWorld` subclasses highway-env's AbstractEnv; `ParkingWorld` subclasses
its ParkingEnv (rows of bays, an aisle), replacing the road with the scene's
bays and keeping highway-env's goal marker (never drawn by our camera).
Each family names its world class (`Family.world`); build one from a scenario
with `envs.families.make_world`.
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.parking_env import ParkingEnv
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, Obstacle

from envs.families import curbside as cb
from envs.families import parking as pk
from envs.scene import Scene
from envs.vocab import COLOR_RGB

EGO_COLOR = (50, 200, 0)
LANDMARK_TOPDOWN = (120, 120, 120)

_BASE_CONFIG = {
    "observation": {"type": "Kinematics"},
    "action": {"type": "ContinuousAction"},
    "simulation_frequency": 15,
    "policy_frequency": 5,
    "duration": 10_000,
    "screen_width": 800,
    "screen_height": 300,
    "centering_position": [0.3, 0.5],
    "scaling": 6.0,
    "offscreen_rendering": True,
}


class NearNetwork(RoadNetwork):
    """highway-env's RoadNetwork whose `get_closest_lane_index` (every
    vehicle, every simulation step: its score against every lane) scores
    only the lanes that can win: each straight lane's score (|lateral| + the
    longitudinal overshoot + |heading difference|) is at least the Euclidean
    distance to its segment, so lanes are scored with highway-env's own
    `distance_with_heading`, nearest segment first, until the next segment is
    farther than the best score; the answer, ties included (the first lane in
    graph order), is the full scan's. Networks with other lane types scan all."""

    def add_lane(self, _from: str, _to: str, lane) -> None:
        super().add_lane(_from, _to, lane)
        self._table = None

    def _lane_table(self):
        if getattr(self, "_table", None) is None:
            idx, lanes = [], []
            for _from, to_dict in self.graph.items():
                for _to, ls in to_dict.items():
                    for _id, lane in enumerate(ls):
                        idx.append((_from, _to, _id))
                        lanes.append(lane)
            straight = all(type(lane) is StraightLane for lane in lanes)
            start = np.array([lane.start for lane in lanes], float).reshape(-1, 2) if straight else None
            seg = np.array([lane.end - lane.start for lane in lanes], float).reshape(-1, 2) if straight else None
            self._table = (idx, lanes, start, seg, None if seg is None else np.einsum("ij,ij->i", seg, seg))
        return self._table

    def get_closest_lane_index(self, position, heading=None):
        idx, lanes, start, seg, seg2 = self._lane_table()
        if start is None or len(lanes) < 8:      # a few lanes: the plain scan is as fast
            return super().get_closest_lane_index(position, heading)
        p = np.asarray(position, float)
        d = p - start
        t = np.clip(np.einsum("ij,ij->i", d, seg) / np.where(seg2 > 0, seg2, 1.0), 0.0, 1.0)
        gap = np.hypot(d[:, 0] - t * seg[:, 0], d[:, 1] - t * seg[:, 1])
        if not np.isfinite(gap).all():
            return super().get_closest_lane_index(position, heading)
        bound = gap * (1 - 1e-9) - 1e-9          # below every score, rounding included
        best, best_i = np.inf, -1
        for i in np.argsort(bound, kind="stable"):
            if bound[i] > best:
                break
            v = float(lanes[i].distance_with_heading(position, heading))
            if v != v:                           # NaN: np.argmin's answer is the first NaN
                return super().get_closest_lane_index(position, heading)
            if v < best or (v == best and i < best_i):
                best, best_i = v, int(i)
        return idx[best_i]


class NearRoad(Road):
    """highway-env's Road whose collision step checks each vehicle only
    against the static objects that can pass highway-env's own spherical
    pre-check (`_is_colliding`: centre distance <= half the diagonals' sum +
    speed * dt); the others would return "no collision" and change nothing,
    so the collisions are the same, in the same order, at a fraction of the
    per-object Python calls. Objects do not move (Road.step never steps them)."""

    _objects_key: tuple = ()
    _pos: np.ndarray = np.zeros((0, 2))
    _half_diag: np.ndarray = np.zeros(0)

    def _object_table(self) -> tuple[np.ndarray, np.ndarray]:
        key = tuple(id(o) for o in self.objects)
        if key != self._objects_key:
            self._objects_key = key
            self._pos = np.array([o.position for o in self.objects], dtype=float).reshape(-1, 2)
            self._half_diag = np.array([o.diagonal for o in self.objects], dtype=float) / 2
        return self._pos, self._half_diag

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        pos, half_diag = self._object_table()
        for i, vehicle in enumerate(self.vehicles):
            for other in self.vehicles[i + 1:]:
                vehicle.handle_collisions(other, dt)
            if not len(pos):
                continue
            dist = np.hypot(pos[:, 0] - vehicle.position[0], pos[:, 1] - vehicle.position[1])
            # a generous margin over the exact pre-check: rounding can only keep more objects, never fewer
            reach = half_diag + vehicle.diagonal / 2 + abs(vehicle.speed) * dt
            for j in np.flatnonzero(dist <= reach * 1.01 + 1e-3):
                vehicle.handle_collisions(self.objects[j], dt)


def _obstacles(world: AbstractEnv, scene: Scene) -> None:
    """Every landmark becomes a solid highway-env obstacle of its footprint,
    coloured explicitly (a crashed object would otherwise turn red)."""
    for lm in scene.landmarks:
        ob = Obstacle(world.road, [lm.x, lm.y], heading=lm.heading)
        ob.LENGTH, ob.WIDTH = lm.length, lm.width
        ob.diagonal = math.hypot(lm.length, lm.width)
        ob.color = COLOR_RGB.get(lm.color, LANDMARK_TOPDOWN) if lm.color else LANDMARK_TOPDOWN
        ob.landmark_id = lm.id
        world.road.objects.append(ob)


def _ego(world: AbstractEnv, scene: Scene, speed: float) -> Vehicle:
    x, y, h = scene.ego_start
    ego = world.action_type.vehicle_class(world.road, [x, y], h, speed)
    ego.color = EGO_COLOR
    world.road.vehicles.append(ego)
    world.controlled_vehicles = [ego]
    return ego


class _SceneWorld:
    """Mixin: a world built from `self.scene`; termination is the harness's job."""

    scene: Scene
    rng: np.random.Generator

    def __init__(self, scene: Scene, rng: np.random.Generator, render_mode: str | None = None):
        self.scene = scene
        self.rng = rng
        super().__init__(None, render_mode)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """highway-env's `AbstractEnv.reset` (highway-env 1.12) without its
        observation and info, which nobody here reads (the camera is ours; a
        parking KinematicsGoal observation and info cost ~10 ms per reset, and
        every world is reset twice: in highway-env's constructor and by
        `make_world`). The world is the same; returns (None, {})."""
        gym.Env.reset(self, seed=seed, options=options)
        if options and "config" in options:
            self.configure(options["config"])
        self.update_metadata()
        self.define_spaces()        # first, to set the controlled vehicle class from the action space
        self.time = self.steps = 0
        self.done = False
        self._reset()
        if self.road is not None:
            self.road.neighbour_vehicles_connected_lanes = self.config["neighbour_vehicles_connected_lanes"]
        self.define_spaces()        # second, to link the observation and action to the vehicles
        return None, {}

    def advance(self, action) -> None:
        """One policy step of the dynamics (highway-env's `step` without its
        observation, reward and info, which nobody here reads: building the
        kinematics observation through pandas took about 60% of a step). The
        vehicles move exactly as under `step`."""
        if self.road is None or self.vehicle is None:
            raise RuntimeError("advance() before reset()")
        self.time += 1 / self.config["policy_frequency"]
        self._simulate(action)

    def _reward(self, action) -> float:
        return 0.0

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed)

    def _is_truncated(self) -> bool:
        return False


class CurbsideWorld(_SceneWorld, AbstractEnv):
    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(_BASE_CONFIG)
        return cfg

    def _reset(self) -> None:
        net = NearNetwork()
        c, s = LineType.CONTINUOUS_LINE, LineType.STRIPED
        L0, L1 = cb.X_MIN, cb.X_MAX
        w = cb.LANE_W
        pw = cb.PARK_W
        net.add_lane("a", "b", StraightLane([L0, w / 2], [L1, w / 2], width=w, line_types=(s, c), speed_limit=13.9))
        net.add_lane("b", "a", StraightLane([L1, -w / 2], [L0, -w / 2], width=w, line_types=(s, c), speed_limit=13.9))
        yp = cb.PARK_IN + pw / 2
        net.add_lane("p", "q", StraightLane([L0, yp], [L1, yp], width=pw, line_types=(c, c), speed_limit=5.0))
        net.add_lane("q", "p", StraightLane([L1, -yp], [L0, -yp], width=pw, line_types=(c, c), speed_limit=5.0))
        self.road = NearRoad(network=net, np_random=self.np_random, record_history=False)
        spec = self.scene.spec
        ego = _ego(self, self.scene, spec.ego.speed_mps)
        _obstacles(self, self.scene)
        self._traffic(ego, spec.traffic.count, spec.traffic.speed_mps)

    def _traffic(self, ego: Vehicle, count: int, speed: float) -> None:
        """Moving vehicles: ahead in the ego lane and oncoming, spaced out."""
        for j in range(count):
            oncoming = j % 2 == 0 or j >= 4
            if oncoming:
                x = ego.position[0] + 40.0 + 30.0 * (j // 2) + float(self.rng.uniform(0, 15))
                v = IDMVehicle(self.road, [x, -cb.LANE_W / 2], math.pi, speed,
                               target_lane_index=("b", "a", 0), target_speed=speed, enable_lane_change=False)
            else:
                x = ego.position[0] + 25.0 + 35.0 * (j // 2) + float(self.rng.uniform(0, 10))
                v = IDMVehicle(self.road, [x, cb.LANE_W / 2], 0.0, speed,
                               target_lane_index=("a", "b", 0), target_speed=speed, enable_lane_change=False)
            v.color = COLOR_RGB["silver"]
            v.traffic_color = ("silver", "white", "black", "blue")[j % 4]
            self.road.vehicles.append(v)


class ParkingWorld(_SceneWorld, ParkingEnv):
    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(_BASE_CONFIG)
        cfg.update({"observation": {"type": "KinematicsGoal", "features": ["x", "y", "vx", "vy", "cos_h", "sin_h"],
                                    "scales": [100, 100, 5, 5, 1, 1], "normalize": False},
                    "add_walls": False, "vehicles_count": 0, "centering_position": [0.3, 0.5]})
        return cfg

    def _reward(self, action) -> float:
        return 0.0

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed)

    def _is_truncated(self) -> bool:
        return False

    def _create_road(self, spots: int = pk.N_SPOTS) -> None:
        net = NearNetwork()
        lt = (LineType.CONTINUOUS, LineType.CONTINUOUS)
        for i in range(pk.N_SPOTS):
            x = pk.bay_center_x(i)
            y0, y1 = pk.AISLE_HALF, pk.AISLE_HALF + pk.SPOT_D
            net.add_lane("a", "b", StraightLane([x, y0], [x, y1], width=pk.SPOT_W, line_types=lt))
            net.add_lane("b", "c", StraightLane([x, -y0], [x, -y1], width=pk.SPOT_W, line_types=lt))
        net.add_lane("s", "e", StraightLane([pk.X_MIN, 0.0], [pk.X_MAX, 0.0], width=2 * pk.AISLE_HALF,
                                             line_types=(LineType.NONE, LineType.NONE)))
        self.road = NearRoad(network=net, np_random=self.np_random, record_history=False)

    def _create_vehicles(self) -> None:
        spec = self.scene.spec
        ego = _ego(self, self.scene, spec.ego.speed_mps)
        # highway-env's parking observation needs a goal; put it on the first
        # target region (or far away). Our camera never draws it.
        if self.scene.regions:
            c = self.scene.regions[0].center
            lane = self.road.network.get_closest_lane_index(np.array(c), 0.0)
            heading = self.road.network.get_lane(lane).heading
            ego.goal = Landmark(self.road, [float(c[0]), float(c[1])], heading=heading)
        else:
            ego.goal = Landmark(self.road, [pk.X_MAX + 100.0, 0.0], heading=0.0)
        self.road.objects.append(ego.goal)
        _obstacles(self, self.scene)
