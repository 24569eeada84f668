"""The GRiN-Sim sample generator: one rendered frame, one templated
instruction and its exact ground truth per sample.

`generate_sample(family, split, index, seed, camera, mix)` is a pure function
of its arguments: every random choice comes from
`np.random.default_rng([seed, SPLIT_CODES[split], index])`, so splits are
disjoint by construction and any sample can be regenerated alone.

How a sample is made (GRiN-Drive's recipe, in a simulator):

- its type (no-, single-, multi-target) is fixed by its index through a
  low-discrepancy sequence, so the type counts of any prefix of a split match
  the mix to within a couple of samples;
- a random landmark layout (envs.layout) is drawn; for target samples one or
  more landmarks are chosen (clones are added for multi-target samples) and a
  descriptor is built that matches exactly them in the whole scene; a relation
  whose region is valid (on the road, unoccupied) for every one of them is
  chosen; the targets are one TargetSpec per matching landmark;
- no-target samples describe a landmark absent from the scene, as GRiN-Drive
  built them: an absent colour, an absent category, the wrong side (or an
  ordinal past the last match), usually next to a landmark that differs in
  exactly that attribute (a hard negative);
- in a good share of target samples a distractor is inserted: a landmark that
  differs from the descriptor in exactly one attribute;
- the frame is rendered and the sample kept only if the present regions are
  exactly the intended targets (design section 5) and every target landmark
  is clearly visible; otherwise it is drawn again.

So the instruction text plus the landmark table resolve (envs.instructions)
to exactly the sample's targets; tests check it.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Callable, Iterable, Iterator

import numpy as np

from envs import fastrng, raster
from envs.camera import NEAR_M, Camera
from envs.families import curbside, family_module, parking
from envs.families.common import REGION_CLEARANCE_M
from envs.instructions import (PEOPLE, Descriptor, LandmarkFacts, attribute_differences, compose_instruction,
                               landmark_facts, landmark_place, matching_landmarks, parse_instruction)
from envs.layout import (CURB_CATEGORIES, CURB_WEIGHTS, PARK_CATEGORIES, PARK_WEIGHTS, curbside_landmark,
                          parking_landmark)
from envs.render import Renderer, _Geometry, _flatten, _ground_part, _mesh_part
from envs.meshes import box_mesh, landmark_mesh
from envs.scene import LayoutError, Scene, TargetRegion, polygons_overlap
from envs.spec import CameraSpec, EgoSpec, LandmarkSpec, ScenarioSpec, TargetSpec
from envs.vocab import COLORS, RELATIONS, SIDES

SPLITS = ("train", "val", "test", "test-paraphrase")
SPLIT_CODES = {"train": 101, "val": 102, "test": 103, "test-paraphrase": 104}
SPLIT_PHRASING = {"train": "base", "val": "base", "test": "base", "test-paraphrase": "paraphrase"}
DEFAULT_SIZES = {"train": 14973, "val": 1413, "test": 758, "test-paraphrase": 758}   # GRiN-Drive


@lru_cache(maxsize=1)
def generator_fingerprint() -> str:
    """A hash of the generator's source (every module of `envs`): caches of
    generated samples (training stores) are keyed by it, so that editing the
    generator never silently reuses samples drawn by an older version."""
    import hashlib
    from pathlib import Path
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]
SAMPLE_TYPES = ("no-target", "single-target", "multi-target")
DEFAULT_MIX = {"no-target": 0.34, "single-target": 0.44, "multi-target": 0.22}  # ~2/3 with targets
FAMILY_MIX = {"curbside": 0.7, "parking": 0.3}
NO_TARGET_KINDS = {"absent_color": 0.36, "wrong_side": 0.27, "absent_category": 0.32, "absent_ordinal": 0.05}
NEAR_MISS_SHARE = 0.6        # no-target samples that get explicit near misses
# relations of no-target samples whose near miss has no usable region: about
# the marginal of target samples, so that the relation does not betray the type
RELATION_PRIOR = {"behind": 0.38, "in_front_of": 0.1, "left_of": 0.14, "right_of": 0.14, "next_to": 0.24}
DEFAULT_CAMERA = CameraSpec(width=640, height=360)
DISTRACTOR_SHARE = 0.6       # target samples that get an explicit one-off distractor
MAX_ATTEMPTS = 300
EGO_SPEED = {"curbside": 8.0, "parking": 4.0}

_PHI = (math.sqrt(5.0) - 1.0) / 2.0

# prediction thresholds before rendering (the render decides; these only avoid waste)
PRED_BOX_FRACTION = 0.6
PRED_REGION_FRACTION = 0.002
MAX_TARGET_DISTANCE_M = 42.0
# a landmark is "clear" (good enough to be a target, or counted by an ordinal)
CLEAR_MIN_FRACTION_VISIBLE = 0.3
CLEAR_MIN_PIXELS = 1.5e-4   # of the image
# a landmark is "in view" (for the table and the distractor flag)
IN_VIEW_MIN_PIXELS = 5e-5
ORDINAL_GAP_M = 3.0
MIN_REGION_SIDE_PX = 3      # a target's visible mask is at least this wide and tall


class GenerationError(ValueError):
    """No valid sample could be drawn (e.g. at a tiny resolution targets are never clear)."""


# ---------------------------------------------------------------------------
# mix and type assignment
# ---------------------------------------------------------------------------

def check_mix(mix: dict[str, float] | None) -> dict[str, float]:
    """The mix with all three types; ValueError for unknown types, negative
    shares or shares that do not sum to 1."""
    if mix is None:
        return dict(DEFAULT_MIX)
    out = {t: 0.0 for t in SAMPLE_TYPES}
    for k, v in mix.items():
        if k not in out:
            raise ValueError(f"unknown sample type {k!r} in the mix; allowed: {', '.join(SAMPLE_TYPES)}")
        v = float(v)
        if not (0.0 <= v <= 1.0) or not math.isfinite(v):
            raise ValueError(f"mix share {k}={v:g} is out of range; allowed: 0 to 1")
        out[k] = v
    total = sum(out.values())
    if abs(total - 1.0) > 1e-6:
        raise ValueError(f"mix shares sum to {total:g}; they must sum to 1")
    return out


def sample_type(index: int, mix: dict[str, float] | None = None) -> str:
    """Type of sample `index`: a golden-ratio (Weyl) sequence over the mix's
    cumulative shares, so every prefix of a split matches the mix closely."""
    mix = check_mix(mix)
    u = (0.5 + index * _PHI) % 1.0
    acc = 0.0
    last = None
    for t in SAMPLE_TYPES:
        if mix[t] <= 0:
            continue
        acc += mix[t]
        last = t
        if u < acc:
            return t
    return last


def _weighted(rng: np.random.Generator, table: dict[str, float]) -> str:
    keys = list(table)
    return keys[fastrng.weighted_index(rng, [table[k] for k in keys])]


def _pick(rng: np.random.Generator, items):
    items = list(items)
    return items[int(rng.integers(len(items)))]


# ---------------------------------------------------------------------------
# fast scene construction (equal to build_scene; tests check it)
# ---------------------------------------------------------------------------

@lru_cache(maxsize=None)
def _ground(family: str):
    return tuple(family_module(family)._ground())


@lru_cache(maxsize=None)
def _ground_block(family: str) -> _Geometry:
    geo = _flatten([_ground_part(g.polygon, g.color, g.road) for g in _ground(family)])
    geo.n_ground = len(_ground(family))
    return geo


@lru_cache(maxsize=None)
def _unit_box(color: tuple[int, int, int]):
    m = box_mesh(1.0, 1.0, 1.0, color)
    return m.verts, m.fptr, m.colors


def _props_block(props) -> _Geometry | None:
    """Static boxes (buildings, walls) flattened in one vectorised step; the
    same faces, vertices and shading as `box_mesh` per prop."""
    if not props:
        return None
    uv, ufp, _ = _unit_box(tuple(props[0].color))
    nv, nf = len(uv), len(ufp) - 1
    dims = np.array([[p.length, p.width, p.height] for p in props])
    pose = np.array([[p.x, p.y, p.heading] for p in props])
    local = uv[None, :, :] * dims[:, None, :]
    c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
    verts = np.empty_like(local)
    verts[:, :, 0] = pose[:, 0:1] + c * local[:, :, 0] - s * local[:, :, 1]
    verts[:, :, 1] = pose[:, 1:2] + s * local[:, :, 0] + c * local[:, :, 1]
    verts[:, :, 2] = local[:, :, 2]
    colors = np.concatenate([_unit_box(tuple(p.color))[2] for p in props])
    fptr = (ufp[None, :-1] + nv * np.arange(len(props))[:, None]).reshape(-1)
    fptr = np.concatenate([fptr, [nv * len(props)]]).astype(np.int32)
    n = nf * len(props)
    return _Geometry(verts.reshape(-1, 3), fptr, np.zeros(n, np.uint8), np.full(n, -1, np.int32), colors,
                     np.zeros(n, np.int32), np.zeros(n, np.uint8), 0)


def _concat(blocks: list[_Geometry]) -> _Geometry:
    blocks = [b for b in blocks if b is not None and len(b.fptr) > 1]
    fptrs, base = [], 0
    for b in blocks:
        fptrs.append(b.fptr[:-1] + base)
        base += int(b.fptr[-1])
    return _Geometry(np.ascontiguousarray(np.concatenate([b.verts for b in blocks]), dtype=np.float64),
                     np.concatenate(fptrs + [np.array([base])]).astype(np.int32),
                     np.concatenate([b.fflags for b in blocks]), np.concatenate([b.fobj for b in blocks]),
                     np.concatenate([b.colors for b in blocks]).astype(np.uint8),
                     np.concatenate([b.inst for b in blocks]), np.concatenate([b.road for b in blocks]), 0)


def scene_geometry(scene: Scene) -> _Geometry:
    """What `envs.render.static_geometry` computes, from cached ground and
    vectorised props: several times faster. Stored on the scene."""
    if scene._geometry is None:
        parts = [_mesh_part(landmark_mesh(lm.category, lm.color), lm.x, lm.y, lm.heading, lm.index,
                            lm.instance_id) for lm in scene.landmarks]
        lms = _flatten(parts) if parts else None
        geo = _concat([_ground_block(scene.family), _props_block(scene.props), lms])
        geo.n_ground = _ground_block(scene.family).n_ground
        scene._geometry = geo
    return scene._geometry


def fast_scene(spec: ScenarioSpec, placed=None) -> Scene:
    """The Scene `build_scene(spec)` makes, for specs this generator made
    (landmarks already known to fit; targets known valid): no O(n^2) checks,
    cached ground. `build_scene` stays the validating path (tests compare)."""
    mod = family_module(spec.family)
    if placed is None:
        placed = [mod.place_landmark(i, lm, "") for i, lm in enumerate(spec.landmarks)]
    by_id = {p.id: p for p in placed}
    regions = [TargetRegion(i, t.relation, t.landmark, mod.region_polygon(by_id[t.landmark], t.relation, ""))
               for i, t in enumerate(spec.targets)]
    if spec.family == "curbside":
        props = curbside._buildings(np.random.default_rng([spec.seed, 1]))
        start = (float(spec.ego.s_m), curbside.LANE_W / 2, 0.0)
        extent = (curbside.X_MIN, curbside.X_MAX, -curbside.WALK_OUT, curbside.WALK_OUT)
    else:
        props = parking._props()
        start = (float(spec.ego.s_m), 0.0, 0.0)
        extent = (parking.X_MIN, parking.X_MAX, -parking.LOT_Y, parking.LOT_Y)
    return Scene(spec, spec.family, list(_ground(spec.family)), props, placed, regions, start, 0.0, extent)


def ego_start(family: str, s_m: float) -> tuple[float, float, float]:
    return (float(s_m), curbside.LANE_W / 2 if family == "curbside" else 0.0, 0.0)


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
        self.mod = family_module(family)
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
        self.mod = family_module(family)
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
            lo = max(0, int((ex + 6.0 - parking.X0) // parking.SPOT_W))
            hi = min(parking.N_SPOTS - 1, int((ex + 34.0 - parking.X0) // parking.SPOT_W))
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
            color = _pick(rng, [c for c in COLORS if c != d.color])
        elif attr == "side":
            side = "left" if d.side == "right" else "right"
        elif attr == "category":
            options = [c for c in _family_categories(lay.family)
                       if c != d.category and (d.place is None or d.place in _places_for(lay.family, c))]
            if not options:
                continue
            cat = _pick(rng, options)
            if d.place is None:
                dplace = _pick(rng, _places_for(lay.family, cat))
        elif attr == "place":
            options = [p for p in _places_for(lay.family, cat) if p != d.place]
            if not options:
                continue
            dplace = _pick(rng, options)
        if dplace not in _places_for(lay.family, cat):
            continue
        new = _new_landmark(lay, rng, cat, color, side, dplace, protect, near=base.x)
        if new is None:
            continue
        if attribute_differences(d, landmark_facts(new[1])) == [attr]:
            return new, attr
    return None


# ---------------------------------------------------------------------------
# descriptors
# ---------------------------------------------------------------------------

_SUBSETS = (  # extra attributes beside the category, with weights
    (("color",), 3.0), (("side",), 2.0), (("color", "side"), 3.0), ((), 0.6), (("place",), 0.8),
    (("color", "place"), 0.8), (("side", "place"), 0.8), (("color", "side", "place"), 0.6),
)


def _subset_order(rng: np.random.Generator, category: str) -> list[tuple[str, ...]]:
    subsets = [s for s, _ in _SUBSETS]
    w = np.array([wt * (0.3 if ("place" in s and category not in PEOPLE + ("cone",)) else 1.0)
                  for s, wt in _SUBSETS])
    order = rng.choice(len(subsets), size=len(subsets), replace=False, p=w / w.sum())
    return [subsets[int(i)] for i in order]


def _descriptor_of(f: LandmarkFacts, attrs: tuple[str, ...]) -> Descriptor:
    return Descriptor(f.category, f.color if "color" in attrs else None, f.side if "side" in attrs else None,
                      f.place if "place" in attrs else None)


def _ordinal_ok(lay: _Layout, idx: list[int]) -> bool:
    """Base matches countable: all predicted visible, ahead, and apart along the road."""
    xs = sorted(lay.facts[i].x for i in idx)
    if any(not lay.visible(i) for i in idx):
        return False
    return all(b - a >= ORDINAL_GAP_M for a, b in zip(xs, xs[1:]))


def _ordinal_descriptor(lay: _Layout, rng: np.random.Generator, t: int) -> Descriptor | None:
    f = lay.facts[t]
    for attrs in [("side",), ("color", "side"), (), ("color",)]:
        base = _descriptor_of(f, attrs)
        hits = lay.matches(base)
        if len(hits) < 2 or not _ordinal_ok(lay, hits):
            continue
        order = sorted(hits, key=lambda i: (lay.facts[i].x, lay.facts[i].id))
        k = order.index(t) + 1
        if k <= 3:
            return replace(base, ordinal=k)
    return None


def _unique_descriptor(lay: _Layout, rng: np.random.Generator, t: int) -> Descriptor | None:
    if float(rng.random()) < 0.35:
        d = _ordinal_descriptor(lay, rng, t)
        if d is not None:
            return d
    f = lay.facts[t]
    for attrs in _subset_order(rng, f.category):
        d = _descriptor_of(f, attrs)
        if lay.matches(d) == [t]:
            return d
    return _ordinal_descriptor(lay, rng, t)


# ---------------------------------------------------------------------------
# plans per type
# ---------------------------------------------------------------------------

@dataclass
class _Plan:
    descriptor: Descriptor
    relation: str
    targets: list[int]           # layout indices
    no_target_kind: str | None = None


def _common_relations(lay: _Layout, idx: list[int]) -> list[str]:
    rels = None
    for i in idx:
        g = set(lay.good_relations(i))
        rels = g if rels is None else rels & g
    return [r for r in RELATIONS if r in (rels or set())]


def _plan_single(lay: _Layout, rng: np.random.Generator) -> _Plan | None:
    cands = [i for i in range(len(lay.specs)) if lay.visible(i)]
    rng.shuffle(cands)
    for t in cands[:4]:
        rels = lay.good_relations(t)
        if not rels:
            continue
        rel = _pick(rng, rels)
        d = _unique_descriptor(lay, rng, t)
        if d is None:
            continue
        if float(rng.random()) < DISTRACTOR_SHARE:
            extra = _one_off(lay, rng, d, lay.facts[t], [lay.region(t, rel)])
            if extra is not None:
                lay.add(*extra[0])
                if lay.matches(d) != [t] or not lay.good(t, rel):
                    lay.pop()
        return _Plan(d, rel, [t])
    return None


_MULTI_SUBSETS = ((("color",), 3.0), (("side",), 2.0), (("color", "side"), 3.0), ((), 1.0),
                  (("side", "place"), 0.7), (("color", "place"), 0.5), (("place",), 0.5))


def _plan_multi(lay: _Layout, rng: np.random.Generator) -> _Plan | None:
    cands = [i for i in range(len(lay.specs)) if lay.visible(i)]
    rng.shuffle(cands)
    subsets = [a for a, _ in _MULTI_SUBSETS]
    w = np.array([wt for _, wt in _MULTI_SUBSETS])
    for t in cands[:3]:
        rels = lay.good_relations(t)
        if not rels:
            continue
        f = lay.facts[t]
        rel = _pick(rng, rels)
        d = hits = None
        for k in rng.choice(len(subsets), size=len(subsets), replace=False, p=w / w.sum()):
            cand = _descriptor_of(f, subsets[int(k)])
            h = lay.matches(cand)
            if all(lay.visible(i) and lay.good(i, rel) for i in h):
                d, hits = cand, h
                break
        if d is None:
            continue
        want = 2 if float(rng.random()) < 0.75 else 3
        for _ in range(6):
            if len(hits) >= want:
                break
            # a clone: the described attributes, the rest random
            color = d.color or _pick(rng, COLORS)
            side = d.side or (f.side if rel in ("left_of", "right_of") else _pick(rng, SIDES))
            dplace = d.place or _pick(rng, _places_for(lay.family, d.category))
            protect = [lay.region(i, rel) for i in hits]
            spec = _new_landmark(lay, rng, d.category, color, side, dplace, protect, near=f.x)
            if spec is None:
                continue
            lay.add(*spec)
            new = lay.matches(d)
            last = len(lay.specs) - 1
            if new == hits + [last] and lay.visible(last) and all(lay.good(i, rel) for i in new):
                hits = new
            else:
                lay.pop()
        if len(hits) < 2:
            continue
        if float(rng.random()) < DISTRACTOR_SHARE * 0.6:
            extra = _one_off(lay, rng, d, f, [lay.region(i, rel) for i in hits])
            if extra is not None:
                lay.add(*extra[0])
                if lay.matches(d) != hits or not all(lay.good(i, rel) for i in hits):
                    lay.pop()
        return _Plan(d, rel, hits)
    return None


def _relation_for(lay: _Layout, rng: np.random.Generator, i: int | None, side: str | None) -> str:
    """A relation as a target sample would have it (so the relation never
    betrays the type): one valid for the near-miss landmark if any."""
    if i is not None:
        good = lay.good_relations(i)
        if good:
            return _pick(rng, good)
    opts = dict(RELATION_PRIOR)
    if lay.family == "curbside":
        if side != "left":
            opts.pop("right_of")     # off the road for a right-side landmark
        if side != "right":
            opts.pop("left_of")
    return _weighted(rng, opts)


def _plan_none(lay: _Layout, rng: np.random.Generator) -> _Plan | None:
    kind = _weighted(rng, NO_TARGET_KINDS)
    absent_cat = None
    if kind == "absent_category":
        # drawn as layouts draw categories and removed from the scene if
        # present: every category is described as often as in target samples
        cats, weights = _family_category_weights(lay.family)
        absent_cat = _weighted(rng, dict(zip(cats, weights)))
        if any(f.category == absent_cat for f in lay.facts):
            lay.remove_category(absent_cat)
    vis = [i for i in range(len(lay.specs)) if lay.visible(i)]
    if not vis:
        return None
    # the near miss is drawn like a target (visible, with a usable region), so
    # that categories and relations are described as often in both cases
    n = _pick(rng, vis)
    if not lay.good_relations(n):
        usable = [i for i in vis if lay.good_relations(i)]
        n = _pick(rng, usable) if usable else n
    f = lay.facts[n]
    d: Descriptor | None = None
    if kind == "absent_color":
        extra = _pick(rng, [(), ("side",), ("side",), ("place",)])
        base = _descriptor_of(f, ("color",) + extra)
        colors = [c for c in COLORS if c != f.color]
        rng.shuffle(colors)
        for c in colors:
            cand = replace(base, color=c)
            if not lay.matches(cand):
                d = cand
                break
    elif kind == "wrong_side":
        extra = _pick(rng, [(), ("color",), ("color",), ("place",)])
        base = _descriptor_of(f, ("side",) + extra)
        cand = replace(base, side="left" if f.side == "right" else "right")
        if not lay.matches(cand):
            d = cand
    elif kind == "absent_category":
        cat = absent_cat
        if all(x.category != cat for x in lay.facts):
            extra = _subset_order(rng, cat)[0]
            cand = _descriptor_of(f, extra)
            place = f.place if "place" in extra and f.place in _places_for(lay.family, cat) else None
            d = Descriptor(cat, cand.color, cand.side, place)
    else:  # absent_ordinal
        for attrs in [("side",), ("color", "side"), (), ("color",)]:
            base = _descriptor_of(f, attrs)
            hits = lay.matches(base)
            if 1 <= len(hits) <= 2 and _ordinal_ok(lay, hits):
                d = replace(base, ordinal=len(hits) + 1)
                break
    if d is None or lay.matches(d):
        return None
    rel = _relation_for(lay, rng, n, d.side)
    # near misses: landmarks one attribute away, the attribute the kind names
    # (so the kind stays true); they also keep the landmark count of no-target
    # frames like that of target frames
    attr = {"absent_color": "color", "wrong_side": "side", "absent_category": "category"}.get(kind)
    if attr is not None and float(rng.random()) < NEAR_MISS_SHARE:
        for _ in range(1 if float(rng.random()) < 0.6 else 2):
            extra = _one_off(lay, rng, d, f, [], attrs=(attr,))
            if extra is not None:
                lay.add(*extra[0])
        if lay.matches(d):
            return None
    return _Plan(d, rel, [], kind)


_PLANNERS: dict[str, Callable] = {"single-target": _plan_single, "multi-target": _plan_multi,
                                  "no-target": _plan_none}


# ---------------------------------------------------------------------------
# samples
# ---------------------------------------------------------------------------

@dataclass
class Sample:
    """One benchmark sample: the scenario, the frame's arrays and the annotation."""

    id: str
    split: str
    index: int
    scenario: ScenarioSpec
    rgb: np.ndarray           # H x W x 3 uint8
    depth: np.ndarray         # H x W float32 metres, inf for sky
    road: np.ndarray          # H x W bool
    gt_mask: np.ndarray       # H x W bool, union of the present target regions
    annotation: dict          # JSON-able record (see sim_eval.dataset for the format)

    @property
    def type(self) -> str:
        return self.annotation["type"]

    @property
    def instruction(self) -> str:
        return self.annotation["instruction"]

    @property
    def polygons(self) -> list[np.ndarray]:
        return [np.asarray(t["polygon"], dtype=np.float32).reshape(-1, 2) for t in self.annotation["targets"]]


