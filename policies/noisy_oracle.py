"""The noisy-oracle family: the oracle (reads GT) with controlled, seeded
degradations, a yardstick for how much grounding quality the closed loop needs.

Per frame, in this order: the frame is dropped with probability `drop_p`
(absent answer); existence is flipped with probability `flip_p` (a target
frame answers absent, a frame without one answers the false-positive region);
the GT region is dilated by `dilate_px` pixels (negative: eroded) and every
vertex is jittered by Gaussian noise of `jitter_px` pixels (std). With
`fp_region` > 0 every frame without the target answers a fixed lane-width
region that many metres ahead. Randomness is seeded per sample id (and
`seed`), so answers do not depend on order or workers.
"""
from __future__ import annotations

import zlib

import cv2
import numpy as np

from policies.base import Observation, Policy, Prediction, Requirements
from policies.baselines import _probs, lane_region

FLIP_FP_AHEAD_M = 15.0     # where a flipped "present" answer puts its region when fp_region is 0


class NoisyOraclePolicy(Policy):
    name = "noisy-oracle"
    requirements = Requirements(ground_truth=True)

    def __init__(self, jitter_px: float = 0.0, dilate_px: int = 0, drop_p: float = 0.0, flip_p: float = 0.0,
                 fp_region: float = 0.0, seed: int = 0):
        self.jitter_px, self.dilate_px = float(jitter_px), int(dilate_px)
        self.drop_p, self.flip_p = float(drop_p), float(flip_p)
        self.fp_region, self.seed = float(fp_region), int(seed)

    def describe(self) -> dict:
        return {**super().describe(), "options": {"jitter_px": self.jitter_px, "dilate_px": self.dilate_px,
                                                  "drop_p": self.drop_p, "flip_p": self.flip_p,
                                                  "fp_region": self.fp_region, "seed": self.seed}}

    def _rng(self, obs: Observation) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(obs.sample_id.encode())])

    def _predict(self, obs: Observation) -> Prediction:
        gt = obs.ground_truth
        rng = self._rng(obs)
        # draw every variate each frame so one setting does not shift another's noise
        drop, flip = rng.random() < self.drop_p, rng.random() < self.flip_p
        if drop:
            return Prediction(0.0, [], _probs(False, 0))
        if not gt.exists:       # a false positive when flipped, or the constant region
            return self._false_positive(obs) if flip or self.fp_region > 0 else Prediction(0.0, [], _probs(False, 0))
        if flip:
            return Prediction(0.0, [], _probs(False, 0))
        polys = [np.asarray(p, dtype=np.float64) for p in gt.polygons]
        if self.dilate_px:
            polys = morph_polygons(polys, obs.camera.height, obs.camera.width, self.dilate_px)
        if self.jitter_px > 0:
            polys = [p + rng.normal(0.0, self.jitter_px, p.shape) for p in polys]
        if not polys:
            return Prediction(0.0, [], _probs(False, 0))
        return Prediction(1.0, polys, _probs(True, len(polys)))

    def _false_positive(self, obs: Observation) -> Prediction:
        return Prediction(1.0, [lane_region(obs.camera, self.fp_region or FLIP_FP_AHEAD_M)], _probs(True, 1))


def morph_polygons(polys: list[np.ndarray], height: int, width: int, px: int) -> list[np.ndarray]:
    """Polygons dilated (px > 0) or eroded (px < 0) by |px| pixels, via a mask and its outer contours."""
    mask = np.zeros((height, width), np.uint8)
    for p in polys:
        if len(p) >= 3 and np.isfinite(p).all():
            cv2.fillPoly(mask, [np.round(p).astype(np.int32)], 1)
    k = 2 * abs(px) + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    mask = cv2.dilate(mask, kernel) if px > 0 else cv2.erode(mask, kernel)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [c.reshape(-1, 2).astype(np.float64) for c in contours if len(c) >= 3]
