"""Low-poly 3D shapes of every landmark category, built from convex parts.

Local frame: x forward (the way the object faces), y to its right, z down
(world convention); heights are given positive up and stored as z = -h.
Every face is convex, planar and wound so that its normal points outward,
which the renderer uses for back-face culling. Shapes are chosen so that a
person can tell categories apart at 30 m: a truck has a cab and a tall box, a
bus is long with a window band, a pedestrian is thin and upright, a cone is
small and tapered; vehicles have a windscreen at the front, headlights and
tail lights, so their facing shows.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from envs.vocab import CATEGORY_SIZE, COLOR_RGB

GLASS = (45, 55, 70)
TYRE = (20, 20, 20)
SKIN = (225, 180, 145)
TROUSERS = (40, 45, 70)
HEADLIGHT = (250, 248, 215)
TAILLIGHT = (150, 10, 10)
CONE_ORANGE = (245, 110, 20)
CHASSIS = (50, 50, 55)
SUN = np.array([0.35, 0.45, -0.82])  # direction towards the sun (z down)
SUN = SUN / np.linalg.norm(SUN)


@dataclass(frozen=True)
class Mesh:
    """Faces as a flat vertex array; face f has vertices verts[fptr[f]:fptr[f+1]]."""

    verts: np.ndarray   # (V, 3) float64
    fptr: np.ndarray    # (F + 1,) int32
    colors: np.ndarray  # (F, 3) uint8, shaded

    @property
    def n_faces(self) -> int:
        return len(self.fptr) - 1

    def transformed(self, x: float, y: float, heading: float) -> np.ndarray:
        c, s = np.cos(heading), np.sin(heading)
        v = self.verts
        out = np.empty_like(v)
        out[:, 0] = x + c * v[:, 0] - s * v[:, 1]
        out[:, 1] = y + s * v[:, 0] + c * v[:, 1]
        out[:, 2] = v[:, 2]
        return out


def _shade(color, normal) -> tuple[int, int, int]:
    lam = max(0.0, float(np.dot(normal, SUN)))
    k = 0.62 + 0.45 * lam
    return tuple(int(min(255, round(ch * k))) for ch in color)


class _Builder:
    def __init__(self):
        self.faces: list[np.ndarray] = []
        self.colors: list[tuple[int, int, int]] = []

    def face(self, pts, color, center=None, normal_hint=None):
        pts = np.asarray(pts, dtype=np.float64)
        n = np.cross(pts[1] - pts[0], pts[2] - pts[0])
        ref = normal_hint if normal_hint is not None else pts.mean(0) - center
        if np.dot(n, ref) < 0:
            pts = pts[::-1].copy()
            n = -n
        n = n / (np.linalg.norm(n) + 1e-12)
        self.faces.append(pts)
        self.colors.append(_shade(color, n))

    def convex(self, verts, faces, color):
        verts = np.asarray(verts, dtype=np.float64)
        center = verts.mean(0)
        for f in faces:
            self.face(verts[list(f)], color if not isinstance(color, dict) else color.get(f, color["*"]), center)

    def box(self, x0, x1, y0, y1, h0, h1, color):
        z0, z1 = -h1, -h0
        v = [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
        # index = 4*ix + 2*iy + iz
        faces = [(4, 6, 7, 5), (0, 1, 3, 2), (2, 3, 7, 6), (0, 4, 5, 1), (0, 2, 6, 4), (1, 5, 7, 3)]
        self.convex(v, faces, color)

    def frustum(self, half0, half1, h0, h1, color):
        z0, z1 = -h0, -h1
        v = [(-half0, -half0, z0), (half0, -half0, z0), (half0, half0, z0), (-half0, half0, z0),
             (-half1, -half1, z1), (half1, -half1, z1), (half1, half1, z1), (-half1, half1, z1)]
        faces = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
        self.convex(v, faces, color)

    def decal_x(self, x, y0, y1, h0, h1, color, outward):
        """A quad on a plane of constant x facing +x (outward=1) or -x (-1)."""
        pts = [(x, y0, -h0), (x, y1, -h0), (x, y1, -h1), (x, y0, -h1)]
        self.face(pts, color, normal_hint=np.array([outward, 0.0, 0.0]))

    def decal_y(self, y, x0, x1, h0, h1, color, outward):
        pts = [(x0, y, -h0), (x1, y, -h0), (x1, y, -h1), (x0, y, -h1)]
        self.face(pts, color, normal_hint=np.array([0.0, outward, 0.0]))

    def wheels(self, xs, half_w, r, width=0.28):
        for x in xs:
            for side in (-1, 1):
                y_out = side * half_w
                y_in = y_out - side * width
                self.box(x - r, x + r, min(y_in, y_out), max(y_in, y_out), 0.0, 2 * r, TYRE)

    def build(self) -> Mesh:
        counts = [len(f) for f in self.faces]
        fptr = np.zeros(len(counts) + 1, dtype=np.int32)
        fptr[1:] = np.cumsum(counts)
        verts = np.concatenate(self.faces) if self.faces else np.zeros((0, 3))
        return Mesh(verts, fptr, np.array(self.colors, dtype=np.uint8).reshape(-1, 3))


def _lights(b: _Builder, hl: float, hw: float, h0: float, h1: float, inset: float = 0.35):
    e = 0.02
    for side in (-1, 1):
        y0, y1 = sorted((side * (hw - inset), side * (hw - inset - 0.35)))
        b.decal_x(hl + e, y0, y1, h0, h1, HEADLIGHT, 1)
        b.decal_x(-hl - e, y0, y1, h0, h1, TAILLIGHT, -1)


def _car(color):
    L, W, H = CATEGORY_SIZE["car"]
    hl, hw = L / 2, W / 2
    b = _Builder()
    b.box(-hl, hl, -hw, hw, 0.3, 0.95, color)
    b.box(-1.55, 0.85, -hw + 0.1, hw - 0.1, 0.95, H, GLASS)
    b.box(-1.45, 0.75, -hw + 0.14, hw - 0.14, H - 0.01, H + 0.03, color)  # roof
    b.wheels((1.4, -1.4), hw + 0.01, 0.32)
    _lights(b, hl, hw, 0.6, 0.78)
    return b.build()


def _van(color):
    L, W, H = CATEGORY_SIZE["van"]
    hl, hw = L / 2, W / 2
    b = _Builder()
    b.box(-hl, 1.5, -hw, hw, 0.35, H, color)
    b.box(1.5, hl, -hw, hw, 0.35, 1.15, color)           # bonnet
    b.box(1.5, 2.2, -hw + 0.08, hw - 0.08, 1.15, H - 0.15, GLASS)  # windscreen
    b.decal_y(hw + 0.02, 0.4, 1.45, 1.25, 1.95, GLASS, 1)   # side windows of the cab
    b.decal_y(-hw - 0.02, 0.4, 1.45, 1.25, 1.95, GLASS, -1)
    b.wheels((1.75, -1.75), hw + 0.01, 0.35)
    _lights(b, hl, hw, 0.75, 0.95)
    return b.build()


def _truck(color):
    L, W, H = CATEGORY_SIZE["truck"]
    hl, hw = L / 2, W / 2
    b = _Builder()
    b.box(-hl, hl - 0.2, -hw + 0.2, hw - 0.2, 0.45, 0.95, CHASSIS)
    b.box(-hl, hl - 2.3, -hw, hw, 0.95, H, color)          # tall cargo box
    b.box(hl - 2.0, hl, -hw + 0.05, hw - 0.05, 0.6, 2.75, color)  # cab, lower than the box
    b.decal_x(hl + 0.02, -hw + 0.2, hw - 0.2, 1.7, 2.55, GLASS, 1)
    b.decal_y(hw - 0.03, hl - 1.5, hl - 0.4, 1.7, 2.5, GLASS, 1)
    b.decal_y(-hw + 0.03, hl - 1.5, hl - 0.4, 1.7, 2.5, GLASS, -1)
    b.wheels((hl - 1.1, -hl + 1.3, -hl + 2.5), hw - 0.05, 0.48)
    _lights(b, hl, hw - 0.05, 0.75, 0.95, inset=0.25)
    return b.build()


def _bus(color):
    L, W, H = CATEGORY_SIZE["bus"]
    hl, hw = L / 2, W / 2
    b = _Builder()
    b.box(-hl, hl, -hw, hw, 0.3, H, color)
    b.decal_y(hw + 0.02, -hl + 0.6, hl - 0.4, 1.45, 2.6, GLASS, 1)   # window band
    b.decal_y(-hw - 0.02, -hl + 0.6, hl - 0.4, 1.45, 2.6, GLASS, -1)
    b.decal_x(hl + 0.02, -hw + 0.15, hw - 0.15, 1.1, 2.85, GLASS, 1)  # windscreen
    b.decal_x(-hl - 0.02, -hw + 0.3, hw - 0.3, 1.9, 2.7, GLASS, -1)
    b.wheels((hl - 2.4, -hl + 2.6), hw + 0.01, 0.5)
    _lights(b, hl, hw, 0.5, 0.75, inset=0.2)
    return b.build()


def _pedestrian(color):
    b = _Builder()
    b.box(-0.12, 0.12, -0.2, -0.03, 0.0, 0.88, TROUSERS)
    b.box(-0.12, 0.12, 0.03, 0.2, 0.0, 0.88, TROUSERS)
    b.box(-0.15, 0.15, -0.26, 0.26, 0.88, 1.48, color)       # torso
    b.box(-0.09, 0.09, -0.36, -0.26, 0.95, 1.45, color)      # arms
    b.box(-0.09, 0.09, 0.26, 0.36, 0.95, 1.45, color)
    b.box(-0.11, 0.11, -0.1, 0.1, 1.52, 1.75, SKIN)          # head
    return b.build()


def _cyclist(color):
    b = _Builder()
    for x in (-0.6, 0.6):
        b.box(x - 0.34, x + 0.34, -0.03, 0.03, 0.0, 0.68, TYRE)
    b.box(-0.6, 0.6, -0.03, 0.03, 0.5, 0.62, CHASSIS)   # frame
    b.box(0.45, 0.55, -0.25, 0.25, 0.95, 1.0, CHASSIS)   # handlebar
    b.box(-0.25, 0.05, -0.1, 0.1, 0.55, 0.98, TROUSERS)  # legs
    b.box(-0.2, 0.15, -0.22, 0.22, 0.98, 1.45, color)    # torso
    b.box(0.0, 0.5, -0.25, -0.17, 1.05, 1.35, color)     # arms reaching the bars
    b.box(0.0, 0.5, 0.17, 0.25, 1.05, 1.35, color)
    b.box(-0.05, 0.17, -0.1, 0.1, 1.47, 1.7, SKIN)
    return b.build()


def _cone(color):
    b = _Builder()
    b.box(-0.22, 0.22, -0.22, 0.22, 0.0, 0.04, color)
    b.frustum(0.17, 0.03, 0.04, 0.75, color)
    return b.build()


_BUILDERS = {"car": _car, "van": _van, "truck": _truck, "bus": _bus,
             "pedestrian": _pedestrian, "cyclist": _cyclist, "cone": _cone}


@lru_cache(maxsize=None)
def landmark_mesh(category: str, color: str | None) -> Mesh:
    """The mesh of a landmark of `category` painted `color` (cones default orange)."""
    if color is None:
        rgb = CONE_ORANGE if category == "cone" else (120, 120, 125)
    else:
        rgb = COLOR_RGB[color]
    return _BUILDERS[category](rgb)


def warm_landmark_meshes() -> int:
    """Build (and cache) the mesh of every category and colour: a one-time
    cost of about half a second that benchmarks pay before timing."""
    from envs.vocab import CATEGORIES, COLORS
    for cat in CATEGORIES:
        for color in (None, *COLORS):
            landmark_mesh(cat, color)
    return landmark_mesh.cache_info().currsize


def box_mesh(length: float, width: float, height: float, color, base: float = 0.0) -> Mesh:
    """A plain box (buildings, walls, traffic without a category)."""
    b = _Builder()
    b.box(-length / 2, length / 2, -width / 2, width / 2, base, base + height, color)
    return b.build()