def _r(v: float, nd: int = 3) -> float:
    return float(round(float(v), nd))


def _poly_list(poly: np.ndarray, nd: int = 2) -> list[list[float]]:
    return [[_r(x, nd), _r(y, nd)] for x, y in np.asarray(poly, dtype=np.float64).reshape(-1, 2)]


def clockwise_from_top_left(poly: np.ndarray) -> np.ndarray:
    """Vertices clockwise on screen (y down), starting at the top-left one
    (smallest x + y; ties: smallest y)."""
    p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    if len(p) < 3:
        return p
    if _signed_area2(p) < 0:
        p = p[::-1]
    k = min(range(len(p)), key=lambda i: (p[i, 0] + p[i, 1], p[i, 1]))
    return np.concatenate([p[k:], p[:k]]) if k else p


def _pixel_box(contour: np.ndarray) -> np.ndarray:
    """A degenerate contour (a run of pixels, no area) as the outline of those
    pixels' squares, in contour coordinates (pixel centres at integers)."""
    import cv2
    x, y, w, h = cv2.boundingRect(contour)
    return np.array([[[x - 0.5, y - 0.5]], [[x + w - 0.5, y - 0.5]], [[x + w - 0.5, y + h - 0.5]],
                     [[x - 0.5, y + h - 0.5]]], np.float32)


