"""The sample generator's landmark layout: an occupancy grid of footprints,
cheap view predictions before rendering (visible share of a box, of a region;
distance), and landmark edits (clones, one-off distractors)."""
from __future__ import annotations

import math

import numpy as np

from envs import fastrng, raster
from envs.camera import NEAR_M, Camera
from envs.families import curbside, get_family, parking
from envs.families.common import REGION_CLEARANCE_M
from envs.instructions import (PEOPLE, Descriptor, LandmarkFacts, attribute_differences, landmark_facts, landmark_place,
                               matching_landmarks)
from envs.layout import (CURB_CATEGORIES, CURB_WEIGHTS, PARK_CATEGORIES, PARK_WEIGHTS, curbside_landmark,
                         parking_landmark)
from envs.scene import LayoutError, polygons_overlap
from envs.spec import LandmarkSpec
from envs.vocab import COLORS, RELATIONS

# prediction thresholds before rendering (the render decides; these only avoid waste)
PRED_BOX_FRACTION = 0.6
PRED_REGION_FRACTION = 0.002
MAX_TARGET_DISTANCE_M = 42.0


# ---------------------------------------------------------------------------
# geometry predictions (cheap, before rendering)
# ---------------------------------------------------------------------------

def _aabb(poly: np.ndarray) -> tuple[float, float, float, float]:
    lo, hi = poly.min(axis=0).tolist(), poly.max(axis=0).tolist()
    return lo[0], hi[0], lo[1], hi[1]


def _aligned_heading(heading: float) -> bool:
    """A footprint (oriented_rect) is axis-aligned when heading is a multiple of pi/2."""
    return abs(math.sin(2.0 * heading)) < 1e-9


def _footprint_entry(p) -> tuple[np.ndarray, tuple, bool]:
    fp = p.footprint()
    return fp, _aabb(fp), _aligned_heading(p.heading)


def _overlap(a: np.ndarray, abox, b: np.ndarray, bbox, margin: float, aligned: bool = False) -> bool:
    """`polygons_overlap(a, b, margin)`, decided from the bounding boxes when
    that is exact (axis-aligned rectangles away from the tie band)."""
    gap = max(bbox[0] - abox[1], abox[0] - bbox[1], bbox[2] - abox[3], abox[2] - bbox[3])
    if gap >= margin + 1e-9:
        return False
    if aligned and gap < margin - 1e-9:
        return True
    return polygons_overlap(a, b, margin=margin)


class _Occupancy:
    """Footprints of a landmark list, for fast `envs.layout.fits` decisions."""

    def __init__(self, family: str):
        self.family = family
        self.mod = get_family(family)
        self.fps: list[tuple[np.ndarray, tuple, bool]] = []
        self.spots: set = set()

    def place(self, spec: LandmarkSpec, index: int = 0):
        try:
            return self.mod.place_landmark(index, spec, "")
        except ValueError:
            return None

    def footprint(self, spec: LandmarkSpec):
        p = self.place(spec)
        return None if p is None else _footprint_entry(p)

    def fits(self, spec: LandmarkSpec, margin: float = 0.8, fp=None) -> bool:
        """Exactly `envs.layout.fits(family, spec, existing, margin)`."""
        if self.family == "parking" and spec.spot in self.spots:
            return False
        fp = fp or self.footprint(spec)
        if fp is None:
            return False
        a, abox, al = fp
        return not any(_overlap(a, abox, b, bbox, margin, al and bl) for b, bbox, bl in self.fps)

    def add(self, spec: LandmarkSpec, fp=None) -> None:
        self.fps.append(fp or self.footprint(spec))
        if spec.spot is not None:
            self.spots.add(spec.spot)

    def pop(self, spec: LandmarkSpec) -> None:
        self.fps.pop()
        self.spots.discard(spec.spot)


def fast_random_layout(family: str, rng: np.random.Generator, n: int | None = None,
                       s_range=(10.0, 85.0)) -> list[LandmarkSpec]:
    """`envs.layout.random_layout` with the same draws and decisions (tests
    compare), several times faster: footprints are computed once."""
    if n is None:
        n = int(rng.integers(4, 10)) if family == "curbside" else int(rng.integers(6, 17))
    return [spec for spec, _, _ in _layout_placed(family, rng, n, s_range)]


