"""From the camera to the ground plane, for the goal controller: predicted
image polygons back-projected onto the flat ground, obstacle points from the
depth buffer, and the car's footprint tested against them."""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from envs.camera import Camera

CAR_LENGTH, CAR_WIDTH = 5.0, 2.0   # highway-env Vehicle.LENGTH / WIDTH
BAND_SLACK_M = 1e-6                # obstacle_points' pre-filter: far above any rounding of the height


def ground_polygon(camera: Camera, pose, poly_px: np.ndarray, max_range: float) -> np.ndarray | None:
    """Back-project an image polygon onto the ground; None if it is unusable."""
    poly = np.asarray(poly_px, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.isfinite(poly).all():
        return None
    g = camera.backproject_ground(pose, poly)
    ok = np.isfinite(g).all(axis=1)
    if ok.sum() < 3:
        return None
    g = g[ok]
    r = np.hypot(g[:, 0] - pose.C[0], g[:, 1] - pose.C[1])
    if r.min() > max_range:
        return None
    # clamp far vertices (near the horizon) to the max range along their ray
    far = r > max_range
    if far.any():
        d = g[far] - pose.C[:2]
        g[far] = pose.C[:2] + d * (max_range / r[far])[:, None]
    return g


def obstacle_points(camera: Camera, pose, depth: np.ndarray, max_range: float, step: int = 6,
                    min_height: float = 0.25, max_height: float = 2.5) -> np.ndarray:
    """World xy of what stands 0.25-2.5 m above the ground within `max_range`,
    from the camera's z-depth (every `step`-th pixel): vehicles, people, cones,
    walls. World z points down (the ground is z = 0)."""
    d = np.asarray(depth)       # only the sampled pixels are converted to float64 below
    if d.ndim != 2:
        return np.zeros((0, 2))
    H, W = d.shape
    sy, sx = _grid_steps(camera, H, W, step)
    z = d[sy // 2:H:sy, sx // 2:W:sx].reshape(-1).astype(np.float64)
    ok = np.isfinite(z) & (z > 0) & (z < max_range)
    if not ok.any():
        return np.zeros((0, 2))
    # the rays of the sampled pixels (in the camera's own resolution), as `Camera.pixel_rays` makes them
    dx, dy = _grid_directions(camera.K, camera.width, camera.height, H, W, sy, sx)
    R = pose.R
    # most sampled points are ground: a height from the same products summed in numpy (within ~1e-12 m
    # of the matrix product's) leaves out those far outside the band; the rest get the exact rays
    rough = pose.C[2] + (dx * R[0, 2] + dy * R[1, 2] + R[2, 2]) * z
    ok &= (rough < -min_height + BAND_SLACK_M) & (rough > -max_height - BAND_SLACK_M)
    dirs = np.empty((int(np.count_nonzero(ok)), 3))
    dirs[:, 0] = dx[ok]
    dirs[:, 1] = dy[ok]
    dirs[:, 2] = 1.0
    rays = dirs @ R
    zk = z[ok]
    height = pose.C[2] + rays[:, 2] * zk
    keep = (height < -min_height) & (height > -max_height)
    return pose.C[:2] + rays[keep, :2] * zk[keep, None]


@lru_cache(maxsize=32)
def _grid_directions(K, cam_w: int, cam_h: int, H: int, W: int, sy: int, sx: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame x and y of the rays through the sampled pixel grid,
    flattened row-major (the z component is 1)."""
    u = np.arange(sx // 2, W, sx) * (cam_w / W)
    v = np.arange(sy // 2, H, sy) * (cam_h / H)
    dx = np.broadcast_to((u - K.cx) / K.fx, (len(v), len(u))).reshape(-1)
    dy = np.broadcast_to(((v - K.cy) / K.fy)[:, None], (len(v), len(u))).reshape(-1)
    dx.setflags(write=False)
    dy.setflags(write=False)
    return dx, dy


def _grid_steps(camera: Camera, H: int, W: int, step: int) -> tuple[int, int]:
    return max(1, int(round(step * H / camera.height))), max(1, int(round(step * W / camera.width)))


def obstacle_rows(camera: Camera, H: int, W: int, step: int = 6) -> np.ndarray:
    """(H,) uint8: on the depth rows `obstacle_points` reads, its column step
    sx (it reads every sx-th column from sx // 2; 1: every column), 0 on the
    rows it does not read: the renderer's `Needs.rows` (the rest of the frame
    may be left unrendered)."""
    rows = np.zeros(H, np.uint8)
    sy, sx = _grid_steps(camera, H, W, step)
    rows[sy // 2:H:sy] = min(sx, 255)
    return rows


def footprint_touches(points: np.ndarray, centre, direction, margin: float, ahead: float = 0.0) -> bool:
    """Whether any point lies inside the car's rectangle (plus `margin`, and
    `ahead` more in front) centred at `centre` with its length along the unit
    vector `direction`."""
    rel = np.asarray(points) - np.asarray(centre)
    du = rel @ np.asarray(direction)
    dv = rel @ np.array([-direction[1], direction[0]])
    half = CAR_LENGTH / 2 + margin
    return bool(((du > -half) & (du < half + ahead) & (np.abs(dv) < CAR_WIDTH / 2 + margin)).any())


def polygon_centroid_axis(g: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Area centroid, principal-axis angle and area of a ground polygon."""
    x, y = g[:, 0], g[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    area = cross.sum() / 2
    if abs(area) < 1e-6:
        c = g.mean(0)
        d = g - c
    else:
        cx = ((x + xs) * cross).sum() / (6 * area)
        cy = ((y + ys) * cross).sum() / (6 * area)
        c = np.array([cx, cy])
        d = g - c
    cov = d.T @ d
    w, v = np.linalg.eigh(cov)
    major = v[:, int(np.argmax(w))]
    return c, float(math.atan2(major[1], major[0])), abs(float(area))
