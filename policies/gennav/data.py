"""Preprocessing shared by training and inference, and the compact on-disk
training store.

Per frame (`preprocess`): the global image resized to `input_size`; the
pseudo-depth (log depth, 0 near .. 1 far, sky 1) as a map and as an overlay
on the image (turbo colour map, 50/50: what the paper feeds f_depth); the road
mask as a fraction per pixel; the LDPM patches cut from the full frame.
`sim-noisy` sources degrade the simulator's buffers (depth: multiplicative
log-normal noise and blur; road: random erosion/dilation and speckle) with a
seeded generator.

The store (`build_store`) keeps only these model-resolution arrays (uint8
memmaps) plus targets: type, vertex targets (`n_slots` x `n_vertices`
normalised, clockwise from the top-left; from each target's amodal polygon,
the projected ground rectangle clipped to the image), target counts, nearest
target distance, a 160x90 GT mask for validation msIoU, and the instruction.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from envs.errors import InputError
from policies.gennav.config import ModelConfig
from policies.gennav.ldpm import crop_patches

TYPES = ("no-target", "single-target", "multi-target")
VAL_MASK_SIZE = (160, 90)
FAR_M = 150.0


def pseudo_depth(depth: np.ndarray) -> np.ndarray:
    """float32 metres (inf sky) -> uint8, 0 near .. 255 far (log scale up to 150 m)."""
    d = np.asarray(depth, np.float32)
    d = np.where(np.isfinite(d), d, FAR_M)
    v = np.log1p(np.clip(d, 0, FAR_M)) / math.log1p(FAR_M)
    return (np.clip(v, 0, 1) * 255).astype(np.uint8)


def overlay_depth(img: np.ndarray, pd: np.ndarray) -> np.ndarray:
    cm = cv2.applyColorMap(255 - pd, cv2.COLORMAP_TURBO)[..., ::-1]
    return ((img.astype(np.uint16) + cm.astype(np.uint16)) // 2).astype(np.uint8)


def degrade_depth(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    d = np.asarray(depth, np.float32).copy()
    fin = np.isfinite(d)
    d[fin] *= np.exp(rng.normal(0, 0.08, size=int(fin.sum()))).astype(np.float32)
    d[fin] = cv2.GaussianBlur(np.where(fin, d, FAR_M).astype(np.float32), (5, 5), 0)[fin]
    return d


def degrade_road(road: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    r = np.asarray(road, np.uint8)
    k = np.ones((3, 3), np.uint8)
    it = int(rng.integers(1, 3))
    r = cv2.erode(r, k, iterations=it) if rng.random() < 0.5 else cv2.dilate(r, k, iterations=it)
    flip = rng.random(r.shape) < 0.01
    return np.where(flip, 1 - r, r).astype(bool)


@dataclass
class Prepped:
    image: np.ndarray            # (h, w, 3) uint8
    depth: np.ndarray | None     # (h, w) uint8 pseudo depth
    road: np.ndarray | None      # (h, w) uint8 0..255
    patches: np.ndarray | None   # (K, ph, pw, 3) uint8


def preprocess(cfg: ModelConfig, rgb: np.ndarray, depth: np.ndarray | None, road: np.ndarray | None,
               rects: np.ndarray | None, rng: np.random.Generator | None = None) -> Prepped:
    size = tuple(cfg.input_size)
    img = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    pd = rd = None
    if cfg.depth_on:
        if depth is None:
            raise InputError("this GENNAV configuration needs a depth map (depth_source != none)")
        if cfg.depth_source == "sim-noisy":
            depth = degrade_depth(depth, rng or np.random.default_rng(0))
        pd = cv2.resize(pseudo_depth(depth), size, interpolation=cv2.INTER_AREA)
    if cfg.road_on:
        if road is None:
            raise InputError("this GENNAV configuration needs a road mask (road_source != none)")
        if cfg.road_source == "sim-noisy":
            road = degrade_road(road, rng or np.random.default_rng(0))
        rd = cv2.resize(np.asarray(road, np.uint8) * 255, size, interpolation=cv2.INTER_AREA)
    patches = None
    if cfg.ldpm.enabled:
        src = rgb
        sw = cfg.ldpm.source_width
        if rgb.shape[1] > sw * 1.25:   # crop from a frame near source_width (cost)
            src = cv2.resize(rgb, (sw, int(round(rgb.shape[0] * sw / rgb.shape[1]))), interpolation=cv2.INTER_AREA)
        patches = crop_patches(src, rects, tuple(cfg.ldpm.patch_size))
    return Prepped(img, pd, rd, patches)


def to_batch(cfg: ModelConfig, items: list[Prepped]) -> dict:
    """Stack preprocessed frames into model tensors (floats in [0, 1])."""
    import torch

    def t(a):
        return torch.from_numpy(np.ascontiguousarray(a))
    out = {"image": t(np.stack([p.image for p in items])).permute(0, 3, 1, 2).float().div_(255)}
    if cfg.depth_on:
        pd = np.stack([p.depth for p in items])
        if cfg.depth_encoder == "overlay":
            ov = np.stack([overlay_depth(p.image, p.depth) for p in items])
            out["overlay"] = t(ov).permute(0, 3, 1, 2).float().div_(255)
        else:
            out["depth"] = 1 - t(pd)[:, None].float().div_(255)
    if cfg.road_on:
        out["road"] = t(np.stack([p.road for p in items]))[:, None].float().div_(255)
    if cfg.ldpm.enabled:
        out["patches"] = t(np.stack([p.patches for p in items])).permute(0, 1, 4, 2, 3).float().div_(255)
    return out


# -- targets ---------------------------------------------------------------
def clockwise_from_top_left(poly: np.ndarray) -> np.ndarray:
    p = np.asarray(poly, np.float64).reshape(-1, 2)
    if len(p) < 3:
        return p
    x, y = p[:, 0], p[:, 1]
    if float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) < 0:
        p = p[::-1]
    k = min(range(len(p)), key=lambda i: (p[i, 0] + p[i, 1], p[i, 1]))
    return np.roll(p, -k, axis=0)


def to_n_vertices(poly: np.ndarray, n: int) -> np.ndarray:
    """A polygon reduced/resampled to exactly n vertices, clockwise from the top-left."""
    p = np.asarray(poly, np.float64).reshape(-1, 2)
    if len(p) == 0:
        return np.zeros((n, 2))
    if len(p) > n:
        peri = cv2.arcLength(p.astype(np.float32), True)
        q = p
        for eps in np.linspace(0.005, 0.2, 40) * peri:
            q = cv2.approxPolyDP(p.astype(np.float32), float(eps), True).reshape(-1, 2).astype(np.float64)
            if len(q) <= n:
                break
        if len(q) > n or len(q) < 3:
            q = cv2.boxPoints(cv2.minAreaRect(p.astype(np.float32))).astype(np.float64)
        p = q
    if len(p) < n:   # insert midpoints on the longest edges
        p = list(p)
        while len(p) < n:
            a = np.array(p)
            e = np.linalg.norm(np.roll(a, -1, 0) - a, axis=1)
            i = int(np.argmax(e))
            p.insert(i + 1, (a[i] + a[(i + 1) % len(a)]) / 2)
        p = np.array(p)
    return clockwise_from_top_left(p)


def targets_of(annotation: dict, n_slots: int, n_vertices: int, use_amodal: bool = True):
    W, H = annotation["width"], annotation["height"]
    tg = sorted(annotation.get("targets", []), key=lambda t: -t.get("area", 0))[:n_slots]
    verts = np.zeros((n_slots, n_vertices, 2), np.float32)
    for i, t in enumerate(tg):
        poly = np.asarray(t["amodal_polygon"] if use_amodal and t.get("amodal_polygon") else t["polygon"], np.float64)
        v = to_n_vertices(poly, n_vertices) / np.array([W, H])
        verts[i] = v
    # a stable slot-free order: left to right by centroid (the loss matches anyway)
    k = len(tg)
    if k > 1:
        order = np.argsort(verts[:k, :, 0].mean(1))
        verts[:k] = verts[:k][order]
    dists = [t.get("landmark_distance_m", t.get("distance_m")) for t in annotation.get("targets", [])]
    dist = float(min(dists)) if dists else float("nan")
    return TYPES.index(annotation["type"]), verts, k, dist


def landmark_boxes(annotation: dict) -> list[list[float]]:
    W, H = annotation["width"], annotation["height"]
    out = []
    for lm in annotation.get("landmarks", []):
        b = lm.get("box2d")
        if b and lm.get("in_view"):
            out.append([b[0] / W, b[1] / H, b[2] / W, b[3] / H])
    return out


# -- the store ---------------------------------------------------------------
class Store:
    """Memmapped arrays of one split (see module docstring)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        meta = json.loads((self.root / "meta.json").read_text())
        self.meta = meta
        self.n = meta["n"]
        self.arrays = {}
        for name, (shape, dtype) in meta["arrays"].items():
            self.arrays[name] = np.lib.format.open_memmap(self.root / f"{name}.npy", mode="r")
        self.instructions = json.loads((self.root / "instructions.json").read_text())
        self.ids = json.loads((self.root / "ids.json").read_text())

    def __getitem__(self, name):
        return self.arrays[name]