def _layout_placed(family: str, rng: np.random.Generator, n: int | None = None, s_range=(10.0, 85.0)):
    """fast_random_layout's (spec, PlacedLandmark, footprint entry) triples."""
    if n is None:
        n = int(rng.integers(4, 10)) if family == "curbside" else int(rng.integers(6, 17))
    out = []
    occ = _Occupancy(family)
    tries = 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        lid = f"l{len(out)}"
        cand = (curbside_landmark(rng, lid, s_range) if family == "curbside" else parking_landmark(rng, lid))
        p = occ.place(cand, len(out))
        if p is None:
            continue
        fp = _footprint_entry(p)
        if occ.fits(cand, fp=fp):
            out.append((cand, p, fp))
            occ.add(cand, fp)
    return out


def _clip_to_image(poly: np.ndarray, W: int, H: int) -> np.ndarray:
    """Sutherland-Hodgman clip of a pixel polygon to [0, W] x [0, H]."""
    pts = [tuple(p) for p in poly]
    for axis, limit, keep_below in ((0, 0.0, False), (0, float(W), True), (1, 0.0, False), (1, float(H), True)):
        if not pts:
            break
        out = []
        n = len(pts)
        for i in range(n):
            a, b = pts[i], pts[(i + 1) % n]
            ina = a[axis] <= limit if keep_below else a[axis] >= limit
            inb = b[axis] <= limit if keep_below else b[axis] >= limit
            if ina:
                out.append(a)
            if ina != inb:
                t = (limit - a[axis]) / (b[axis] - a[axis])
                out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
        pts = out
    return np.array(pts, dtype=np.float64).reshape(-1, 2)


def _signed_area2(poly: np.ndarray) -> float:
    """Twice the shoelace area; > 0 for clockwise on screen (y down)."""
    x, y = poly[:, 0], poly[:, 1]
    return float(np.dot(x[:-1], y[1:]) - np.dot(y[:-1], x[1:]) + x[-1] * y[0] - y[-1] * x[0])


def _area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    return 0.5 * abs(_signed_area2(poly))


class _View:
    """Camera at the ego start: projections for quick presence predictions."""

    def __init__(self, camera: Camera, ego):
        self.camera = camera
        self.pose = camera.pose(*ego)
        self.R = np.ascontiguousarray(self.pose.R)
        self.C = np.ascontiguousarray(self.pose.C)
        self.W, self.H = camera.width, camera.height
        self._frame = np.array([[0, 0], [self.W, 0], [self.W, self.H], [0, self.H]], np.float32)

    def box_fraction(self, p, fp: np.ndarray | None = None) -> float:
        """Share of the landmark's projected 3D box inside the image (the
        renderer's presence rule uses the same quantity)."""
        fp = p.footprint() if fp is None else fp
        pts = np.empty((8, 3))
        pts[:4, :2] = fp
        pts[4:, :2] = fp
        pts[:4, 2] = 0.0
        pts[4:, 2] = -p.height
        cam = (pts - self.C) @ self.R.T
        z = cam[:, 2]
        if (z <= NEAR_M).any():
            return 0.0
        K = self.camera.K
        u = K.fx * cam[:, 0] / z + K.cx
        v = K.fy * cam[:, 1] / z + K.cy
        x0, x1, y0, y1 = u.min(), u.max(), v.min(), v.max()
        area = (x1 - x0) * (y1 - y0)
        if area <= 0:
            return 0.0
        ix = max(0.0, min(x1, self.W) - max(x0, 0.0))
        iy = max(0.0, min(y1, self.H) - max(y0, 0.0))
        return float(ix * iy / area)

    def region_fraction(self, poly: np.ndarray) -> float:
        """Share of the image covered by the region's (amodal) projection."""
        import cv2

        K = self.camera.K
        world = np.zeros((len(poly), 3))
        world[:, :2] = poly
        uv = raster.clip_project(world, self.R, self.C, K.fx, K.fy, K.cx, K.cy, NEAR_M)
        if len(uv) < 3:
            return 0.0
        area, _ = cv2.intersectConvexConvex(uv.astype(np.float32), self._frame)
        return float(area) / (self.W * self.H)

    def distance(self, p) -> float:
        return float(math.hypot(p.x - self.C[0], p.y - self.C[1]))


