"""The static description of one simulated scene: ground patches, landmarks,
static props and target regions, all in world coordinates. Scene families
(envs/families) build it from a ScenarioSpec; the renderer draws it and the
highway-env world is populated from it."""
from __future__ import annotations

from dataclasses import dataclass, field

import math

import numpy as np

from envs.config import ConfigError
from envs.spec import LandmarkSpec, ScenarioSpec


class LayoutError(ConfigError):
    """A scenario that cannot be laid out: off-road, overlapping, occupied..."""


def rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Axis-aligned ground rectangle, corners clockwise on the top-down screen
    (y down) starting at the top-left."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def oriented_rect(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """Corners of a length x width rectangle centred at (x, y), rotated by heading."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = length / 2, width / 2
    return np.array([[x + c * -hl - s * -hw, y + s * -hl + c * -hw], [x + c * hl - s * -hw, y + s * hl + c * -hw],
                     [x + c * hl - s * hw, y + s * hl + c * hw], [x + c * -hl - s * hw, y + s * -hl + c * hw]])


def polygons_overlap(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> bool:
    """Separating-axis test for two convex polygons (optionally inflated by margin)."""
    for poly in (a, b):
        n = len(poly)
        for i in range(n):
            e = poly[(i + 1) % n] - poly[i]
            axis = np.array([-e[1], e[0]])
            norm = np.linalg.norm(axis)
            if norm < 1e-12:
                continue
            axis /= norm
            pa, pb = a @ axis, b @ axis
            if pa.max() + margin <= pb.min() or pb.max() + margin <= pa.min():
                return False
    return True


@dataclass(frozen=True)
class GroundPatch:
    polygon: np.ndarray          # (N, 2) convex, world xy
    color: tuple[int, int, int]
    road: bool                   # drivable surface
    kind: str                    # lane | parking | sidewalk | curb | marking | aisle | bay


@dataclass(frozen=True)
class Prop:
    """A static non-landmark box: building, wall."""

    x: float
    y: float
    heading: float
    length: float
    width: float
    height: float
    color: tuple[int, int, int]


@dataclass(frozen=True)
class PlacedLandmark:
    index: int
    spec: LandmarkSpec
    x: float
    y: float
    heading: float
    length: float
    width: float
    height: float
    side: str          # left | right (of the ego's road)
    place: str         # lane | curb | sidewalk | bay

    @property
    def id(self) -> str:
        return self.spec.id

    @property
    def category(self) -> str:
        return self.spec.category

    @property
    def color(self) -> str | None:
        return self.spec.color

    @property
    def instance_id(self) -> int:
        return self.index + 1

    def footprint(self) -> np.ndarray:
        return oriented_rect(self.x, self.y, self.heading, self.length, self.width)

    def box3d(self) -> dict:
        return {"center": [self.x, self.y, self.height / 2], "heading": self.heading,
                "size": [self.length, self.width, self.height]}


@dataclass(frozen=True)
class TargetRegion:
    index: int
    relation: str
    landmark_id: str
    polygon: np.ndarray  # (4, 2) world xy, on the ground

    @property
    def center(self) -> np.ndarray:
        return self.polygon.mean(0)

    def contains(self, xy) -> bool:
        poly = self.polygon
        x, y = float(xy[0]), float(xy[1])
        inside = False
        n = len(poly)
        for i in range(n):
            x0, y0 = poly[i]
            x1, y1 = poly[(i + 1) % n]
            if (y0 > y) != (y1 > y):
                if x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                    inside = not inside
        return inside


@dataclass
class Scene:
    spec: ScenarioSpec
    family: str
    ground: list[GroundPatch]
    props: list[Prop]
    landmarks: list[PlacedLandmark]
    regions: list[TargetRegion]
    ego_start: tuple[float, float, float]   # x, y, heading
    road_heading: float = 0.0
    extent: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # xmin, xmax, ymin, ymax
    _geometry: object = field(default=None, repr=False, compare=False)
    _road: object = field(default=None, repr=False, compare=False)

    def landmark(self, landmark_id: str) -> PlacedLandmark:
        for lm in self.landmarks:
            if lm.id == landmark_id:
                return lm
        raise KeyError(landmark_id)

    def is_road(self, xy) -> bool:
        """Whether a ground point lies on a drivable patch (as the road mask has it:
        painted lines on the road, e.g. between parking bays, are drivable too)."""
        if self._road is None:
            from envs.scene_road import RoadPatches   # numba: loaded only by who asks
            self._road = RoadPatches([g.polygon for g in self.ground if g.road])
        return self._road.contains(xy)


def _inside_convex(poly: np.ndarray, p: np.ndarray) -> bool:
    sign = 0.0
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        cr = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
        if abs(cr) < 1e-12:
            continue
        if sign == 0.0:
            sign = cr
        elif sign * cr < 0:
            return False
    return True
