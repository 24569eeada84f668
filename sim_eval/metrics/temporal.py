"""Grounding over time: per-episode temporal metrics from a closed-loop row's
frame records (definitions: docs/metrics-temporal.md).

Pure functions of the frames (`step`, `gt_type`, `pred_exists`, `exist_prob`,
`iou`, `pred_polygons` in the scenario camera's pixels), the ego trajectory
([x, y, heading, speed] per control step), the goal trace ([step, x, y]),
the true regions (world polygons) and the step the controller committed.
Predicted polygons are back-projected to the ground with the true camera and
compared on a raster ground grid (no shapely at run time).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from envs.camera import Camera
from envs.spec import CameraSpec
from policies.ground_geometry import ground_polygon
from sim_eval.metrics.raster import rasterize_polygons

CORRECT_IOU = 0.5            # a present answer is correct at this IoU (and an absent one when the GT is absent)
CONFIDENT_P = 0.9            # a confident false positive: exist_prob >= this on a frame without the target
RETARGET_M = 4.0             # the goal moved this far between two goal updates: it switched region
GRID_CELL_M = 0.1            # ground raster cell
MAX_GRID_CELLS = 4_000_000   # larger boxes get a coarser cell
MAX_RANGE_M = 70.0           # back-projection range (the controller's max_range_m)
GOAL_ERROR_BINS = (("0-10", 0.0, 10.0), ("10-20", 10.0, 20.0), ("20-40", 20.0, 40.0), ("40+", 40.0, math.inf))


@dataclass(frozen=True)
class TemporalMetrics:
    """One episode's temporal metrics (None where undefined for the episode)."""

    stability: float | None               # mean ground IoU of consecutive present groundings
    drift_m_per_m: float | None           # predicted goal-centre movement per metre driven
    exist_flips: int                      # present/absent changes while the frame GT stays the same
    flip_rate: float | None               # ... per pair of consecutive groundings with the same GT
    longest_wrong_run: int                # groundings in a row with a wrong answer
    time_to_correct_s: float | None       # first target frame -> first correct grounding
    commit_latency_groundings: int | None  # groundings after the first target frame until the commit
    commit_latency_s: float | None
    retargets: int                        # goal switches between regions
    goal_error_by_distance: dict          # bin -> mean metres from the goal to the nearest true region
    time_to_false_positive_s: float | None  # no-target episodes: first present answer
    confident_fp_share: float | None      # no-target episodes: share of frames with p >= 0.9

    def to_dict(self) -> dict:
        return asdict(self)


def gt_present(frame: dict) -> bool:
    return frame.get("gt_type") != "no-target"


def is_correct(frame: dict) -> bool:
    """Existence right and, when the target is present, IoU >= CORRECT_IOU."""
    if gt_present(frame):
        return bool(frame.get("pred_exists")) and float(frame.get("iou") or 0.0) >= CORRECT_IOU
    return not frame.get("pred_exists")


# -- ground regions ---------------------------------------------------------------------------

def ground_regions(frames: list[dict], trajectory: list, camera: CameraSpec,
                   max_range: float = MAX_RANGE_M) -> list[list[np.ndarray]]:
    """Per frame, its predicted polygons on the ground (world xy), seen from
    the ego pose at the frame's step; [] for an absent answer."""
    cam = Camera(camera)
    out = []
    for f in frames:
        polys = []
        if f.get("pred_exists") and f.get("step") is not None and f["step"] < len(trajectory):
            x, y, h = trajectory[f["step"]][:3]
            pose = cam.pose(float(x), float(y), float(h))
            for p in f.get("pred_polygons") or []:
                g = ground_polygon(cam, pose, np.asarray(p, dtype=np.float64), max_range)
                if g is not None:
                    polys.append(g)
        out.append(polys)
    return out


def _raster(polys: list[np.ndarray], origin: np.ndarray, cell: float, shape: tuple[int, int]) -> np.ndarray:
    mask, _ = rasterize_polygons([(p - origin) / cell for p in polys], shape[0], shape[1])
    return mask


def ground_iou(a: list[np.ndarray], b: list[np.ndarray], cell: float = GRID_CELL_M) -> float | None:
    """IoU of two unions of ground polygons on a common raster; None if either is empty."""
    if not a or not b:
        return None
    pts = np.concatenate(a + b)
    lo, hi = pts.min(0) - cell, pts.max(0) + cell
    span = hi - lo
    cell = max(cell, math.sqrt(float(span[0] * span[1]) / MAX_GRID_CELLS))
    shape = (int(math.ceil(span[1] / cell)), int(math.ceil(span[0] / cell)))
    ma, mb = _raster(a, lo, cell, shape), _raster(b, lo, cell, shape)
    union = int((ma | mb).sum())
    return None if union == 0 else float((ma & mb).sum()) / union


