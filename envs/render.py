"""Front-camera renderer with exact ground truth.

`Renderer.render(scene, ego_xyh, movers)` returns a `Frame`: RGB, z-depth,
road mask, instance ids, the landmark table and the target regions (world
polygon, amodal and visible image polygon and mask, presence). The static
geometry of a scene (ground, props, landmarks) is flattened once and cached on
the scene; each frame only the moving vehicles are appended.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from envs import kernel_threads, raster, raster_bands
from envs.appearance import Appearance, apply_appearance
from envs.camera import NEAR_M, Camera, CameraPose, Intrinsics
from envs.meshes import landmark_mesh
from envs.scene import Scene
from envs.scene_geometry import concat, flatten, mesh_part, static_geometry
from envs.spec import CameraSpec

FAR_M = 400.0
SKY_TOP = np.array([92, 140, 205], dtype=np.float64)
SKY_HORIZON = np.array([196, 212, 228], dtype=np.float64)
PRESENT_BOX_FRACTION = 0.5      # landmark 2D box at least half inside the image
PRESENT_MASK_FRACTION = 0.001   # region visible mask at least 0.1% of the image
MOVER_INSTANCE_BASE = 1000


@dataclass(frozen=True)
class Mover:
    """A moving (traffic) vehicle: drawn and in the instance buffer, not a landmark."""

    x: float
    y: float
    heading: float
    category: str = "car"
    color: str | None = "silver"


@dataclass
class LandmarkView:
    id: str
    category: str
    color: str | None
    side: str
    place: str
    instance_id: int
    box3d: dict
    box2d: list[float] | None        # x0, y0, x1, y1 (unclipped projection)
    fraction_in_image: float
    fraction_visible: float          # visible pixels / amodal pixels in the image
    visible_px: int
    distance_m: float                # from the camera, on the ground

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Needs:
    """The buffers a caller reads from a frame. Rows of `rows` (None: all)
    are rendered, depth and road only on those of `read_rows` too (None: all);
    buffers not asked for, and rows not rendered, hold stale values. Region
    masks are always exact (their rows are always rendered)."""

    rgb: bool = True
    depth: bool = True
    road: bool = True
    instance: bool = True           # also the landmarks' visible pixel counts and amodal areas
    rows: np.ndarray | None = None  # (H,) s > 0: render this row (s > 1: only its every s-th column from s // 2)
    read_rows: np.ndarray | None = None   # (H,) nonzero: depth and road are read on this row (None: every row)
    views: bool = True              # the landmark and region views (False: a frame read for its pixels only)


ALL = Needs()


@dataclass
class RegionView:
    index: int
    relation: str
    landmark_id: str
    world_polygon: np.ndarray        # (4, 2)
    image_polygon: np.ndarray        # (M, 2) amodal projection, near-clipped (may be empty)
    visible_px: int
    present: bool
    distance_m: float
    shape: tuple[int, int] = (0, 0)  # (H, W) of the frame
    crop_origin: tuple[int, int] = (0, 0)   # (row, col) of the crops in the frame
    crop_amodal: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool), repr=False)
    crop_visible: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool), repr=False)

    def _full(self, crop: np.ndarray) -> np.ndarray:
        m = np.zeros(self.shape, np.bool_)
        y, x = self.crop_origin
        m[y:y + crop.shape[0], x:x + crop.shape[1]] = crop
        return m

    @property
    def mask_amodal(self) -> np.ndarray:
        """(H, W) bool (a fresh array)."""
        return self._full(self.crop_amodal)

    @property
    def mask_visible(self) -> np.ndarray:
        """(H, W) bool: amodal & visible road (a fresh array)."""
        return self._full(self.crop_visible)

    def visible_polygons(self) -> list[np.ndarray]:
        """Outer contours of the visible mask as float pixel polygons (traced
        in the crop, whose edges are zero or the image's)."""
        if self.crop_visible.size == 0:
            return []
        y, x = self.crop_origin
        contours, _ = cv2.findContours(self.crop_visible.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE, offset=(x, y))
        return [c.reshape(-1, 2).astype(np.float64) + 0.5 for c in contours if len(c) >= 3]


@dataclass
class Frame:
    rgb: np.ndarray          # (H, W, 3) uint8
    depth: np.ndarray        # (H, W) float32 metres, inf for sky
    road: np.ndarray         # (H, W) bool, visible drivable surface
    instance: np.ndarray     # (H, W) int16: 0 background, landmark index + 1, movers >= 1000
    landmarks: list[LandmarkView]
    regions: list[RegionView]
    intrinsics: Intrinsics
    pose: CameraPose
    ego: tuple[float, float, float]
    _gt: np.ndarray | None = field(default=None, repr=False)

    @property
    def present_regions(self) -> list[RegionView]:
        return [r for r in self.regions if r.present]

    @property
    def frame_type(self) -> str:
        n = len(self.present_regions)
        return "no-target" if n == 0 else ("single-target" if n == 1 else "multi-target")

    @property
    def gt_mask(self) -> np.ndarray:
        """Union of the present regions' visible masks."""
        if self._gt is None:
            m = np.zeros(self.road.shape, dtype=bool)
            for r in self.present_regions:
                y, x = r.crop_origin
                h, w = r.crop_visible.shape
                m[y:y + h, x:x + w] |= r.crop_visible
            self._gt = m
        return self._gt


def merge_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rows asked for by either of two `Needs.rows`-style arrays: a row is
    whole (1) if either asks for it whole or they sample other columns, else
    the one grid both (or the one) ask for."""
    a, b = np.asarray(a, np.uint8), np.asarray(b, np.uint8)
    same = (a == b) | (b == 0)
    return np.where(same, a, np.where(a == 0, b, 1)).astype(np.uint8)


class Renderer:
    """Renders scenes through one camera configuration."""

    def __init__(self, camera: Camera | CameraSpec | None = None, reuse_buffers: bool = False,
                 appearance: Appearance | None = None):
        """With `reuse_buffers`, every frame's arrays live in the same buffers
        (the next render overwrites them): for loops that consume a frame
        before rendering the next one. It saves a fresh 14 MB per 1600x900
        frame, whose page faults cost about as much as the rendering.
        `appearance` (a scenario's `appearance:` block) shades the RGB from the
        depth and road buffers; the GT buffers are the same as by clear day."""
        self.camera = camera if isinstance(camera, Camera) else Camera(camera)
        self.appearance = None if appearance is None or appearance.is_clear_day else appearance
        self.reuse_buffers = reuse_buffers
        self._out = None
        H, W = self.camera.height, self.camera.width
        self._ids = np.empty((H, W), np.int32)
        self._invz = np.empty((H, W), np.float32)
        self._stamp = np.zeros((H, W), np.int16)
        t = np.linspace(0.0, 1.0, H)[:, None] ** 0.7
        self._sky = ((1 - t) * SKY_TOP + t * SKY_HORIZON).astype(np.uint8)

    def _outputs(self):
        if self.reuse_buffers and self._out is not None:
            return self._out
        H, W = self.camera.height, self.camera.width
        out = (np.empty((H, W, 3), np.uint8), np.zeros((H, W), np.float32),
               np.empty((H, W), np.bool_), np.empty((H, W), np.int16))
        if self.reuse_buffers:
            self._out = out
        return out

    def render(self, scene: Scene, ego: tuple[float, float, float], movers: list[Mover] = (),
               speed: float = 0.0, needs: Needs = ALL) -> Frame:
        """One frame; `needs` says which buffers (and rows) the caller reads."""
        cam = self.camera
        K = cam.K
        x, y, h = ego
        pose = cam.pose(x, y, h)
        geo = static_geometry(scene)
        if movers:
            parts = [mesh_part(landmark_mesh(m.category, m.color), m.x, m.y, m.heading, -1,
                                MOVER_INSTANCE_BASE + j) for j, m in enumerate(movers)]
            frame_geo = concat([geo, flatten(parts)])
            scolor, sinst, sroad, fsurf = frame_geo.surfaces()
        else:
            frame_geo = geo
            scolor, sinst, sroad, fsurf = geo.surfaces()
        verts, fptr, fflags, fobj = frame_geo.verts, frame_geo.fptr, frame_geo.fflags, frame_geo.fobj
        n_obj = len(scene.landmarks)
        amodal = np.zeros(max(n_obj, 1), np.int64)
        bbox = np.empty((max(n_obj, 1), 4))
        bbox[:, :2] = np.inf
        bbox[:, 2:] = -np.inf
        R = np.ascontiguousarray(pose.R)
        C = np.ascontiguousarray(pose.C)
        H, W = cam.height, cam.width
        polys = [self._region_polygon(r, R, C) for r in scene.regions] if needs.views else []
        if needs.rows is None:
            rows = np.ones(H, np.uint8)
        else:
            rows = np.asarray(needs.rows, dtype=np.uint8).copy()
            for poly in polys:                  # the region masks read the road on their rows
                raster_bands.polygon_rows(poly, H, rows)
        if needs.read_rows is None or (self.appearance is not None and needs.rgb):   # shading reads both
            read = rows
        else:                                   # depth and road on the rows read and the regions' rows only
            read = np.asarray(needs.read_rows, dtype=np.uint8).copy()
            for poly in polys:
                raster_bands.polygon_rows(poly, H, read)
            rows = merge_rows(rows, read)
        want_inst = bool(needs.instance and needs.rows is None)
        setup = raster_bands.setup_faces(verts, fptr, fflags, fobj, R, C, K.fx, K.fy, K.cx, K.cy, NEAR_M, FAR_M,
                                         W, H, bbox)
        rgb, depth, road, instance = self._outputs()
        # pieces of interleaved bands, each with its own pixel counts; a frame without RGB (the GT a
        # scorer or the oracle reads, on a few rows) is too little work to split
        k = kernel_threads.chunks() if needs.rgb else 1
        amodals = [amodal] + [np.zeros_like(amodal) for _ in range(k - 1)]
        countss = [np.zeros(MOVER_INSTANCE_BASE + len(movers) + 1, np.int64) for _ in range(k)]

        def bands(c: int, k: int) -> None:
            raster_bands.render_bands(rows, read, R, C, K.fx, K.fy, K.cx, K.cy, *setup, fsurf, fflags, fobj,
                                      self._ids, self._invz, self._stamp, amodals[c], scolor, sinst, sroad, self._sky,
                                      rgb, depth, road, instance, countss[c], want_inst and n_obj > 0,
                                      bool(needs.rgb), bool(needs.depth), True, want_inst, c, k)
        kernel_threads.split(bands, k)
        counts = countss[0]
        for c in range(1, k):
            amodal += amodals[c]
            counts += countss[c]
        if self.appearance is not None and needs.rgb:    # shading reads depth and road: whole rows when rgb is read
            seed = zlib.crc32(f"{x:.2f},{y:.2f},{h:.3f}".encode())      # rain streaks: per pose, so replays match
            rgb[:] = apply_appearance(rgb, depth, road, self.appearance, cam.spec.fov_deg, seed, x)
        if not needs.views:
            return Frame(rgb, depth, road, instance, [], [], K, pose, (x, y, h))
        landmarks = [self._landmark_view(lm, bbox[lm.index], int(amodal[lm.index]),
                                         int(counts[lm.instance_id]) if want_inst else -1, pose)
                     for lm in scene.landmarks]
        lm_by_id = {v.id: v for v in landmarks}
        regions = [self._region_view(r, poly, pose, road, lm_by_id[r.landmark_id])
                   for r, poly in zip(scene.regions, polys)]
        return Frame(rgb, depth, road, instance, landmarks, regions, K, pose, (x, y, h))

    def _landmark_view(self, lm, box, amodal_px, visible_px, pose) -> LandmarkView:
        W, H = self.camera.width, self.camera.height
        if np.isfinite(box).all() and box[2] > box[0] and box[3] > box[1]:
            area = (box[2] - box[0]) * (box[3] - box[1])
            ix = max(0.0, min(box[2], W) - max(box[0], 0.0))
            iy = max(0.0, min(box[3], H) - max(box[1], 0.0))
            frac_in = float(ix * iy / area)
            box2d = [float(v) for v in box]
        else:
            frac_in, box2d = 0.0, None
        if visible_px < 0:      # the instance buffer was not rendered
            frac_vis = float("nan")
        else:
            frac_vis = float(visible_px / amodal_px) if amodal_px > 0 else 0.0
        dist = float(np.hypot(lm.x - pose.C[0], lm.y - pose.C[1]))
        return LandmarkView(lm.id, lm.category, lm.color, lm.side, lm.place, lm.instance_id, lm.box3d(), box2d,
                            frac_in, min(frac_vis, 1.0), visible_px, dist)

    def _region_polygon(self, region, R, C) -> np.ndarray:
        K = self.camera.K
        world = np.column_stack([region.polygon, np.zeros(len(region.polygon))])
        return raster.clip_project(np.ascontiguousarray(world), R, C, K.fx, K.fy, K.cx, K.cy, NEAR_M)

    def _region_view(self, region, poly, pose, road, lm_view: LandmarkView) -> RegionView:
        if len(poly) >= 3:
            y0, x0, amodal, visible, vis_px = raster_bands.fill_region_crop(poly, road)
        else:
            y0, x0, amodal, visible, vis_px = 0, 0, np.zeros((0, 0), bool), np.zeros((0, 0), bool), 0
        present = (lm_view.fraction_in_image >= PRESENT_BOX_FRACTION
                   and vis_px >= PRESENT_MASK_FRACTION * road.size)
        c = region.center
        dist = float(np.hypot(c[0] - pose.C[0], c[1] - pose.C[1]))
        return RegionView(region.index, region.relation, region.landmark_id, region.polygon, poly, int(vis_px),
                          present, dist, road.shape, (int(y0), int(x0)), amodal, visible)