def build_store(root: str | Path, samples, n: int, cfg: ModelConfig, rects: np.ndarray, seed: int = 0,
                progress: bool = True) -> Store:
    """Write `n` samples (an iterable of envs.samples.Sample or dicts with rgb, depth,
    road, gt_mask, annotation) to `root`."""
    from tqdm import tqdm
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    w, h = cfg.input_size
    K = cfg.ldpm.n_patches
    pw, ph = cfg.ldpm.patch_size
    S, nv = cfg.n_slots, cfg.n_vertices
    mw, mh = VAL_MASK_SIZE
    spec = {
        "image": ((n, h, w, 3), "uint8"), "depth": ((n, h, w), "uint8"), "road": ((n, h, w), "uint8"),
        "patches": ((n, K, ph, pw, 3), "uint8"), "verts": ((n, S, nv, 2), "float32"),
        "n_targets": ((n,), "int8"), "type": ((n,), "int8"), "distance": ((n,), "float32"),
        "gt_small": ((n, mh, mw), "bool"),
    }
    arr = {k: np.lib.format.open_memmap(root / f"{k}.npy", mode="w+", dtype=dt, shape=shp)
           for k, (shp, dt) in spec.items()}
    ins, ids, annots = [], [], []
    full = cfg.__class__(**{**cfg.__dict__, "depth_source": "sim", "road_source": "sim", "use_depth": True,
                            "use_road": True})
    t0 = time.time()
    bar = tqdm(total=n, disable=not progress, desc=f"store {root.name}", unit="sample", dynamic_ncols=True)
    i = 0
    for s in samples:
        if i >= n:
            break
        g = (lambda k: getattr(s, k)) if not isinstance(s, dict) else s.__getitem__
        ann = g("annotation")
        p = preprocess(full, g("rgb"), g("depth"), g("road"), rects)
        arr["image"][i], arr["depth"][i], arr["road"][i] = p.image, p.depth, p.road
        arr["patches"][i] = p.patches
        ty, verts, k, dist = targets_of(ann, S, nv)
        arr["type"][i], arr["verts"][i], arr["n_targets"][i], arr["distance"][i] = ty, verts, k, dist
        arr["gt_small"][i] = cv2.resize(np.asarray(g("gt_mask"), np.uint8), (mw, mh),
                                        interpolation=cv2.INTER_NEAREST).astype(bool)
        ins.append(ann["instruction"])
        ids.append(ann.get("sample_id", str(i)))
        annots.append({k: ann.get(k) for k in ("sample_id", "type", "family", "no_target_kind", "relation",
                                                "distractor", "template", "phrasing")}
                      | {"boxes": landmark_boxes(ann), "n_targets_total": len(ann.get("targets", []))})
        i += 1
        bar.update(1)
    bar.close()
    if i < n:
        raise ValueError(f"only {i} samples for a store of {n}")
    for a in arr.values():
        a.flush()
    (root / "instructions.json").write_text(json.dumps(ins))
    (root / "ids.json").write_text(json.dumps(ids))
    (root / "annotations.json").write_text(json.dumps(annots))
    meta = {"n": n, "arrays": {k: [list(shp), dt] for k, (shp, dt) in spec.items()},
            "input_size": [w, h], "patch_size": [pw, ph], "n_patches": K, "rects": np.asarray(rects).tolist(),
            "n_slots": S, "n_vertices": nv, "seconds": time.time() - t0, "seed": seed}
    (root / "meta.json").write_text(json.dumps(meta))
    return Store(root)