def region_centre(polys: list[np.ndarray]) -> np.ndarray | None:
    """Area-weighted centroid of ground polygons (None if empty or degenerate)."""
    tot, acc = 0.0, np.zeros(2)
    for g in polys:
        x, y = g[:, 0], g[:, 1]
        xs, ys = np.roll(x, -1), np.roll(y, -1)
        cross = x * ys - xs * y
        a = cross.sum() / 2
        if abs(a) < 1e-9:
            continue
        c = np.array([((x + xs) * cross).sum(), ((y + ys) * cross).sum()]) / (6 * a)
        tot += abs(a)
        acc += abs(a) * c
    return None if tot <= 0 else acc / tot


def world_stability(ground: list[list[np.ndarray]]) -> float | None:
    """Mean ground IoU over consecutive groundings that both answered with a region."""
    ious = [ground_iou(a, b) for a, b in zip(ground, ground[1:])]
    ious = [v for v in ious if v is not None]
    return None if not ious else float(np.mean(ious))


def _path_length(trajectory: list, s0: int, s1: int) -> float:
    xy = np.asarray([t[:2] for t in trajectory[s0:s1 + 1]], dtype=float)
    return 0.0 if len(xy) < 2 else float(np.hypot(*np.diff(xy, axis=0).T).sum())


def centre_drift(frames: list[dict], ground: list[list[np.ndarray]], trajectory: list,
                 min_driven_m: float = 0.5) -> float | None:
    """Metres the predicted goal centre moves per metre driven, over consecutive
    groundings that both answered with a region; None if the ego drove < min_driven_m."""
    moved = driven = 0.0
    centres = [region_centre(g) for g in ground]
    for i in range(len(frames) - 1):
        a, b = centres[i], centres[i + 1]
        if a is None or b is None:
            continue
        moved += float(np.hypot(*(b - a)))
        driven += _path_length(trajectory, frames[i]["step"], frames[i + 1]["step"])
    return None if driven < min_driven_m else moved / driven


# -- existence over time -----------------------------------------------------------------------

def existence_flips(frames: list[dict]) -> tuple[int, int]:
    """(flips, pairs): consecutive groundings with the same frame GT, and how many change the answer."""
    flips = pairs = 0
    for a, b in zip(frames, frames[1:]):
        if gt_present(a) != gt_present(b):
            continue
        pairs += 1
        flips += int(bool(a.get("pred_exists")) != bool(b.get("pred_exists")))
    return flips, pairs


def longest_wrong_run(frames: list[dict]) -> int:
    best = run = 0
    for f in frames:
        run = 0 if is_correct(f) else run + 1
        best = max(best, run)
    return best


def first_present_step(frames: list[dict]) -> int | None:
    return next((f["step"] for f in frames if gt_present(f)), None)


def time_to_correct(frames: list[dict], dt: float) -> float | None:
    """Seconds from the first frame with the target present to the first correct present answer."""
    s0 = first_present_step(frames)
    if s0 is None:
        return None
    s1 = next((f["step"] for f in frames if f["step"] >= s0 and gt_present(f) and is_correct(f)), None)
    return None if s1 is None else (s1 - s0) * dt


def commit_latency(frames: list[dict], commit_step: int | None, dt: float) -> tuple[int | None, float | None]:
    """(groundings after the first target frame up to and including the commit step, seconds);
    None if the target was never seen or the controller never committed after seeing it."""
    s0 = first_present_step(frames)
    if s0 is None or commit_step is None or commit_step < s0:
        return None, None
    n = sum(1 for f in frames if s0 < f["step"] <= commit_step)
    return n, (commit_step - s0) * dt


# -- the goal ----------------------------------------------------------------------------------

def retargets(goal_trace: list, radius: float = RETARGET_M) -> int:
    """How often the controller's goal jumps more than `radius` metres between updates."""
    xy = np.asarray([g[1:3] for g in goal_trace], dtype=float).reshape(-1, 2)
    if len(xy) < 2:
        return 0
    return int((np.hypot(*np.diff(xy, axis=0).T) > radius).sum())


def point_polygon_distance(p: np.ndarray, poly: np.ndarray) -> float:
    """0 inside the polygon, else the distance to its boundary."""
    x, y = p
    xs, ys = poly[:, 0], poly[:, 1]
    xe, ye = np.roll(xs, -1), np.roll(ys, -1)
    crosses = ((ys > y) != (ye > y)) & (x < (xe - xs) * (y - ys) / np.where(ye == ys, 1e-12, ye - ys) + xs)
    if int(crosses.sum()) % 2 == 1:
        return 0.0
    d = np.column_stack([xe - xs, ye - ys])
    rel = np.column_stack([x - xs, y - ys])
    t = np.clip((rel * d).sum(1) / np.maximum((d * d).sum(1), 1e-12), 0.0, 1.0)
    return float(np.hypot(*(rel - d * t[:, None]).T).min())