class _Layout:
    """A candidate landmark list with placed footprints and lazy region checks."""

    def __init__(self, family: str, specs, view: _View):
        """`specs`: LandmarkSpecs, or (spec, PlacedLandmark, footprint entry) triples."""
        self.family = family
        self.mod = get_family(family)
        self.view = view
        self.specs: list[LandmarkSpec] = []
        self.placed = []
        self.facts: list[LandmarkFacts] = []
        self.occ = _Occupancy(family)
        self._vis: dict[str, bool] = {}
        self._rel: dict[tuple[str, str], np.ndarray | None] = {}
        self._frac: dict[tuple[str, str], float] = {}
        for s in specs:
            if isinstance(s, tuple):
                self.add(*s)
            else:
                self.add(s)

    def add(self, spec: LandmarkSpec, placed=None, fp=None) -> None:
        p = placed if placed is not None else self.mod.place_landmark(len(self.specs), spec, "")
        self.specs.append(spec)
        self.placed.append(p)
        self.facts.append(LandmarkFacts(p.id, p.category, p.color, p.side, landmark_place(p.category, p.place),
                                        float(p.x)))
        self.occ.add(spec, fp or _footprint_entry(p))
        self._rel.clear()

    def pop(self) -> None:
        """Remove the last added landmark (its id will be reused)."""
        spec = self.specs.pop()
        self.placed.pop()
        self.facts.pop()
        self.occ.pop(spec)
        self._rel.clear()
        self._vis.pop(spec.id, None)
        for key in [k for k in self._frac if k[0] == spec.id]:
            del self._frac[key]

    def remove_category(self, category: str) -> None:
        """Drop every landmark of a category (the others keep their ids)."""
        keep = [s for s in self.specs if s.category != category]
        self.specs, self.placed, self.facts = [], [], []
        self.occ = _Occupancy(self.family)
        self._vis.clear()
        self._rel.clear()
        self._frac.clear()
        for spec in keep:
            self.add(spec)

    def index(self, lid: str) -> int:
        for i, s in enumerate(self.specs):
            if s.id == lid:
                return i
        raise KeyError(lid)

    def visible(self, i: int) -> bool:
        lid = self.specs[i].id
        if lid not in self._vis:
            p = self.placed[i]
            self._vis[lid] = (self.view.distance(p) <= MAX_TARGET_DISTANCE_M and p.x > self.view.C[0]
                              and self.view.box_fraction(p, self.occ.fps[i][0]) >= PRED_BOX_FRACTION)
        return self._vis[lid]

    def region(self, i: int, relation: str) -> np.ndarray | None:
        """The valid, unoccupied region polygon of (relation, landmark i), or None."""
        key = (self.specs[i].id, relation)
        if key not in self._rel:
            poly = None
            try:
                cand = self.mod.region_polygon(self.placed[i], relation, "")
                box = _aabb(cand)   # regions are axis-aligned rectangles (scene.rect)
                if not any(_overlap(cand, box, q, qb, REGION_CLEARANCE_M, ql) for q, qb, ql in self.occ.fps):
                    poly = cand
            except LayoutError:
                poly = None
            self._rel[key] = poly
        return self._rel[key]

    def good(self, i: int, relation: str) -> bool:
        """Region valid and predicted present in the frame."""
        poly = self.region(i, relation)
        if poly is None:
            return False
        key = (self.specs[i].id, relation)
        if key not in self._frac:   # the polygon of a (landmark, relation) never changes
            self._frac[key] = self.view.region_fraction(poly)
        return self._frac[key] >= PRED_REGION_FRACTION

    def good_relations(self, i: int) -> list[str]:
        return [rel for rel in RELATIONS if self.good(i, rel)]

    def matches(self, d: Descriptor) -> list[int]:
        ids = set(matching_landmarks(d, self.facts))
        return [i for i, f in enumerate(self.facts) if f.id in ids]

    def next_id(self) -> str:
        used = {s.id for s in self.specs}
        k = len(self.specs)
        while f"l{k}" in used:
            k += 1
        return f"l{k}"



# ---------------------------------------------------------------------------
# landmark edits: clones and one-off distractors
# ---------------------------------------------------------------------------

def _family_categories(family: str) -> tuple[str, ...]:
    return CURB_CATEGORIES if family == "curbside" else PARK_CATEGORIES


