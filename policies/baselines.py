"""Baselines: the bounds and trivial answers every table needs.

- `oracle`: the ground-truth polygons (reads GT): the upper bound.
- `oracle-amodal`: the amodal target polygons, hidden parts too (reads GT).
- `no-target`: always absent (the paper's trivial answer).
- `lane-ahead`: always present: a fixed 6 m region in the ego lane ~15 m ahead.
- `random`: seeded coin flip for existence and a random lane-width region.
- `gt-existence+lane`: oracle existence (reads GT) with the fixed lane region,
  separating existence from localisation.
"""
from __future__ import annotations

import zlib

import numpy as np

from envs.camera import Camera
from policies.base import Observation, Policy, Prediction, Requirements

LANE_HALF_W = 1.75


def ground_box_polygon(cam_spec, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """A ground rectangle in the ego frame (x ahead, y right) as an image polygon."""
    cam = Camera(cam_spec)
    pose = cam.pose(0.0, 0.0, 0.0)
    pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)
    uv, _ = cam.project_ground(pose, pts)
    return uv


def lane_region(cam_spec, ahead_m: float = 15.0, length_m: float = 6.0) -> np.ndarray:
    return ground_box_polygon(cam_spec, ahead_m - length_m / 2, ahead_m + length_m / 2, -LANE_HALF_W, LANE_HALF_W)


def _probs(exists: bool, n: int) -> np.ndarray:
    if not exists:
        return np.array([1.0, 0.0, 0.0])
    return np.array([0.0, 1.0, 0.0]) if n <= 1 else np.array([0.0, 0.0, 1.0])


class OraclePolicy(Policy):
    name = "oracle"
    requirements = Requirements(rgb=False, ground_truth=True)   # reads only the ground truth

    def _predict(self, obs: Observation) -> Prediction:
        gt = obs.ground_truth
        polys = [np.asarray(p, dtype=np.float64) for p in gt.polygons] if gt.exists else []
        return Prediction(1.0 if gt.exists else 0.0, polys, _probs(gt.exists, len(gt.polygons)),
                          mask=gt.mask if gt.exists else None)


class OracleAmodalPolicy(Policy):
    """The amodal target polygons (reads GT): every target region in view,
    hidden or not; separates what visibility limits from what the controller
    does. Where no amodal polygons are given (open-loop samples) it answers as
    `oracle`."""

    name = "oracle-amodal"
    requirements = Requirements(ground_truth=True)

    def _predict(self, obs: Observation) -> Prediction:
        gt = obs.ground_truth
        if gt.amodal_polygons is None:
            return OraclePolicy._predict(self, obs)
        polys = [np.asarray(p, dtype=np.float64) for p in gt.amodal_polygons]
        return Prediction(1.0 if polys else 0.0, polys, _probs(bool(polys), len(polys)))


class NoTargetPolicy(Policy):
    name = "no-target"

    def _predict(self, obs: Observation) -> Prediction:
        return Prediction(0.0, [], _probs(False, 0))


class LaneAheadPolicy(Policy):
    name = "lane-ahead"

    def __init__(self, ahead_m: float = 15.0):
        self.ahead_m = ahead_m

    def _predict(self, obs: Observation) -> Prediction:
        return Prediction(1.0, [lane_region(obs.camera, self.ahead_m)], _probs(True, 1))


class RandomPolicy(Policy):
    """Existence by a seeded coin (p = 2/3, the share of target samples), the
    region a random lane-width box 8-45 m ahead in one of the lanes."""

    name = "random"

    def __init__(self, seed: int = 0):
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def _predict(self, obs: Observation) -> Prediction:
        # seeded per sample so results do not depend on order or workers
        rng = (np.random.default_rng([self.seed, zlib.crc32(obs.sample_id.encode())]) if obs.sample_id
               else self._rng)
        if rng.random() >= 2 / 3:
            return Prediction(0.0, [], _probs(False, 0))
        ahead = float(rng.uniform(8, 45))
        lat = float(rng.choice([-5.0, -1.75, 1.75, 5.0]))
        poly = ground_box_polygon(obs.camera, ahead - 3, ahead + 3, lat - 1.4, lat + 1.4)
        return Prediction(1.0, [poly], _probs(True, 1))


class GTExistenceLanePolicy(Policy):
    name = "gt-existence+lane"
    requirements = Requirements(ground_truth=True)

    def _predict(self, obs: Observation) -> Prediction:
        if not obs.ground_truth.exists:
            return Prediction(0.0, [], _probs(False, 0))
        return Prediction(1.0, [lane_region(obs.camera)], _probs(True, 1))