def _target_record(region, lm_view, W: int, H: int) -> dict:
    import cv2

    amodal = _clip_to_image(region.image_polygon, W, H)
    contours = []
    if region.visible_px and len(amodal) >= 3:
        x0 = max(int(math.floor(amodal[:, 0].min())) - 1, 0)
        y0 = max(int(math.floor(amodal[:, 1].min())) - 1, 0)
        x1 = min(int(math.ceil(amodal[:, 0].max())) + 1, W)
        y1 = min(int(math.ceil(amodal[:, 1].max())) + 1, H)
        crop = np.ascontiguousarray(region.mask_visible[y0:y1, x0:x1], dtype=np.uint8)
        found, _ = cv2.findContours(crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(x0, y0))
        contours = [c.astype(np.float32) if len(c) >= 3 else _pixel_box(c) for c in found]
    contours.sort(key=lambda c: -cv2.contourArea(c))
    if contours:
        pts = np.concatenate(contours).reshape(-1, 2)
        lo, hi = np.ceil(pts.min(0)), np.floor(pts.max(0))   # pixel index range (centres are integers)
        bbox = [int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)]
        main = cv2.approxPolyDP(contours[0], 1.0, True).reshape(-1, 2).astype(np.float64) + 0.5
        if len(main) < 3:
            main = contours[0].reshape(-1, 2).astype(np.float64) + 0.5
    else:
        bbox, main = [0, 0, 0, 0], np.zeros((0, 2))
    polys = [c.reshape(-1, 2).astype(np.float64) + 0.5 for c in contours]
    return {
        "relation": region.relation,
        "landmark_id": region.landmark_id,
        "polygon": _poly_list(clockwise_from_top_left(main)),
        "segmentation": [[v for xy in _poly_list(clockwise_from_top_left(c)) for v in xy] for c in polys],
        "amodal_polygon": _poly_list(clockwise_from_top_left(amodal)),
        "area": int(region.visible_px),
        "bbox": bbox,
        "world_polygon": _poly_list(region.world_polygon, 3),
        "distance_m": _r(region.distance_m, 2),
        "landmark_distance_m": _r(lm_view.distance_m, 2),
    }