def _family_category_weights(family: str) -> tuple[tuple[str, ...], np.ndarray]:
    return (CURB_CATEGORIES, CURB_WEIGHTS) if family == "curbside" else (PARK_CATEGORIES, PARK_WEIGHTS)


def _places_for(family: str, category: str) -> tuple[str, ...]:
    """Descriptor places a category can have in a family."""
    if family == "parking":
        return (landmark_place(category, "bay"),)
    return tuple(dict.fromkeys(landmark_place(category, p) for p in curbside.PLACES_FOR[category]))


def _raw_place(family: str, category: str, dplace: str) -> str | None:
    """Layout place (LandmarkSpec.place) giving descriptor place `dplace`."""
    if family == "parking":
        return None
    for p in curbside.PLACES_FOR[category]:
        if landmark_place(category, p) == dplace:
            return None if (p == "lane" and category not in PEOPLE) else p
    raise ValueError(f"{category} cannot be {dplace}")


def _new_landmark(lay: _Layout, rng: np.random.Generator, category: str, color: str, side: str, dplace: str,
                  protect: list[np.ndarray], near: float | None = None):
    """A landmark with these attributes at a random in-view position that fits
    the layout and leaves the `protect`ed regions free, as (spec, placed,
    footprint entry) ready for `_Layout.add`; None if none found."""
    view = lay.view
    for _ in range(12):
        lid = lay.next_id()
        if lay.family == "curbside":
            ex = view.C[0]
            if near is not None and float(rng.random()) < 0.7:
                s = near + fastrng.uniform(rng, -14.0, 14.0)
            else:
                s = ex + fastrng.uniform(rng, 9.0, 34.0)
            s = float(round(min(max(s, ex + 7.0), ex + 38.0), 1))
            spec = LandmarkSpec(id=lid, category=category, color=color, side=side, s_m=s,
                                place=_raw_place("curbside", category, dplace))
        else:
            row = 1 if side == "right" else 0
            ex = view.C[0]
            lo = max(0, parking.bay_index_at(ex + 6.0))
            hi = min(parking.N_SPOTS - 1, parking.bay_index_at(ex + 34.0))
            if hi < lo:
                return None
            spec = LandmarkSpec(id=lid, category=category, color=color, spot=(row, int(rng.integers(lo, hi + 1))))
        p = lay.occ.place(spec, len(lay.specs))
        if p is None:
            continue
        entry = _footprint_entry(p)
        if not lay.occ.fits(spec, fp=entry):
            continue
        fp, fb, fal = entry
        if any(_overlap(r, _aabb(r), fp, fb, REGION_CLEARANCE_M, fal) for r in protect):
            continue
        if view.box_fraction(p, fp) < PRED_BOX_FRACTION:
            continue
        return spec, p, entry
    return None


def _one_off(lay: _Layout, rng: np.random.Generator, d: Descriptor, base: LandmarkFacts,
             protect: list[np.ndarray], attrs: tuple[str, ...] | None = None) -> tuple[tuple, str] | None:
    """A landmark that differs from descriptor `d` in exactly one of its
    specified attributes (one of `attrs` if given; the others copied from `base`)."""
    attrs = [a for a in d.without_ordinal().specified() if attrs is None or a in attrs]
    rng.shuffle(attrs)
    for attr in attrs:
        cat, color, side, dplace = d.category, d.color or base.color, d.side or base.side, d.place or base.place
        if attr == "color":
            color = fastrng.pick(rng, [c for c in COLORS if c != d.color])
        elif attr == "side":
            side = "left" if d.side == "right" else "right"
        elif attr == "category":
            options = [c for c in _family_categories(lay.family)
                       if c != d.category and (d.place is None or d.place in _places_for(lay.family, c))]
            if not options:
                continue
            cat = fastrng.pick(rng, options)
            if d.place is None:
                dplace = fastrng.pick(rng, _places_for(lay.family, cat))
        elif attr == "place":
            options = [p for p in _places_for(lay.family, cat) if p != d.place]
            if not options:
                continue
            dplace = fastrng.pick(rng, options)
        if dplace not in _places_for(lay.family, cat):
            continue
        new = _new_landmark(lay, rng, cat, color, side, dplace, protect, near=base.x)
        if new is None:
            continue
        if attribute_differences(d, landmark_facts(new[1])) == [attr]:
            return new, attr
    return None
