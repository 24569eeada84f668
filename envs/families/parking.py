"""`parking`: a lot with two rows of perpendicular bays along an aisle (+x),
built on highway-env's parking env (see envs/highway.py).

Row 0 lies left of the aisle (y < 0), row 1 right (y > 0); bay `index` 0 is the
nearest to the ego's start. Landmarks are parked cars (or other objects) in
bays, given as `spot: [row, index]`.
"""
from __future__ import annotations

import math

import numpy as np

from envs.families.common import check_landmarks, resolve_targets
from envs.families.family import Family
from envs.config import at
from envs.scene import GroundPatch, LayoutError, PlacedLandmark, Prop, Scene, rect
from envs.spec import LandmarkSpec, ScenarioSpec
from envs.vocab import CATEGORY_SIZE, REGION_LENGTH_M, VEHICLE_CATEGORIES

NAME = "parking"
N_SPOTS = 24
SPOT_W = 3.0
SPOT_D = 5.6
AISLE_HALF = 4.0
X0 = 10.0                      # x of the near edge of bay 0
X_MIN, X_MAX = -40.0, X0 + N_SPOTS * SPOT_W + 25.0
LOT_Y = AISLE_HALF + SPOT_D + 1.2
LINE_W = 0.12

ASPHALT = (78, 79, 82)
LINE = (225, 225, 220)
VERGE = (104, 116, 86)
WALL = (150, 150, 146)
ALLOWED_CATEGORIES = ("car", "van", "pedestrian", "cyclist", "cone")  # trucks and buses do not fit a bay


def bay_center_x(index: int) -> float:
    """x of the centre of bay `index` (either row)."""
    return X0 + (index + 0.5) * SPOT_W