def _in_view(v, W: int, H: int) -> bool:
    return v.fraction_in_image >= 0.5 and v.visible_px >= max(4, IN_VIEW_MIN_PIXELS * W * H)


def _clear(v, W: int, H: int) -> bool:
    return (v.fraction_in_image >= 0.5 and v.fraction_visible >= CLEAR_MIN_FRACTION_VISIBLE
            and v.visible_px >= max(10, CLEAR_MIN_PIXELS * W * H))


def _landmark_row(v, placed, targets: set[str], W: int, H: int) -> dict:
    box = None
    if v.box2d is not None:
        x0, y0, x1, y1 = v.box2d
        box = [_r(max(x0, 0.0), 2), _r(max(y0, 0.0), 2), _r(min(x1, W), 2), _r(min(y1, H), 2)]
    return {
        "id": v.id, "category": v.category, "color": v.color, "side": v.side, "place": v.place,
        "x": _r(placed.x), "y": _r(placed.y), "heading": _r(placed.heading, 4),
        "distance_m": _r(v.distance_m, 2), "box2d": box,
        "fraction_in_image": _r(v.fraction_in_image, 4), "fraction_visible": _r(v.fraction_visible, 4),
        "visible_px": int(v.visible_px), "in_view": bool(_in_view(v, W, H)), "target": v.id in targets,
    }