def goal_error_by_distance(goal_trace: list, trajectory: list, regions: list) -> dict:
    """Per bin of ego distance to the nearest true region's centre: the mean
    metres from the controller's goal to the nearest true region (0 inside)."""
    polys = [np.asarray(r, dtype=float) for r in regions]
    if not polys or not goal_trace:
        return {}
    centres = [p.mean(0) for p in polys]
    acc: dict[str, list[float]] = {}
    for step, gx, gy in goal_trace:
        if step >= len(trajectory):
            continue
        ego = np.asarray(trajectory[step][:2], dtype=float)
        dist = min(float(np.hypot(*(c - ego))) for c in centres)
        err = min(point_polygon_distance(np.array([gx, gy], dtype=float), p) for p in polys)
        name = next(n for n, lo, hi in GOAL_ERROR_BINS if lo <= dist < hi)
        acc.setdefault(name, []).append(err)
    return {n: round(float(np.mean(acc[n])), 3) for n, _, _ in GOAL_ERROR_BINS if n in acc}


# -- no-target episodes ------------------------------------------------------------------------

def time_to_false_positive(frames: list[dict], dt: float) -> float | None:
    """Seconds from the episode start to the first present answer on a frame without the target."""
    s = next((f["step"] for f in frames if not gt_present(f) and f.get("pred_exists")), None)
    return None if s is None else s * dt


def confident_fp_share(frames: list[dict], p: float = CONFIDENT_P) -> float | None:
    absent = [f for f in frames if not gt_present(f)]
    if not absent:
        return None
    return sum(1 for f in absent if float(f.get("exist_prob") or 0.0) >= p) / len(absent)


# -- one episode -------------------------------------------------------------------------------

def episode_temporal(frames: list[dict], trajectory: list, goal_trace: list, regions: list,
                     camera: CameraSpec, commit_step: int | None, dt: float,
                     no_target: bool) -> TemporalMetrics:
    """Every temporal metric of one episode."""
    ground = ground_regions(frames, trajectory, camera)
    flips, pairs = existence_flips(frames)
    n_commit, s_commit = commit_latency(frames, commit_step, dt)
    r3 = lambda v: None if v is None else round(float(v), 4)  # noqa: E731
    return TemporalMetrics(
        stability=r3(world_stability(ground)),
        drift_m_per_m=r3(centre_drift(frames, ground, trajectory)),
        exist_flips=flips, flip_rate=None if pairs == 0 else r3(flips / pairs),
        longest_wrong_run=longest_wrong_run(frames),
        time_to_correct_s=None if no_target else r3(time_to_correct(frames, dt)),
        commit_latency_groundings=None if no_target else n_commit,
        commit_latency_s=None if no_target else r3(s_commit),
        retargets=retargets(goal_trace),
        goal_error_by_distance={} if no_target else goal_error_by_distance(goal_trace, trajectory, regions),
        time_to_false_positive_s=r3(time_to_false_positive(frames, dt)) if no_target else None,
        confident_fp_share=r3(confident_fp_share(frames)) if no_target else None,
    )


def summarize_temporal(rows: list[dict]) -> dict:
    """Means over episodes of each temporal metric (rows with a `temporal` record)."""
    kept = [r for r in rows if isinstance(r.get("temporal"), dict)]
    recs = [r["temporal"] for r in kept]
    target = [r["temporal"] for r in kept if r.get("type") != "no-target"]
    none = [r["temporal"] for r in kept if r.get("type") == "no-target"]

    def mean(ts, key):
        v = [t[key] for t in ts if t.get(key) is not None]
        return None if not v else round(float(np.mean(v)), 4)

    out = {"n": len(recs)}
    for key in ("stability", "drift_m_per_m", "exist_flips", "flip_rate", "longest_wrong_run", "retargets"):
        out[key] = mean(recs, key)
    for key in ("time_to_correct_s", "commit_latency_groundings", "commit_latency_s"):
        out[key] = mean(target, key)
    out["committed_share"] = (None if not target else
                              round(sum(1 for t in target if t.get("commit_latency_s") is not None) / len(target), 4))
    out["goal_error_by_distance"] = {}
    for name, _, _ in GOAL_ERROR_BINS:
        v = [t["goal_error_by_distance"][name] for t in target if name in (t.get("goal_error_by_distance") or {})]
        if v:
            out["goal_error_by_distance"][name] = round(float(np.mean(v)), 3)
    out["time_to_false_positive_s"] = mean(none, "time_to_false_positive_s")
    out["false_positive_episode_share"] = (None if not none else round(
        sum(1 for t in none if t.get("time_to_false_positive_s") is not None) / len(none), 4))
    out["confident_fp_share"] = mean(none, "confident_fp_share")
    return out
