"""`curbside`: a straight two-way urban street along +x.

Cross-section, y to the driver's right (metres):
  sidewalk | curb | parking lane | oncoming lane | ego lane | parking lane | curb | sidewalk
  [-9.55,-6.55] [-6.55,-6.3] [-6.3,-3.5] [-3.5,0] [0,3.5] [3.5,6.3] [6.3,6.55] [6.55,9.55]
with buildings beyond. Landmarks park in the parking lanes (vehicles, cones),
stand on the sidewalk or the curb (people, cyclists).
"""
from __future__ import annotations

import math

import numpy as np

from envs import fastrng
from envs.families.common import check_landmarks, resolve_targets
from envs.families.family import Family
from envs.config import at
from envs.scene import GroundPatch, LayoutError, PlacedLandmark, Prop, Scene, rect
from envs.spec import LandmarkSpec, ScenarioSpec
from envs.vocab import CATEGORY_SIZE, DEFAULT_PLACE, REGION_GAP_M, REGION_LENGTH_M, VEHICLE_CATEGORIES

NAME = "curbside"
LANE_W = 3.5
PARK_W = 2.8
CURB_W = 0.25
WALK_W = 3.0
X_MIN, X_MAX = -60.0, 320.0
S_MIN, S_MAX = -20.0, 300.0     # where landmarks may stand
PIECE_M = 10.0

ASPHALT = (72, 74, 78)
PARKING = (84, 84, 87)
SIDEWALK = (168, 163, 152)
CURB = (205, 203, 196)
MARKING = (232, 232, 228)
BUILDINGS = [(150, 140, 126), (122, 126, 136), (166, 156, 141), (112, 106, 100), (140, 132, 120)]

PARK_IN = LANE_W
PARK_OUT = LANE_W + PARK_W
CURB_OUT = PARK_OUT + CURB_W
WALK_OUT = CURB_OUT + WALK_W

# lateral bands: name -> (inner |y|, outer |y|, drivable)
BANDS = {"lane": (0.0, LANE_W), "parking": (PARK_IN, PARK_OUT)}

PLACES_FOR = {
    "car": ("lane",), "van": ("lane",), "truck": ("lane",), "bus": ("lane",),
    "cone": ("lane", "curb"), "pedestrian": ("sidewalk", "curb", "lane"), "cyclist": ("curb", "sidewalk", "lane"),
}


def _lateral(place: str, category: str) -> float:
    if place == "lane":
        return PARK_IN + PARK_W / 2 if category in VEHICLE_CATEGORIES else PARK_IN + PARK_W / 2 + 0.3
    if place == "curb":
        return PARK_OUT - 0.35 if category != "cone" else PARK_OUT - 0.3
    return CURB_OUT + 1.1  # sidewalk


def place_landmark(index: int, lm: LandmarkSpec, path: str) -> PlacedLandmark:
    lpath = at(path, f"landmarks[{index}]")
    if lm.spot is not None:
        raise LayoutError(at(lpath, "spot"), "curbside landmarks use side and s_m, not spot")
    if lm.side is None:
        raise LayoutError(at(lpath, "side"), "missing; allowed: left, right")
    if lm.s_m is None:
        raise LayoutError(at(lpath, "s_m"), f"missing; allowed: {S_MIN:g} to {S_MAX:g}")
    if not (S_MIN <= lm.s_m <= S_MAX):
        raise LayoutError(at(lpath, "s_m"), f"{lm.s_m!r} is off the road; allowed: {S_MIN:g} to {S_MAX:g}")
    place = lm.place or DEFAULT_PLACE[lm.category]
    if place not in PLACES_FOR[lm.category]:
        raise LayoutError(at(lpath, "place"),
                          f"a {lm.category} cannot stand on the {place}; allowed: {', '.join(PLACES_FOR[lm.category])}")
    sign = 1.0 if lm.side == "right" else -1.0
    L, W, H = CATEGORY_SIZE[lm.category]
    if lm.category in VEHICLE_CATEGORIES or lm.category == "cyclist":
        facing_with = (lm.heading or ("with" if lm.side == "right" else "against")) == "with"
        heading = 0.0 if facing_with else math.pi
    elif lm.category == "pedestrian":
        heading = -sign * math.pi / 2 if lm.heading is None else (0.0 if lm.heading == "with" else math.pi)
    else:
        heading = 0.0
    return PlacedLandmark(index, lm, float(lm.s_m), sign * _lateral(place, lm.category), heading,
                          L, W, H, lm.side, place)


def _x_extent(lm: PlacedLandmark) -> tuple[float, float]:
    fp = lm.footprint()
    return float(fp[:, 0].min()), float(fp[:, 0].max())


