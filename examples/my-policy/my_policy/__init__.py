"""An example sim-eval plug-in policy.

It answers "present" when the instruction names a colour and, as its region,
the ego lane a configurable distance ahead: a deliberately simple model that
shows the interface (numpy in, pixel polygons out), not a good one.
Install with `pip install -e examples/my-policy`; then `sim-eval policies`
lists `my-policy` and every command takes `--policy my-policy`.
"""
from __future__ import annotations

import math

import numpy as np

from sim_eval import Observation, Policy, Prediction, Requirements

COLOURS = ("red", "blue", "white", "black", "silver", "yellow", "green")


class MyPolicy(Policy):
    name = "my-policy"
    requirements = Requirements(rgb=True, resolution=(640, 360))

    def __init__(self, ahead_m: float = 15.0):
        if not (math.isfinite(ahead_m) and 4.0 <= ahead_m <= 100.0):
            raise ValueError(f"my-policy: ahead_m={ahead_m!r}; allowed: 4-100")
        self.ahead_m = float(ahead_m)

    def _predict(self, obs: Observation) -> Prediction:
        if not any(c in obs.instruction.lower() for c in COLOURS):
            return Prediction(0.1, [], np.array([0.9, 0.1, 0.0]))
        return Prediction(0.8, [self._lane_polygon(obs)], np.array([0.2, 0.7, 0.1]))

    def _lane_polygon(self, obs: Observation) -> np.ndarray:
        """The ego lane from ahead_m - 3 to ahead_m + 3 metres, projected with the camera it was given."""
        cam = obs.camera
        f = cam.width / 2 / math.tan(math.radians(cam.fov_deg) / 2)
        pitch = math.radians(cam.pitch_deg)
        pts = []
        for x, y in ((self.ahead_m - 3, -1.6), (self.ahead_m - 3, 1.6), (self.ahead_m + 3, 1.6),
                     (self.ahead_m + 3, -1.6)):
            x -= cam.forward_offset_m
            z = x * math.cos(pitch) + cam.mount_height_m * math.sin(pitch)      # depth along the optical axis
            v = -x * math.sin(pitch) + cam.mount_height_m * math.cos(pitch)     # down in the camera frame
            pts.append((cam.width / 2 + f * y / z, cam.height / 2 + f * v / z))
        return np.array(pts, dtype=np.float64)


def make_policy(checkpoint: str | None = None, **options) -> MyPolicy:
    """The entry point's factory: sim-eval calls it with --policy-opt options (and checkpoint= if given)."""
    if checkpoint is not None:
        raise ValueError("my-policy takes no checkpoint")
    return MyPolicy(**options)