def scenario_dict(spec: ScenarioSpec) -> dict:
    """The scenario in scenario-file form (design section 4), defaults left out."""
    lms = []
    for lm in spec.landmarks:
        d = {"id": lm.id, "category": lm.category}
        for k in ("color", "side", "s_m", "place", "heading"):
            v = getattr(lm, k)
            if v is not None:
                d[k] = v
        if lm.spot is not None:
            d["spot"] = [int(lm.spot[0]), int(lm.spot[1])]
        lms.append(d)
    default = CameraSpec()
    cam = {k: getattr(spec.camera, k) for k in ("width", "height", "fov_deg", "mount_height_m", "pitch_deg",
                                                 "forward_offset_m") if getattr(spec.camera, k) != getattr(default, k)}
    out = {"id": spec.id, "family": spec.family, "seed": spec.seed, "camera": cam,
           "ego": {"speed_mps": spec.ego.speed_mps, "s_m": spec.ego.s_m},
           "landmarks": lms, "instruction": spec.instruction,
           "targets": [{"relation": t.relation, "landmark": t.landmark} for t in spec.targets],
           "max_steps": spec.max_steps}
    if spec.type is not None:
        out["type"] = spec.type
    return out


class SampleGenerator:
    """Generates samples for one camera; holds the renderer and caches."""

    def __init__(self, camera: CameraSpec | None = None, mix: dict[str, float] | None = None,
                 family_mix: dict[str, float] | None = None):
        self.camera_spec = camera or DEFAULT_CAMERA
        self.camera = Camera(self.camera_spec)
        self.mix = check_mix(mix)
        self.family_mix = dict(family_mix or FAMILY_MIX)
        for f in self.family_mix:
            family_module(f)
        self.renderer = Renderer(self.camera, reuse_buffers=True)
        self.attempts = 0      # total attempts (for diagnostics)

    def sample(self, split: str, index: int, seed: int = 0, family: str | None = None,
               kind: str | None = None, copy: bool = True) -> Sample:
        """Sample `index` of `split`. With `copy=False` the arrays live in the
        renderer's buffers and the next sample overwrites them."""
        if split not in SPLIT_CODES:
            raise ValueError(f"unknown split {split!r}; allowed: {', '.join(SPLITS)}")
        if index < 0:
            raise ValueError(f"sample index {index} must be >= 0")
        rng = np.random.default_rng([int(seed), SPLIT_CODES[split], int(index)])
        kind = kind or sample_type(index, self.mix)
        family = family or _weighted(rng, self.family_mix)
        for _ in range(MAX_ATTEMPTS):
            self.attempts += 1
            out = self._attempt(rng, split, index, seed, family, kind, copy)
            if out is not None:
                return out
        raise GenerationError(f"no valid {kind} {family} sample for {split} #{index} after {MAX_ATTEMPTS} attempts "
                              f"at {self.camera.width}x{self.camera.height} (is the resolution too small?)")

    def _attempt(self, rng, split, index, seed, family, kind, copy) -> Sample | None:
        s_m = 0.0 if family == "curbside" else float(round(rng.uniform(-6.0, 22.0), 1))
        ego = ego_start(family, s_m)
        view = _View(self.camera, ego)
        lay = _Layout(family, _layout_placed(family, rng), view)
        plan = _PLANNERS[kind](lay, rng)
        if plan is None:
            return None
        phrasing = SPLIT_PHRASING[split]
        ins = compose_instruction(None, plan.relation, plan.descriptor, rng, phrasing, family)
        parsed = parse_instruction(ins.text)
        if parsed != (plan.relation, plan.descriptor):
            raise AssertionError(f"resolver disagrees with the generator on {ins.text!r}: {parsed}")
        target_ids = [lay.specs[i].id for i in plan.targets]
        if sorted(matching_landmarks(plan.descriptor, lay.facts)) != sorted(target_ids):
            return None
        sid = f"{split}-{index:06d}"
        spec = ScenarioSpec(
            id=sid, family=family, seed=int(rng.integers(2**31 - 1)), camera=self.camera_spec,
            ego=EgoSpec(speed_mps=EGO_SPEED[family], s_m=s_m), landmarks=tuple(lay.specs),
            instruction=ins.text, targets=tuple(TargetSpec(plan.relation, t) for t in target_ids), type=kind)
        scene = fast_scene(spec, lay.placed)
        scene_geometry(scene)
        frame = self.renderer.render(scene, scene.ego_start)
        W, H = self.camera.width, self.camera.height
        views = {v.id: v for v in frame.landmarks}
        if frame.frame_type != kind or not all(r.present for r in frame.regions):
            return None
        if any(not _clear(views[t], W, H) for t in target_ids):
            return None
        d = plan.descriptor
        if d.ordinal is not None:
            base = matching_landmarks(d.without_ordinal(), lay.facts)
            if any(not _clear(views[b], W, H) for b in base):
                return None
        return self._finish(sid, split, index, seed, spec, lay, frame, plan, ins, target_ids, copy)

    def _finish(self, sid, split, index, seed, spec, lay, frame, plan, ins, target_ids, copy) -> Sample | None:
        W, H = self.camera.width, self.camera.height
        d = plan.descriptor
        tset = set(target_ids)
        placed = {p.id: p for p in lay.placed}
        rows = [_landmark_row(v, placed[v.id], tset, W, H) for v in frame.landmarks]
        views = {v.id: v for v in frame.landmarks}
        dis_attrs, dis_ids = set(), []
        for f in lay.facts:
            if f.id in tset or not rows[lay.index(f.id)]["in_view"]:
                continue
            diff = attribute_differences(d, f)
            if len(diff) == 1:
                dis_attrs.add(diff[0])
                dis_ids.append(f.id)
        targets = [_target_record(r, views[r.landmark_id], W, H) for r in frame.regions]
        if any(t["bbox"][2] < MIN_REGION_SIDE_PX or t["bbox"][3] < MIN_REGION_SIDE_PX for t in targets):
            return None    # a sliver: present by the 0.1 % rule but no usable target (low resolutions)
        rec = {
            "sample_id": sid, "split": split, "index": int(index), "seed": int(seed), "family": spec.family,
            "type": spec.type, "no_target_kind": plan.no_target_kind, "instruction": ins.text,
            "phrasing": ins.phrasing, "template": ins.template, "verb": ins.verb,
            "relation": plan.relation, "relation_phrase": ins.relation_phrase, "descriptor": d.to_dict(),
            "distractor": bool(dis_ids), "distractor_attributes": sorted(dis_attrs), "distractor_ids": dis_ids,
            "width": W, "height": H,
            "intrinsics": [[_r(v, 6) for v in row] for row in frame.intrinsics.matrix()],
            "camera_pose": {"R": [[_r(v, 9) for v in row] for row in frame.pose.R],
                            "C": [_r(v, 6) for v in frame.pose.C]},
            "ego": [_r(v, 4) for v in frame.ego],
            "landmarks": rows, "targets": targets, "scenario": scenario_dict(spec),
        }
        arrays = (frame.rgb, frame.depth, frame.road, frame.gt_mask)
        if copy:
            arrays = tuple(a.copy() for a in arrays)
        return Sample(sid, split, int(index), spec, *arrays, rec)