def bay_index_at(x: float) -> int:
    """The index of the bay (or where one would be) spanning x; may be off the lot."""
    return int((x - X0) // SPOT_W)


def bay_rect(row: int, index: int) -> np.ndarray:
    x0 = X0 + index * SPOT_W
    sign = 1.0 if row == 1 else -1.0
    y0, y1 = sorted((sign * AISLE_HALF, sign * (AISLE_HALF + SPOT_D)))
    return rect(x0 + LINE_W, x0 + SPOT_W - LINE_W, y0, y1)


def place_landmark(index: int, lm: LandmarkSpec, path: str) -> PlacedLandmark:
    lpath = at(path, f"landmarks[{index}]")
    if lm.spot is None:
        raise LayoutError(at(lpath, "spot"), "missing; parking landmarks use spot: [row, index]")
    if lm.side is not None or lm.s_m is not None:
        raise LayoutError(lpath, "parking landmarks use spot: [row, index], not side/s_m")
    row, idx = lm.spot
    if row not in (0, 1):
        raise LayoutError(at(lpath, "spot[0]"), f"row {row!r} does not exist; allowed: 0 (left), 1 (right)")
    if not (0 <= idx < N_SPOTS):
        raise LayoutError(at(lpath, "spot[1]"), f"index {idx!r} is off the lot; allowed: 0 to {N_SPOTS - 1}")
    if lm.category not in ALLOWED_CATEGORIES:
        raise LayoutError(at(lpath, "category"),
                          f"a {lm.category} does not fit a bay; allowed: {', '.join(ALLOWED_CATEGORIES)}")
    sign = 1.0 if row == 1 else -1.0
    L, W, H = CATEGORY_SIZE[lm.category]
    cx = bay_center_x(idx)
    nose_in = (lm.heading or "with") == "with"
    if lm.category in VEHICLE_CATEGORIES:
        depth = min(L, SPOT_D - 0.3)
        cy = sign * (AISLE_HALF + SPOT_D - 0.15 - depth / 2)
        heading = sign * math.pi / 2 if nose_in else -sign * math.pi / 2
        L = depth
    else:
        cy = sign * (AISLE_HALF + SPOT_D / 2)
        heading = -sign * math.pi / 2
    return PlacedLandmark(index, lm, cx, cy, heading, L, W, H, "right" if row == 1 else "left", "bay")


def _spot_of(lm: PlacedLandmark) -> tuple[int, int]:
    return int(lm.spec.spot[0]), int(lm.spec.spot[1])


def region_polygon(lm: PlacedLandmark, relation: str, path: str) -> np.ndarray:
    row, idx = _spot_of(lm)
    if relation == "next_to":
        cx = bay_center_x(idx)
        sign = 1.0 if row == 1 else -1.0
        y0, y1 = sorted((sign * (AISLE_HALF - 3.5), sign * AISLE_HALF))
        return rect(cx - REGION_LENGTH_M / 2, cx + REGION_LENGTH_M / 2, y0, y1)
    step = {"behind": -1, "in_front_of": 1}.get(relation)
    if step is None:
        # as seen from the aisle: the image-left neighbour of a right-row bay is the farther one
        left_step = 1 if row == 1 else -1
        step = left_step if relation == "left_of" else -left_step
    j = idx + step
    if not (0 <= j < N_SPOTS):
        raise LayoutError(path, f"{relation} the bay [{row}, {idx}] would be off the lot; "
                                f"bays run 0 to {N_SPOTS - 1}")
    return bay_rect(row, j)


def _ground() -> list[GroundPatch]:
    patches = [GroundPatch(rect(x, x + 10.0, -AISLE_HALF, AISLE_HALF), ASPHALT, True, "aisle")
               for x in np.arange(X_MIN, X_MAX, 10.0)]
    for row in (0, 1):
        sign = 1.0 if row == 1 else -1.0
        y0, y1 = sorted((sign * AISLE_HALF, sign * (AISLE_HALF + SPOT_D)))
        yo0, yo1 = sorted((sign * (AISLE_HALF + SPOT_D), sign * LOT_Y))
        for x in np.arange(X_MIN, X_MAX, 10.0):
            inside = X0 <= x and x + 10 <= X0 + N_SPOTS * SPOT_W
            patches.append(GroundPatch(rect(x, x + 10.0, yo0, yo1), ASPHALT, False, "verge"))
            if not inside:
                patches.append(GroundPatch(rect(x, x + 10.0, y0, y1), ASPHALT, False, "verge"))
        for i in range(N_SPOTS):
            b = bay_rect(row, i)
            patches.append(GroundPatch(rect(b[0, 0], b[1, 0], y0, y1), ASPHALT, True, "bay"))
        for i in range(N_SPOTS + 1):
            x = X0 + i * SPOT_W
            patches.append(GroundPatch(rect(x - LINE_W, x + LINE_W, y0, y1), LINE, True, "marking"))
    # fill the x-gaps left next to bays before and after the rows
    return patches


def _props() -> list[Prop]:
    length = X_MAX - X_MIN
    xc = 0.5 * (X_MIN + X_MAX)
    return [Prop(xc, -LOT_Y - 0.3, 0.0, length, 0.6, 1.2, WALL), Prop(xc, LOT_Y + 0.3, 0.0, length, 0.6, 1.2, WALL)]


def build_scene(spec: ScenarioSpec, path: str = "") -> Scene:
    placed = [place_landmark(i, lm, path) for i, lm in enumerate(spec.landmarks)]
    for i, a in enumerate(placed):
        for b in placed[i + 1:]:
            if _spot_of(a) == _spot_of(b):
                raise LayoutError(at(path, f"landmarks[{b.index}].spot"),
                                  f"bay {list(_spot_of(b))} is already taken by landmark {a.id!r}")
    check_landmarks(spec, placed, path)
    regions = resolve_targets(spec, placed, path, region_polygon)
    start = (float(spec.ego.s_m), 0.0, 0.0)
    return Scene(spec, NAME, _ground(), _props(), placed, regions, start, 0.0,
                 (X_MIN, X_MAX, -LOT_Y, LOT_Y))


def landmark_x(lm: LandmarkSpec) -> float:
    """Where a landmark stands along the aisle: the centre of its bay."""
    return bay_center_x(int(lm.spot[1])) if lm.spot else 0.0


FAMILY = Family(name=NAME, env_id="sim_eval/Parking-v0", world="envs.highway:ParkingWorld", has_bays=True,
                build_scene=build_scene, place_landmark=place_landmark, region_polygon=region_polygon,
                ground=_ground, landmark_x=landmark_x)