def region_polygon(lm: PlacedLandmark, relation: str, path: str) -> np.ndarray:
    """The target region of `relation` to landmark `lm` (docs/scenarios.md)."""
    sign = 1.0 if lm.side == "right" else -1.0
    x0, x1 = _x_extent(lm)
    on_road = abs(lm.y) < PARK_OUT  # stands inside the parking lane
    near_band = ("lane" if on_road else "parking")

    def band(name: str) -> tuple[float, float]:
        a, b = BANDS[name]
        return tuple(sorted((sign * a, sign * b)))

    if relation == "behind":
        y0, y1 = band("parking")
        return rect(x0 - REGION_GAP_M - REGION_LENGTH_M, x0 - REGION_GAP_M, y0, y1)
    if relation == "in_front_of":
        y0, y1 = band("parking")
        return rect(x1 + REGION_GAP_M, x1 + REGION_GAP_M + REGION_LENGTH_M, y0, y1)
    xc = 0.5 * (x0 + x1)
    xs = (xc - REGION_LENGTH_M / 2, xc + REGION_LENGTH_M / 2)
    toward_centre = {"right": "left_of", "left": "right_of"}[lm.side]
    if relation == "next_to" or relation == toward_centre:
        y0, y1 = band(near_band)
        return rect(xs[0], xs[1], y0, y1)
    raise LayoutError(path, f"{relation} the {lm.category} on the {lm.side} would be off the road; "
                            f"allowed for it: behind, in_front_of, next_to, {toward_centre}")


def _ground() -> list[GroundPatch]:
    patches: list[GroundPatch] = []
    strips = [
        (-WALK_OUT, -CURB_OUT, SIDEWALK, False, "sidewalk"), (-CURB_OUT, -PARK_OUT, CURB, False, "curb"),
        (-PARK_OUT, -PARK_IN, PARKING, True, "parking"), (-LANE_W, 0.0, ASPHALT, True, "lane"),
        (0.0, LANE_W, ASPHALT, True, "lane"), (PARK_IN, PARK_OUT, PARKING, True, "parking"),
        (PARK_OUT, CURB_OUT, CURB, False, "curb"), (CURB_OUT, WALK_OUT, SIDEWALK, False, "sidewalk"),
    ]
    xs = np.arange(X_MIN, X_MAX, PIECE_M)
    for y0, y1, color, road, kind in strips:
        for x in xs:
            patches.append(GroundPatch(rect(x, x + PIECE_M, y0, y1), color, road, kind))
    for x in np.arange(X_MIN, X_MAX, 9.0):       # dashed centre line
        patches.append(GroundPatch(rect(x, x + 3.0, -0.08, 0.08), MARKING, True, "marking"))
    for y in (-LANE_W, LANE_W):                    # solid lines between lane and parking lane
        for x in xs:
            patches.append(GroundPatch(rect(x, x + PIECE_M, y - 0.06, y + 0.06), MARKING, True, "marking"))
    return patches


def _buildings(rng: np.random.Generator) -> list[Prop]:
    props = []
    for sign in (-1.0, 1.0):
        x = X_MIN
        while x < X_MAX:
            length = fastrng.uniform(rng, 10, 26)
            depth = fastrng.uniform(rng, 8, 14)
            height = fastrng.uniform(rng, 7, 22)
            setback = fastrng.uniform(rng, 0.5, 2.0)
            y = sign * (WALK_OUT + setback + depth / 2)
            color = BUILDINGS[int(rng.integers(len(BUILDINGS)))]
            props.append(Prop(x + length / 2, y, 0.0, length, depth, height, color))
            x += length + fastrng.uniform(rng, 0.0, 4.0)
    return props


def build_scene(spec: ScenarioSpec, path: str = "") -> Scene:
    placed = [place_landmark(i, lm, path) for i, lm in enumerate(spec.landmarks)]
    check_landmarks(spec, placed, path)
    regions = resolve_targets(spec, placed, path, region_polygon)
    rng = np.random.default_rng([spec.seed, 1])
    start = (float(spec.ego.s_m), LANE_W / 2, 0.0)
    return Scene(spec, NAME, _ground(), _buildings(rng), placed, regions, start, 0.0,
                 (X_MIN, X_MAX, -WALK_OUT, WALK_OUT))


def landmark_x(lm: LandmarkSpec) -> float:
    """Where a landmark stands along the street: its s_m."""
    return float(lm.s_m) if lm.s_m is not None else 0.0


FAMILY = Family(name=NAME, env_id="sim_eval/Curbside-v0", world="envs.highway:CurbsideWorld", has_bays=False,
                build_scene=build_scene, place_landmark=place_landmark, region_polygon=region_polygon,
                ground=_ground, landmark_x=landmark_x)