@lru_cache(maxsize=4)
def _generator(camera: CameraSpec, mix_items: tuple, family_items: tuple) -> SampleGenerator:
    return SampleGenerator(camera, dict(mix_items), dict(family_items))


def _key(mix, family_mix):
    return tuple(sorted(check_mix(mix).items())), tuple(sorted((family_mix or FAMILY_MIX).items()))


def generate_sample(family: str | None, split: str, index: int, seed: int = 0, camera: CameraSpec | None = None,
                    mix: dict[str, float] | None = None, family_mix: dict[str, float] | None = None) -> Sample:
    """Sample `index` of `split` (deterministic per split, seed, index and
    camera). `family` None draws it from `family_mix` (curbside 70 %)."""
    gen = _generator(camera or DEFAULT_CAMERA, *_key(mix, family_mix))
    return gen.sample(split, index, seed, family)


# ---------------------------------------------------------------------------
# many samples, optionally on several processes (order kept)
# ---------------------------------------------------------------------------

def _init_worker() -> None:
    """Forked workers must not touch OpenCV: if the parent ran a parallel OpenCV
    call, its thread pool's locks are copied half-held and any cv2 call in the
    child (even cv2.setNumThreads) deadlocks. Generation and the PNG writer
    (sim_eval.png) use numpy, numba and ISA-L only."""


