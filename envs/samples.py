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
  exactly the intended targets (docs/camera.md) and every target landmark
  is clearly visible; otherwise it is drawn again.

So the instruction text plus the landmark table resolve (envs.instructions)
to exactly the sample's targets; tests check it.

This module holds the generator and the sample records; its parts live in
`envs.sample_layout` (footprint occupancy, view predictions before rendering,
landmark edits), `envs.sample_plans` (descriptors and a plan per sample type)
and `envs.fast_scene` (scenes and render geometry without re-validation).
"""
from __future__ import annotations

import math
import multiprocessing as mp
import sys
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Callable, Iterable, Iterator

import numpy as np

from envs.errors import InputError
from envs import fastrng, kernel_threads
from envs.camera import Camera, draw_camera
from envs.families import get_family
from envs.fast_scene import ego_start, fast_scene
from envs.instructions import attribute_differences, compose_instruction, matching_landmarks, parse_instruction
from envs.render import Renderer
from envs.scene_geometry import static_geometry
from envs.sample_layout import _clip_to_image, _Layout, _layout_placed, _signed_area2, _View
from envs.sample_plans import _PLANNERS
from envs.spec import CameraJitter, CameraSpec, EgoSpec, ScenarioSpec, TargetSpec
from envs.coco_masks import encode_segmentation, mask_box

SPLITS = ("train", "val", "test", "test-paraphrase")
SPLIT_CODES = {"train": 101, "val": 102, "test": 103, "test-paraphrase": 104}
SPLIT_PHRASING = {"train": "base", "val": "base", "test": "base", "test-paraphrase": "paraphrase"}
DEFAULT_SIZES = {"train": 14973, "val": 1413, "test": 758, "test-paraphrase": 758}   # GRiN-Drive


@lru_cache(maxsize=1)
def generator_fingerprint() -> str:
    """A hash of the generator's source (every module of `envs`, and the COCO
    mask encoder envs.coco_masks that writes the records): caches of
    generated samples (training stores) are keyed by it, so that editing the
    generator never silently reuses samples drawn by an older version."""
    import hashlib
    from pathlib import Path
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    h.update(Path(sys.modules[encode_segmentation.__module__].__file__).read_bytes())  # writes `segmentation`
    return h.hexdigest()[:12]


SAMPLE_TYPES = ("no-target", "single-target", "multi-target")
DEFAULT_MIX = {"no-target": 0.34, "single-target": 0.44, "multi-target": 0.22}  # ~2/3 with targets
FAMILY_MIX = {"curbside": 0.7, "parking": 0.3}
DEFAULT_CAMERA = CameraSpec(width=640, height=360)
MAX_ATTEMPTS = 300
EGO_SPEED = {"curbside": 8.0, "parking": 4.0}

_PHI = (math.sqrt(5.0) - 1.0) / 2.0

# a landmark is "clear" (good enough to be a target, or counted by an ordinal)
CLEAR_MIN_FRACTION_VISIBLE = 0.3
CLEAR_MIN_PIXELS = 1.5e-4   # of the image
# a landmark is "in view" (for the table and the distractor flag)
IN_VIEW_MIN_PIXELS = 5e-5
MIN_REGION_SIDE_PX = 3      # a target's visible mask is at least this wide and tall


class GenerationError(InputError):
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
            raise InputError(f"unknown sample type {k!r} in the mix; allowed: {', '.join(SAMPLE_TYPES)}")
        v = float(v)
        if not (0.0 <= v <= 1.0) or not math.isfinite(v):
            raise InputError(f"mix share {k}={v:g} is out of range; allowed: 0 to 1")
        out[k] = v
    total = sum(out.values())
    if abs(total - 1.0) > 1e-6:
        raise InputError(f"mix shares sum to {total:g}; they must sum to 1")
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
        main = cv2.approxPolyDP(contours[0], 1.0, True).reshape(-1, 2).astype(np.float64) + 0.5
        if len(main) < 3:
            main = contours[0].reshape(-1, 2).astype(np.float64) + 0.5
    else:
        main = np.zeros((0, 2))
    visible = region.mask_visible
    return {
        "relation": region.relation,
        "landmark_id": region.landmark_id,
        "polygon": _poly_list(clockwise_from_top_left(main)),
        "segmentation": encode_segmentation(visible),     # exact pixel set: pixel-boundary polygons or RLE
        "amodal_polygon": _poly_list(clockwise_from_top_left(amodal)),
        "area": int(np.count_nonzero(visible)),
        "bbox": mask_box(visible),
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
    """The scenario in scenario-file form (docs/scenarios.md), defaults left out."""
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
    keys = ("width", "height", "fov_deg", "mount_height_m", "pitch_deg", "roll_deg", "yaw_deg", "forward_offset_m")
    cam = {k: getattr(spec.camera, k) for k in keys if getattr(spec.camera, k) != getattr(default, k)}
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
            get_family(f)
        self.renderer = Renderer(self.camera, reuse_buffers=True)
        self.attempts = 0      # total attempts (for diagnostics)

    def sample(self, split: str, index: int, seed: int = 0, family: str | None = None,
               kind: str | None = None, copy: bool = True, jitter: CameraJitter | None = None) -> Sample:
        """Sample `index` of `split`. With `copy=False` the arrays live in the
        renderer's buffers and the next sample overwrites them. `jitter`: the
        same scene rendered again through a camera drawn within these ranges
        from the sample's scenario seed (its GT from that render: a target may
        leave the view, and the type follows)."""
        if split not in SPLIT_CODES:
            raise InputError(f"unknown split {split!r}; allowed: {', '.join(SPLITS)}")
        if index < 0:
            raise InputError(f"sample index {index} must be >= 0")
        rng = np.random.default_rng([int(seed), SPLIT_CODES[split], int(index)])
        kind = kind or sample_type(index, self.mix)
        family = family or fastrng.weighted_key(rng, self.family_mix)
        for _ in range(MAX_ATTEMPTS):
            self.attempts += 1
            out = self._attempt(rng, split, index, seed, family, kind, copy, jitter)
            if out is not None:
                return out
        raise GenerationError(f"no valid {kind} {family} sample for {split} #{index} after {MAX_ATTEMPTS} attempts "
                              f"at {self.camera.width}x{self.camera.height} (is the resolution too small?)")

    def _attempt(self, rng, split, index, seed, family, kind, copy, jitter=None) -> Sample | None:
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
        static_geometry(scene)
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
        if jitter is not None:      # the accepted scene, seen through the drawn camera
            spec = replace(spec, camera=draw_camera(self.camera_spec, jitter, spec.seed))
            frame = Renderer(spec.camera).render(scene, scene.ego_start)
        return self._finish(sid, split, index, seed, spec, lay, frame, plan, ins, target_ids, copy,
                            strict=jitter is None)

    def _finish(self, sid, split, index, seed, spec, lay, frame, plan, ins, target_ids, copy,
                strict: bool = True) -> Sample | None:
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
        targets = [_target_record(r, views[r.landmark_id], W, H) for r in frame.regions if r.present]
        if strict and any(t["bbox"][2] < MIN_REGION_SIDE_PX or t["bbox"][3] < MIN_REGION_SIDE_PX for t in targets):
            return None    # a sliver: present by the 0.1 % rule but no usable target (low resolutions)
        rec = {
            "sample_id": sid, "split": split, "index": int(index), "seed": int(seed), "family": spec.family,
            "type": frame.frame_type, "no_target_kind": plan.no_target_kind, "instruction": ins.text,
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
                    mix: dict[str, float] | None = None, family_mix: dict[str, float] | None = None,
                    jitter: CameraJitter | None = None) -> Sample:
    """Sample `index` of `split` (deterministic per split, seed, index and
    camera). `family` None draws it from `family_mix` (curbside 70 %);
    `jitter`: rendered through a camera drawn per sample (SampleGenerator.sample)."""
    gen = _generator(camera or DEFAULT_CAMERA, *_key(mix, family_mix))
    return gen.sample(split, index, seed, family, jitter=jitter)


# ---------------------------------------------------------------------------
# many samples, optionally on several processes (order kept)
# ---------------------------------------------------------------------------

def _init_worker() -> None:
    """Forked workers must not touch OpenCV: if the parent ran a parallel OpenCV
    call, its thread pool's locks are copied half-held and any cv2 call in the
    child (even cv2.setNumThreads) deadlocks. Generation and the PNG writer
    (sim_eval.png) use numpy, numba and ISA-L only. Each worker renders in one
    thread: the workers are the parallelism."""
    kernel_threads.set_threads(1)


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
    split, index, seed, camera, mix, family_mix, jitter = args
    return generate_sample(None, split, index, seed, camera, mix, family_mix, jitter)


def generate_split(split: str, n: int, seed: int = 0, camera: CameraSpec | None = None,
                   mix: dict[str, float] | None = None, workers: int = 1, start: int = 0,
                   family_mix: dict[str, float] | None = None, jitter: CameraJitter | None = None) -> Iterator[Sample]:
    """Samples start .. start+n-1 of a split, in index order."""
    if split not in SPLIT_CODES:
        raise InputError(f"unknown split {split!r}; allowed: {', '.join(SPLITS)}")
    if n <= 0:
        raise InputError(f"n={n}: must be a positive integer")
    mix = check_mix(mix)
    camera = camera or DEFAULT_CAMERA
    jobs = ((split, i, seed, camera, mix, family_mix, jitter) for i in range(start, start + n))
    yield from ordered_map(_sample_job, jobs, workers)
