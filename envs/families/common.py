"""Helpers shared by scene families: placing landmarks and checking a layout."""
from __future__ import annotations

import numpy as np

from envs.config import at
from envs.scene import LayoutError, PlacedLandmark, Scene, TargetRegion, polygons_overlap
from envs.spec import ScenarioSpec

REGION_CLEARANCE_M = 0.3  # a region this close to a landmark footprint counts as occupied


def check_landmarks(spec: ScenarioSpec, placed: list[PlacedLandmark], path: str) -> None:
    """Unique ids and no overlapping footprints."""
    seen: dict[str, int] = {}
    for i, lm in enumerate(spec.landmarks):
        if lm.id in seen:
            raise LayoutError(at(path, f"landmarks[{i}].id"),
                              f"duplicate landmark id {lm.id!r} (also landmarks[{seen[lm.id]}])")
        seen[lm.id] = i
    for i, a in enumerate(placed):
        for b in placed[i + 1:]:
            if polygons_overlap(a.footprint(), b.footprint(), margin=0.05):
                raise LayoutError(at(path, f"landmarks[{b.index}]"),
                                  f"landmark {b.id!r} overlaps landmark {a.id!r}; move it (s_m/spot) so footprints are apart")


def check_region(region: np.ndarray, scene_landmarks: list[PlacedLandmark], target_path: str,
                 relation: str, landmark_id: str) -> None:
    """A region must keep clear of every landmark; of its own reference landmark
    (which it borders by construction) it only must not overlap."""
    for lm in scene_landmarks:
        margin = 0.0 if lm.id == landmark_id else REGION_CLEARANCE_M
        if polygons_overlap(region, lm.footprint(), margin=margin):
            raise LayoutError(
                target_path,
                f"region {relation} {landmark_id!r} is occupied by landmark {lm.id!r}; "
                "choose another relation or move the landmarks apart")


def resolve_targets(spec: ScenarioSpec, placed: list[PlacedLandmark], path: str, region_fn) -> list[TargetRegion]:
    """Target regions of the spec, each checked for a known landmark, road and occupancy."""
    by_id = {lm.id: lm for lm in placed}
    regions = []
    seen = set()
    for i, t in enumerate(spec.targets):
        tpath = at(path, f"targets[{i}]")
        if t.landmark not in by_id:
            raise LayoutError(at(tpath, "landmark"),
                              f"{t.landmark!r} names no landmark; known: {', '.join(by_id) or '(none)'}")
        key = (t.relation, t.landmark)
        if key in seen:
            raise LayoutError(tpath, f"duplicate target {t.relation} {t.landmark!r}")
        seen.add(key)
        poly = region_fn(by_id[t.landmark], t.relation, tpath)
        check_region(poly, placed, tpath, t.relation, t.landmark)
        regions.append(TargetRegion(i, t.relation, t.landmark, poly))
    return regions


def try_region(scene: Scene, landmark: PlacedLandmark, relation: str, region_fn) -> np.ndarray | None:
    """The region polygon for (relation, landmark), or None if off-road or occupied."""
    try:
        poly = region_fn(landmark, relation, "")
        check_region(poly, scene.landmarks, "", relation, landmark.id)
        return poly
    except LayoutError:
        return None
