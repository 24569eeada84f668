"""Paths in road coordinates and a tracker for highway-env's bicycle model:
the cosine S the controller plans along the road, distances along a
polyline, and the steering that makes the car's centre follow it."""
from __future__ import annotations

import math

import numpy as np


def s_radius(length: float, dv: float) -> float:
    """Tightest radius of a cosine S shifting `dv` across over `length` along the road."""
    if abs(dv) < 0.05:
        return math.inf
    return float(2.0 * max(length, 1e-3) ** 2 / (math.pi ** 2 * abs(dv)))


def s_curve(u0: float, v0: float, ug: float, vg: float, R: float,
             strict: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Straight along v0, then a cosine S shifting to vg whose tightest radius
    is R, ending at (ug, vg) heading along the road, then a run-out. If there
    is not enough room, the S starts right away and is tighter, or with
    `strict` keeps radius R and ends beyond ug."""
    dv = vg - v0
    if abs(dv) < 0.05:
        return np.array([u0, ug, ug + 8.0]), np.array([v0, vg, vg])
    length = math.pi * math.sqrt(R * abs(dv) / 2)   # max curvature dv pi^2 / (2 L^2) = 1 / R
    us = max(ug - length, u0 + 0.5)
    if not strict:
        length = max(ug - us, 1.0)
    t = np.linspace(0, 1, 24)[1:]
    u = np.concatenate([[u0, us], us + length * t, [max(ug, us + length) + 8.0]])
    v = np.concatenate([[v0, v0], v0 + dv * (1 - np.cos(np.pi * t)) / 2, [vg]])
    return u, v


def closest_index(path: np.ndarray, p: np.ndarray) -> tuple[int, float]:
    seg = path[1:] - path[:-1]
    rel = p - path[:-1]
    L2 = (seg ** 2).sum(1) + 1e-12
    t = np.clip((rel * seg).sum(1) / L2, 0, 1)
    proj = path[:-1] + seg * t[:, None]
    d = ((proj - p) ** 2).sum(1)
    i = int(np.argmin(d))
    return i, float(t[i])


def distance_along(path: np.ndarray, p: np.ndarray, goal: np.ndarray) -> float:
    """Path length from the projection of p to the path point nearest the goal."""
    i, t = closest_index(path, p)
    j, tg = closest_index(path, goal)
    seg_len = np.hypot(*(path[1:] - path[:-1]).T)
    if j < i or (j == i and tg < t):
        return 0.0
    if j == i:
        return float((tg - t) * seg_len[i])
    return float((1 - t) * seg_len[i] + seg_len[i + 1:j].sum() + tg * seg_len[j])


def turn_ahead(path: np.ndarray, i: int, t: float, preview: float) -> float:
    """How much the path direction turns between the closest point and `preview` metres on."""
    if preview <= 0 or i + 1 >= len(path) - 1:
        return 0.0
    seg_len = np.hypot(*(path[1:] - path[:-1]).T)
    pos, k = (1 - t) * seg_len[i], i
    while preview > pos and k + 1 < len(seg_len):
        k += 1
        pos += seg_len[k]
    a, b = path[i + 1] - path[i], path[k + 1] - path[k]
    return (math.atan2(b[1], b[0]) - math.atan2(a[1], a[0]) + math.pi) % (2 * math.pi) - math.pi


def track(path: np.ndarray, p: np.ndarray, heading: float, k_e: float = 0.5,
           preview: float = 0.0) -> float:
    """Steering that makes the car's CENTRE follow the polyline. The centre of
    highway-env's bicycle moves along heading + beta, beta = atan(tan(delta) / 2)
    (the slip follows the steering at once), and the heading turns at
    v sin(beta) / (L/2). So the slip is chosen to point the centre's velocity
    along the path direction `preview` metres ahead, less a correction for the
    lateral error: on a curve this settles at the steady-state slip by itself,
    and at a curve's entry it turns the right way at once."""
    i, t = closest_index(path, p)
    seg = path[i + 1] - path[i]
    psi = math.atan2(seg[1], seg[0])
    rel = p - (path[i] + seg * t)
    e = -math.sin(psi) * rel[0] + math.cos(psi) * rel[1]
    psi_ahead = psi + turn_ahead(path, i, t, preview)
    err = (psi_ahead - heading + math.pi) % (2 * math.pi) - math.pi
    beta = float(np.clip(err - math.atan(k_e * e), -0.44, 0.44))    # |beta| <= its value at 45 deg
    return float(math.atan(2 * math.tan(beta)))