def fit_rects_from_samples(samples, cfg: ModelConfig) -> np.ndarray:
    from policies.gennav.ldpm import fit_patches
    boxes = [b for s in samples for b in landmark_boxes(s.annotation if not isinstance(s, dict) else s["annotation"])]
    pw, ph = cfg.ldpm.patch_size
    W, H = (samples[0].rgb.shape[1], samples[0].rgb.shape[0]) if samples else (16, 9)
    return fit_patches(np.array(boxes), cfg.ldpm.n_patches, pw / ph, image_aspect=W / H)


def prepare_split_stores(out: str | Path, cfg: ModelConfig, splits: dict[str, int], seed: int = 0,
                         workers: int = 2, fit_n: int = 2000, rects: np.ndarray | None = None,
                         progress: bool = True, transforms: dict | None = None) -> dict[str, Store]:
    """Generate the GRiN-Sim splits with envs.samples and write one store per split.
    LDPM rectangles are fitted on the first `fit_n` training samples' landmark boxes.
    `transforms`: per split, a function from the sample iterator to the one stored
    (e.g. stress augmentation of the RGB)."""
    import itertools
    from envs.samples import generate_split
    out = Path(out)
    stores = {}
    for split, n in splits.items():
        gen = generate_split(split, n, seed=seed, workers=workers)
        if transforms and split in transforms:
            gen = transforms[split](gen)
        if rects is None:
            if split != "train":
                raise InputError("LDPM rectangles need the train split first")
            head = list(itertools.islice(gen, min(fit_n, n)))
            rects = fit_rects_from_samples(head, cfg)
            gen = itertools.chain(head, gen)
        stores[split] = build_store(out / split, gen, n, cfg, rects, seed, progress)
    return stores