def _pool_context():
    methods = mp.get_all_start_methods()
    return mp.get_context("fork" if "fork" in methods else "spawn")


def ordered_map(fn: Callable, items: Iterable, workers: int = 1, chunksize: int = 4) -> Iterator:
    """`map(fn, items)` on `workers` processes, results in input order."""
    if workers <= 1:
        for it in items:
            yield fn(it)
        return
    with _pool_context().Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap(fn, items, chunksize=chunksize)


def _sample_job(args) -> Sample:
    split, index, seed, camera, mix, family_mix = args
    return generate_sample(None, split, index, seed, camera, mix, family_mix)


def generate_split(split: str, n: int, seed: int = 0, camera: CameraSpec | None = None,
                   mix: dict[str, float] | None = None, workers: int = 1, start: int = 0,
                   family_mix: dict[str, float] | None = None) -> Iterator[Sample]:
    """Samples start .. start+n-1 of a split, in index order."""
    if split not in SPLIT_CODES:
        raise ValueError(f"unknown split {split!r}; allowed: {', '.join(SPLITS)}")
    if n <= 0:
        raise ValueError(f"n={n}: must be a positive integer")
    mix = check_mix(mix)
    camera = camera or DEFAULT_CAMERA
    jobs = ((split, i, seed, camera, mix, family_mix) for i in range(start, start + n))
    yield from ordered_map(_sample_job, jobs, workers)


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))
