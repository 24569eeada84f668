"""Pinhole front camera: intrinsics, pose from the ego, projection and
back-projection to the flat ground.

Conventions (docs/conventions.md, docs/camera.md): world frame is highway-env's, x along
the road, y to the driver's right, z down (ground at z = 0, the camera at
z = -mount_height). Camera axes: right = (-sin h, cos h, 0), down = (0, 0, 1),
forward = (cos h, sin h, 0), then turned by `yaw_deg` (to the right), pitched
down by `pitch_deg` and rolled by `roll_deg` about the optical axis (its right
side down). A point at +y in front of the car therefore appears right of the
image centre. `draw_camera` draws a scenario's `camera_jitter:` per episode.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, replace

import numpy as np

from envs.spec import JITTER_FIELDS, CameraJitter, CameraSpec

NEAR_M = 0.05


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_spec(cls, spec: CameraSpec) -> "Intrinsics":
        f = (spec.width / 2.0) / math.tan(math.radians(spec.fov_deg) / 2.0)
        return cls(f, f, spec.width / 2.0, spec.height / 2.0, spec.width, spec.height)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


@dataclass(frozen=True)
class CameraPose:
    """World-to-camera rotation `R` (rows: right, down, forward) and centre `C`."""

    R: np.ndarray
    C: np.ndarray

    def to_dict(self) -> dict:
        return {"R": self.R.tolist(), "C": self.C.tolist()}


class Camera:
    """A pinhole camera mounted on the ego, looking along its heading."""

    def __init__(self, spec: CameraSpec | None = None):
        self.spec = spec or CameraSpec()
        self.K = Intrinsics.from_spec(self.spec)

    @property
    def width(self) -> int:
        return self.spec.width

    @property
    def height(self) -> int:
        return self.spec.height

    def pose(self, x: float, y: float, heading: float) -> CameraPose:
        """Camera pose for an ego at (x, y) with `heading` (radians)."""
        c, s = math.cos(heading), math.sin(heading)
        p = math.radians(self.spec.pitch_deg)
        cy, sy = (c, s) if not self.spec.yaw_deg else \
            (math.cos(heading + math.radians(self.spec.yaw_deg)), math.sin(heading + math.radians(self.spec.yaw_deg)))
        fwd = np.array([cy, sy, 0.0])
        down = np.array([0.0, 0.0, 1.0])
        right = np.array([-sy, cy, 0.0])
        fwd_p = math.cos(p) * fwd + math.sin(p) * down
        down_p = -math.sin(p) * fwd + math.cos(p) * down
        if self.spec.roll_deg:
            r = math.radians(self.spec.roll_deg)
            right, down_p = math.cos(r) * right + math.sin(r) * down_p, -math.sin(r) * right + math.cos(r) * down_p
        R = np.stack([right, down_p, fwd_p])
        off = self.spec.forward_offset_m      # the mount sits on the ego's axis, whatever the yaw
        C = np.array([x + off * c, y + off * s, -self.spec.mount_height_m])
        return CameraPose(R, C)

    # -- projection ---------------------------------------------------------
    def world_to_camera(self, pose: CameraPose, pts: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) camera coordinates (x right, y down, z forward)."""
        return (np.asarray(pts, dtype=np.float64) - pose.C) @ pose.R.T

    def project(self, pose: CameraPose, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> (N, 2) pixels (x=column, y=row) and (N,) z-depth.

        Points at or behind the near plane get NaN pixels.
        """
        pc = self.world_to_camera(pose, pts)
        z = pc[:, 2]
        ok = z > NEAR_M
        uv = np.full((len(pc), 2), np.nan)
        uv[ok, 0] = self.K.fx * pc[ok, 0] / z[ok] + self.K.cx
        uv[ok, 1] = self.K.fy * pc[ok, 1] / z[ok] + self.K.cy
        return uv, z

    def project_ground(self, pose: CameraPose, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground points (N, 2) -> pixels and depth."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return self.project(pose, np.column_stack([xy, np.zeros(len(xy))]))

    def pixel_rays(self, pose: CameraPose, uv: np.ndarray) -> np.ndarray:
        """World-frame ray directions through pixels (N, 2) (not normalised; camera z = 1)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        d = np.column_stack([(uv[:, 0] - self.K.cx) / self.K.fx,
                             (uv[:, 1] - self.K.cy) / self.K.fy,
                             np.ones(len(uv))])
        return d @ pose.R

    def backproject_ground(self, pose: CameraPose, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> ground points (N, 2) on z = 0; NaN above the horizon."""
        rays = self.pixel_rays(pose, uv)
        out = np.full((len(rays), 2), np.nan)
        dz = rays[:, 2]
        ok = dz > 1e-9
        t = -pose.C[2] / dz[ok]
        out[ok] = pose.C[:2] + rays[ok, :2] * t[:, None]
        return out

    def backproject_depth(self, pose: CameraPose, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) with z-depth (N,) -> world points (N, 3)."""
        rays = self.pixel_rays(pose, uv)
        return pose.C + rays * np.asarray(depth, dtype=np.float64).reshape(-1, 1)


JITTER_STREAM = zlib.crc32(b"camera_jitter")


def draw_camera(base: CameraSpec, jitter: CameraJitter | None, seed: int) -> CameraSpec:
    """The camera of one episode: each range of `jitter` drawn uniformly from
    `seed` (the episode's), the other fields of `base` kept. One uniform per
    key whether or not it is given, so a key's draw does not depend on the
    others; values rounded to 1e-4 (they are recorded)."""
    if jitter is None:
        return base
    u = np.random.default_rng([int(seed), JITTER_STREAM]).uniform(size=len(JITTER_FIELDS))
    ranges = jitter.ranges()
    kw = {name: round(float(lo + ui * (hi - lo)), 4)
          for ui, name in zip(u, JITTER_FIELDS.values()) if name in ranges for lo, hi in [ranges[name]]}
    return replace(base, **kw) if kw else base
