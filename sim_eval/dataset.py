"""GRiN-Sim: export, loading, in-memory generation and statistics of the
benchmark made by `envs.samples`.

Exported directory (`sim-eval dataset --split S --n N --seed K --out DIR`)::

    DIR/annotations.json        COCO-style, described below
    DIR/README.md               this format, for whoever finds the directory
    DIR/images/<sample_id>.png  H x W RGB, 8-bit PNG (lossless)
    DIR/depth/<sample_id>.png   16-bit PNG, z-depth in centimetres; 0 = sky; saturates at 655.35 m
    DIR/road/<sample_id>.png    1-bit PNG, visible drivable surface
    DIR/gt/<sample_id>.png      1-bit PNG, union of the target regions' visible masks

`annotations.json` (keys sorted, no timestamps: the same arguments give
byte-identical files, whatever the number of workers)::

    info:        {format: "grin-sim", format_version, split, n, seed, start, width, height,
                  mix, family_mix, phrasing, description}
    categories:  [{id: 1, name: "target_region", supercategory: "navigable_region"}]
    images:      one per sample, COCO image fields plus the sample:
        id (int, the sample index), sample_id ("test-000012"), file_name, depth_file, road_file,
        gt_file, width, height, split, index, seed, family (curbside | parking),
        type (no-target | single-target | multi-target), no_target_kind (absent_color |
        absent_category | wrong_side | absent_ordinal | null), instruction, phrasing
        (base | paraphrase), template, verb, relation, relation_phrase, descriptor
        {category, color, side, place, ordinal}, distractor (bool: an in-view landmark differs
        from the descriptor in exactly one attribute), distractor_attributes, distractor_ids,
        intrinsics (3x3), camera_pose {R (world->camera rows: right, down, forward), C (m)},
        ego [x, y, heading], landmarks (the landmark table, below), scenario (the scenario in
        scenario-file form: load it with envs.config.from_dict(ScenarioSpec, ...) to drive
        the same scene closed-loop)
    annotations: one per target region (none for no-target samples):
        id, image_id, category_id 1, iscrowd 0, relation, landmark_id,
        segmentation    the region's visible pixel set, exactly as COCO tools read it
                        (pycocotools' annToMask gives back these pixels of gt_file):
                        - no hole: COCO polygons [[x1, y1, x2, y2, ...], ...], one per
                          4-connected piece, traced along pixel boundaries (integer corners;
                          pixel (col c, row r) is the square [c, c+1] x [r, r+1]), clockwise
                          on screen from the top-left corner, largest piece first;
                        - with a hole (COCO unions an annotation's polygons, so they cannot
                          cut one): compressed COCO RLE {size: [H, W], counts: "..."},
                          column-major runs as pycocotools.mask.encode writes them
        area            that set's pixel count; bbox [x, y, w, h] its box (COCO: x, y the
                        first column and row of the set, w, h its width and height in pixels)
                        The union of an image's segmentations is its gt_file exactly (the
                        export checks itself; `sim-eval dataset check DIR` re-checks with
                        pycocotools). Decoding without pycocotools: envs.coco_masks.
        polygon [[x, y], ...]  sim-eval's outline of the largest visible part, through the
                               centres of its boundary pixels, simplified to 1 px (a shape
                               summary, not the pixel set), clockwise from the top-left vertex
        amodal_polygon         geometry, not a pixel set: the whole region projected and
                               clipped to the image (float vertices, occlusion ignored)
        world_polygon (m, ground), distance_m (camera to region centre), landmark_distance_m

    landmark table rows: id, category, color, side, place (lane | curb | sidewalk | bay),
        x, y, heading (world), distance_m, box2d [x0, y0, x1, y1] clipped to the image (or
        null), fraction_in_image, fraction_visible, visible_px, in_view, target

Pixel coordinates are (x = column, y = row), origin top-left, pixel centres
at +0.5. The instruction plus the landmark table resolve to exactly the
targets: `envs.instructions.parse_instruction` + `matching_landmarks`.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from envs.errors import InputError
from envs import samples as _samples
from envs.samples import (DEFAULT_SIZES, FAMILY_MIX, SPLIT_PHRASING, SPLITS, Sample, check_mix, ordered_map)
from envs.spec import CameraSpec

FORMAT = "grin-sim"
FORMAT_VERSION = 2          # 2: exact COCO segmentation (pixel-boundary polygons / RLE)
READABLE_VERSIONS = (1, 2)  # the loader reads PNG masks and polygons, unchanged since 1
ANNOTATIONS = "annotations.json"
DEFAULT_RESOLUTION = (640, 360)
SUBDIRS = {"image": "images", "depth": "depth", "road": "road", "gt_mask": "gt"}
DEPTH_MAX_M = 655.35          # 16-bit centimetres
DISTANCE_BINS_M = tuple(range(0, 55, 5))
ITEM_FIELDS = ("image", "depth", "road", "gt_mask")


class DatasetError(InputError):
    """A bad dataset request or directory (one-line message)."""


# ---------------------------------------------------------------------------
# argument helpers
# ---------------------------------------------------------------------------

def parse_resolution(text: str | tuple | list | None) -> tuple[int, int]:
    """'640x360' -> (640, 360); range-checked like CameraSpec."""
    if text is None:
        return DEFAULT_RESOLUTION
    if isinstance(text, (tuple, list)):
        w, h = (int(v) for v in text)
    else:
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
        if not m:
            raise DatasetError(f"--resolution {text!r}: expected WIDTHxHEIGHT, e.g. 640x360")
        w, h = int(m.group(1)), int(m.group(2))
    if not (32 <= w <= 4096 and 32 <= h <= 4096):
        raise DatasetError(f"--resolution {w}x{h}: width and height must be 32 to 4096")
    return w, h


def parse_mix(text: str | dict | None) -> dict[str, float]:
    """'no-target=0.3,single-target=0.5,multi-target=0.2' (or JSON, or a dict)."""
    if text is None:
        return check_mix(None)
    if isinstance(text, dict):
        mix = text
    else:
        s = str(text).strip()
        try:
            if s.startswith("{"):
                mix = json.loads(s)
            else:
                mix = {}
                for part in filter(None, (p.strip() for p in s.split(","))):
                    key, _, value = part.partition("=")
                    if not _:
                        raise ValueError(part)
                    mix[key.strip()] = float(value)
        except ValueError:
            raise DatasetError(f"--mix {text!r}: expected TYPE=SHARE,... e.g. "
                               "no-target=0.34,single-target=0.44,multi-target=0.22") from None
    try:
        return check_mix(mix)
    except ValueError as exc:
        raise DatasetError(f"--mix: {exc}") from None


def _check_split(split: str) -> str:
    if split not in SPLITS:
        raise DatasetError(f"unknown split {split!r}; allowed: {', '.join(SPLITS)}")
    return split


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise DatasetError(f"--n {n}: must be a positive integer")
    return int(n)


def _camera(resolution) -> CameraSpec:
    w, h = parse_resolution(resolution)
    return replace(_samples.DEFAULT_CAMERA, width=w, height=h)


# ---------------------------------------------------------------------------
# encoding
# ---------------------------------------------------------------------------

def _cv2():
    import cv2
    return cv2


def encode_depth_cm(depth: np.ndarray) -> np.ndarray:
    """float32 metres (inf = sky) -> uint16 centimetres: 0 = sky, depths
    clamp to 1 cm .. 655.35 m (the far terrain near the horizon saturates)."""
    out = np.empty(depth.shape, np.uint16)
    _depth_cm_kernel()(np.ascontiguousarray(depth, dtype=np.float32).reshape(-1), out.reshape(-1))
    return out


_KERNEL = None


def _depth_cm_kernel():
    global _KERNEL
    if _KERNEL is None:
        from numba import njit

        @njit(cache=True, nogil=True)
        def kernel(src, dst):
            for i in range(src.shape[0]):
                d = src[i]
                if d == np.inf:
                    dst[i] = 0
                elif d >= DEPTH_MAX_M:
                    dst[i] = 65535
                else:
                    v = int(d * 100.0 + 0.5)
                    dst[i] = v if v >= 1 else 1
        _KERNEL = kernel
    return _KERNEL


def decode_depth_cm(cm: np.ndarray) -> np.ndarray:
    d = cm.astype(np.float32) / 100.0
    d[cm == 0] = np.inf
    return d


def _encode(cv2, kind: str, arr: np.ndarray) -> bytes:
    """PNG bytes of one sample buffer (sim_eval.png: plain PNGs, fast deflate)."""
    from sim_eval import png
    if kind == "image":
        return png.encode_rgb(arr)
    if kind == "depth":
        return png.encode_gray16(encode_depth_cm(arr))
    return png.encode_mask(arr)      # 1-bit masks


def _files(sample_id: str) -> dict[str, str]:
    return {k: f"{sub}/{sample_id}.png" for k, sub in SUBDIRS.items()}


def _write_sample(root: Path, s: Sample) -> dict:
    cv2 = _cv2()
    files = _files(s.id)
    for kind, arr in (("image", s.rgb), ("depth", s.depth), ("road", s.road), ("gt_mask", s.gt_mask)):
        (root / files[kind]).write_bytes(_encode(cv2, kind, arr))
    return s.annotation


def _export_job(args) -> dict:
    split, index, seed, camera, mix, family_mix, root = args
    gen = _samples._generator(camera, *_samples._key(mix, family_mix))
    s = gen.sample(split, index, seed, copy=False)
    return _write_sample(Path(root), s)


# ---------------------------------------------------------------------------
# COCO assembly
# ---------------------------------------------------------------------------

def to_coco(records: list[dict], info: dict) -> dict:
    images, annotations = [], []
    ann_id = 1
    for rec in records:
        files = _files(rec["sample_id"])
        img = {k: v for k, v in rec.items() if k != "targets"}
        img.update(id=int(rec["index"]), file_name=files["image"], depth_file=files["depth"],
                   road_file=files["road"], gt_file=files["gt_mask"])
        images.append(img)
        for t in rec["targets"]:
            annotations.append({**t, "id": ann_id, "image_id": int(rec["index"]), "category_id": 1, "iscrowd": 0})
            ann_id += 1
    return {"info": info, "licenses": [],
            "categories": [{"id": 1, "name": "target_region", "supercategory": "navigable_region"}],
            "images": images, "annotations": annotations}


def _dumps(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False) + "\n"


def _readme(info: dict) -> str:
    head = (f"# GRiN-Sim {info['split']} split\n\n"
            f"{info['n']} samples, seed {info['seed']}, {info['width']}x{info['height']}, phrasing "
            f"{info['phrasing']}; made by `sim-eval dataset` (format {FORMAT} v{FORMAT_VERSION}).\n\n")
    body = "Exported directory" + (__doc__ or "").split("Exported directory", 1)[1]
    tail = ("\nRead it with `sim_eval.dataset.load_dataset(DIR)` (masks from the PNGs) or any COCO reader "
            "(`pycocotools.coco.COCO('DIR/annotations.json')`); `sim-eval dataset check DIR` checks that they agree.\n")
    return head + body.replace("::\n", ":\n") + tail


# ---------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------

def _prepare_out(out: str | Path, overwrite: bool) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise DatasetError(f"--out {out}: exists and is not empty; pass --overwrite to replace it")
        if not (out / ANNOTATIONS).is_file():
            raise DatasetError(f"--out {out}: is not empty and holds no {ANNOTATIONS}; refusing to overwrite it")
    parent = out.absolute().parent
    if not parent.is_dir():
        raise DatasetError(f"--out {out}: parent directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise DatasetError(f"--out {out}: parent directory {parent} is not writable")
    return out


def _make_tmp(out: Path) -> Path:
    """A temporary sibling of `out` with the sample subdirectories."""
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.absolute().parent))
    except OSError as exc:
        raise DatasetError(f"--out {out}: cannot create a directory beside it ({exc.strerror or exc})") from None
    for sub in SUBDIRS.values():
        (tmp / sub).mkdir()
    return tmp


def _export_info(split: str, n: int, seed: int, start: int, camera, mix, family_mix) -> dict:
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "split": split, "n": n, "seed": int(seed),
            "start": int(start), "width": camera.width, "height": camera.height, "mix": mix,
            "family_mix": family_mix, "phrasing": SPLIT_PHRASING[split],
            "description": "GRiN-Sim: simulated GRiN-Drive-style GRNR benchmark (sim-eval)"}


def _publish(tmp: Path, out: Path, records: list[dict], info: dict) -> dict:
    """Write the annotations and README into `tmp`, check them against the gt
    PNGs (sim-eval's own COCO decoder), then swap `tmp` in as `out`. Returns
    the check's figures; a failed check raises and leaves `out` untouched."""
    text = _dumps(to_coco(records, info))
    (tmp / ANNOTATIONS).write_text(text)
    (tmp / "README.md").write_text(_readme(info))
    check = _self_check(tmp, json.loads(text))
    if out.exists():
        old = out.absolute().parent / f".{out.name}.old-{os.getpid()}"
        os.rename(out, old)
        os.rename(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, out)
    return check


def _self_check(root: Path, coco: dict) -> dict:
    """Every annotation decoded (numpy only) and compared with its gt PNG."""
    from sim_eval.coco_check import check_export
    res = check_export(root, decoder="sim-eval", coco=coco)
    if not res.ok:
        raise DatasetError(f"export self-check failed, {len(res.problems)} problem(s); first: {res.problems[0]}")
    return {"problems": 0, "annotations": res.annotations, "ms_per_sample": round(res.ms_per_image, 3)}


def _export_summary(out: Path, split: str, n: int, seed: int, camera, records: list[dict], t0: float,
                    check: dict | None = None) -> dict:
    seconds = time.perf_counter() - t0
    types = Counter(r["type"] for r in records)
    return {"out": str(out), "split": split, "n": n, "seed": int(seed), "width": camera.width,
            "height": camera.height, "types": dict(sorted(types.items())), "seconds": round(seconds, 3),
            "samples_per_s": round(n / seconds, 1) if seconds > 0 else None, "check": check}


def export_dataset(out: str | Path, split: str, n: int | None = None, seed: int = 0, resolution=None,
                   mix=None, workers: int = 1, overwrite: bool = False, quiet: bool = True,
                   start: int = 0, family_mix: dict[str, float] | None = None) -> dict:
    """Generate samples start..start+n-1 of `split` and write them to `out`.

    Everything is written to a temporary sibling directory which is renamed
    to `out` at the end; on any error (or Ctrl-C) it is removed, so `out` is
    either the complete dataset or untouched. Returns a small summary."""
    split = _check_split(split)
    n = _check_n(DEFAULT_SIZES[split] if n is None else n)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise DatasetError(f"--workers {workers}: must be a positive integer")
    camera = _camera(resolution)
    mix = parse_mix(mix)
    family_mix = dict(family_mix or FAMILY_MIX)
    out = _prepare_out(out, overwrite)
    t0 = time.perf_counter()
    tmp = _make_tmp(out)
    try:
        jobs = ((split, i, int(seed), camera, mix, family_mix, str(tmp)) for i in range(start, start + n))
        it = ordered_map(_export_job, jobs, workers, chunksize=8)
        if not quiet:
            from tqdm import tqdm
            it = tqdm(it, total=n, desc=f"dataset {split}", unit="sample", dynamic_ncols=True)
        records = list(it)
        check = _publish(tmp, out, records, _export_info(split, n, seed, start, camera, mix, family_mix))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return _export_summary(out, split, n, seed, camera, records, t0, check)


# ---------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------

def _item(rec: dict, arrays: dict) -> dict:
    """The dict a dataset item is: numpy arrays and plain data."""
    targets = rec.get("targets", [])
    polys = [np.asarray(t["polygon"], dtype=np.float32).reshape(-1, 2) for t in targets]
    dists = [t.get("landmark_distance_m") for t in targets if t.get("landmark_distance_m") is not None]
    item = {
        "id": rec["sample_id"], "index": rec["index"], "instruction": rec["instruction"], "type": rec["type"],
        "family": rec["family"], "has_target": rec["type"] != "no-target", "polygons": polys,
        "amodal_polygons": [np.asarray(t["amodal_polygon"], dtype=np.float32).reshape(-1, 2) for t in targets],
        "relations": [t["relation"] for t in targets], "landmarks": rec["landmarks"],
        "intrinsics": np.asarray(rec["intrinsics"], dtype=np.float64),
        "camera_pose": {"R": np.asarray(rec["camera_pose"]["R"], dtype=np.float64),
                        "C": np.asarray(rec["camera_pose"]["C"], dtype=np.float64)},
        "camera": dict(rec["scenario"].get("camera", {}), width=rec["width"], height=rec["height"]),
        "descriptor": rec["descriptor"], "no_target_kind": rec.get("no_target_kind"),
        "distance_m": float(min(dists)) if dists else None, "annotation": rec,
    }
    item.update(arrays)
    if "image" in arrays:
        item["rgb"] = arrays["image"]
    return item


def camera_of(item_or_record: dict) -> CameraSpec:
    """The CameraSpec of a dataset item or annotation record."""
    from envs.config import from_dict
    cam = item_or_record.get("camera")
    if cam is None:
        rec = item_or_record
        cam = dict(rec["scenario"].get("camera", {}), width=rec["width"], height=rec["height"])
    return from_dict(CameraSpec, cam, "camera")


class GrinSimDataset:
    """An exported GRiN-Sim directory. `ds[i]` is a dict of numpy arrays
    (image H x W x 3 uint8, depth H x W float32 m with inf for sky, road and
    gt_mask H x W bool) and plain data (instruction, type, polygons: one
    (N, 2) float32 array per target, landmarks, intrinsics, ...). Works as a
    torch Dataset (pass `collate` to a DataLoader); torch is not imported."""

    def __init__(self, root: str | Path, fields: Iterable[str] = ITEM_FIELDS):
        self.root = Path(root)
        path = self.root / ANNOTATIONS
        if not path.is_file():
            raise DatasetError(f"{self.root}: no {ANNOTATIONS}; not a GRiN-Sim dataset directory")
        try:
            coco = json.loads(path.read_text())
        except ValueError as exc:
            raise DatasetError(f"{path}: not valid JSON ({exc})") from None
        info = coco.get("info", {})
        if info.get("format") != FORMAT or info.get("format_version") not in READABLE_VERSIONS:
            raise DatasetError(f"{path}: format {info.get('format')!r} v{info.get('format_version')!r}; "
                               f"expected {FORMAT!r} v{FORMAT_VERSION}")
        self.fields = tuple(fields)
        bad = [f for f in self.fields if f not in ITEM_FIELDS]
        if bad:
            raise DatasetError(f"unknown field {bad[0]!r}; allowed: {', '.join(ITEM_FIELDS)}")
        self.info = info
        by_image: dict[int, list] = {}
        for a in coco["annotations"]:
            by_image.setdefault(a["image_id"], []).append(a)
        drop = {"id", "image_id", "category_id", "iscrowd"}
        self._records = []
        self._files = []
        for img in coco["images"]:
            rec = {k: v for k, v in img.items() if k not in ("id", "file_name", "depth_file", "road_file", "gt_file")}
            rec["targets"] = [{k: v for k, v in a.items() if k not in drop}
                              for a in sorted(by_image.get(img["id"], []), key=lambda a: a["id"])]
            self._records.append(rec)
            self._files.append({"image": img["file_name"], "depth": img["depth_file"], "road": img["road_file"],
                                "gt_mask": img["gt_file"]})

    def __len__(self) -> int:
        return len(self._records)

    @property
    def split(self) -> str:
        return self.info["split"]

    def record(self, i: int) -> dict:
        """The annotation record of sample i (no image decoding)."""
        return self._records[i]

    def records(self) -> list[dict]:
        return list(self._records)

    def _read(self, kind: str, i: int) -> np.ndarray:
        cv2 = _cv2()
        path = self.root / self._files[i][kind]
        flag = cv2.IMREAD_UNCHANGED if kind != "image" else cv2.IMREAD_COLOR
        arr = cv2.imread(str(path), flag)
        if arr is None:
            raise DatasetError(f"{path}: missing or unreadable")
        if kind == "image":
            return cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
        if kind == "depth":
            return decode_depth_cm(arr)
        return arr > 0

    def __getitem__(self, i: int) -> dict:
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"dataset indices are integers, not {type(i).__name__}")
        if i < 0:
            i += len(self)
        if not (0 <= i < len(self)):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        rec = self._records[i]
        return _item(rec, {k: self._read(k, i) for k in self.fields})

    def __iter__(self) -> Iterator[dict]:
        for i in range(len(self)):
            yield self[i]


def load_dataset(root: str | Path, fields: Iterable[str] = ITEM_FIELDS) -> GrinSimDataset:
    return GrinSimDataset(root, fields)


class InMemorySplit:
    """The same interface as GrinSimDataset, generated on the fly: `ds[i]` is
    sample i of the split (deterministic, so items can be asked for in any
    order); iterating uses `workers` processes and keeps the order."""

    def __init__(self, split: str, n: int | None = None, seed: int = 0, resolution=None, mix=None,
                 workers: int = 1, family_mix: dict[str, float] | None = None, jitter=None):
        self.split = _check_split(split)
        self.n = _check_n(DEFAULT_SIZES[split] if n is None else n)
        self.seed = int(seed)
        self.camera = _camera(resolution)
        self.mix = parse_mix(mix)
        self.family_mix = dict(family_mix or FAMILY_MIX)
        self.workers = int(workers)
        self.jitter = jitter          # envs.spec.CameraJitter: each sample through a camera drawn from its seed
        self._records: dict[int, dict] = {}
        self.info = {"format": FORMAT, "format_version": FORMAT_VERSION, "split": self.split, "n": self.n,
                     "seed": self.seed, "start": 0, "width": self.camera.width, "height": self.camera.height,
                     "mix": self.mix, "family_mix": self.family_mix, "phrasing": SPLIT_PHRASING[self.split]}

    def __len__(self) -> int:
        return self.n

    def sample(self, i: int) -> Sample:
        if not (0 <= i < self.n):
            raise IndexError(f"index {i} out of range for {self.n} samples")
        s = _samples.generate_sample(None, self.split, i, self.seed, self.camera, self.mix, self.family_mix,
                                      self.jitter)
        self._records[i] = s.annotation
        return s

    def _to_item(self, s: Sample) -> dict:
        return _item(s.annotation, {"image": s.rgb, "depth": s.depth, "road": s.road, "gt_mask": s.gt_mask})

    def __getitem__(self, i: int) -> dict:
        if i < 0:
            i += self.n
        return self._to_item(self.sample(i))

    def samples(self) -> Iterator[Sample]:
        for s in _samples.generate_split(self.split, self.n, self.seed, self.camera, self.mix, self.workers,
                                         family_mix=self.family_mix, jitter=self.jitter):
            self._records[s.index] = s.annotation
            yield s

    def __iter__(self) -> Iterator[dict]:
        for s in self.samples():
            yield self._to_item(s)

    def record(self, i: int) -> dict:
        if i not in self._records:
            self.sample(i)
        return self._records[i]

    def records(self) -> list[dict]:
        missing = [i for i in range(self.n) if i not in self._records]
        if len(missing) == self.n:
            for _ in self.samples():
                pass
        return [self.record(i) for i in range(self.n)]


def collate(batch: list[dict]) -> dict:
    """Batch items: arrays of equal shape are stacked (numpy), the rest kept as lists."""
    out = {}
    for key in batch[0]:
        vals = [b[key] for b in batch]
        if isinstance(vals[0], np.ndarray) and all(isinstance(v, np.ndarray) and v.shape == vals[0].shape
                                                   for v in vals):
            out[key] = np.stack(vals)
        else:
            out[key] = vals
    return out


# ---------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------

_WORD = re.compile(r"[a-z0-9]+(?:['\-][a-z0-9]+)*")


def words(text: str) -> list[str]:
    """Lower-case word tokens ("passer-by" and "let's" are one word each)."""
    return _WORD.findall(text.lower())


def _records_of(src) -> list[dict]:
    if isinstance(src, (str, Path)):
        return GrinSimDataset(src, fields=()).records()
    if hasattr(src, "records") and callable(src.records):
        return src.records()
    out = []
    for s in src:
        if isinstance(s, Sample):
            out.append(s.annotation)
        elif isinstance(s, dict) and "annotation" in s:
            out.append(s["annotation"])
        else:
            out.append(s)
    return out


def _histogram(values: list[float], edges=DISTANCE_BINS_M) -> dict[str, int]:
    hist = {}
    for lo, hi in zip(edges, edges[1:]):
        hist[f"{lo}-{hi}"] = 0
    hist[f"{edges[-1]}+"] = 0
    for v in values:
        k = int(v // (edges[1] - edges[0])) if v >= 0 else 0
        key = f"{edges[k]}-{edges[k + 1]}" if k < len(edges) - 1 else f"{edges[-1]}+"
        hist[key] += 1
    return hist


def dataset_stats(src) -> dict:
    """Statistics of a dataset directory, a dataset object or samples/records:
    vocabulary size, total words, average instruction length (GRiN-Drive:
    2,699 / 168,640 / 10.55), counts per type, category, relation, family,
    no-target kind and template, distractor shares and landmark distances."""
    recs = _records_of(src)
    n = len(recs)
    vocab: Counter = Counter()
    total = 0
    for r in recs:
        w = words(r["instruction"])
        vocab.update(w)
        total += len(w)
    count = lambda key: dict(sorted(Counter(key(r) for r in recs).items(), key=lambda kv: str(kv[0])))
    target_d = [t["landmark_distance_m"] for r in recs for t in r["targets"]]
    in_view_d = [lm["distance_m"] for r in recs for lm in r["landmarks"] if lm.get("in_view")]
    hard = sum(1 for r in recs if set(r.get("distractor_attributes", [])) - {"category"})
    with_targets = sum(1 for r in recs if r["type"] != "no-target")
    return {
        "n_samples": n,
        "vocabulary_size": len(vocab),
        "total_words": total,
        "avg_instruction_length": round(total / n, 2) if n else 0.0,
        "types": count(lambda r: r["type"]),
        "with_targets": with_targets,
        "no_target_kinds": dict(sorted(Counter(r["no_target_kind"] for r in recs if r["no_target_kind"]).items())),
        "families": count(lambda r: r["family"]),
        "phrasings": count(lambda r: r["phrasing"]),
        "categories": count(lambda r: r["descriptor"]["category"]),
        "relations": count(lambda r: r["relation"]),
        "targets_per_sample": count(lambda r: len(r["targets"])),
        "n_target_regions": sum(len(r["targets"]) for r in recs),
        "templates": len({r["template"] for r in recs}),
        "distractor_share": round(sum(1 for r in recs if r.get("distractor")) / n, 4) if n else 0.0,
        "same_category_distractor_share": round(hard / n, 4) if n else 0.0,
        "distractor_attributes": dict(sorted(Counter(a for r in recs for a in r.get("distractor_attributes", []))
                                             .items())),
        "target_landmark_distance_m": _histogram(target_d),
        "in_view_landmark_distance_m": _histogram(in_view_d),
        "mean_target_landmark_distance_m": round(float(np.mean(target_d)), 2) if target_d else None,
        "top_words": [w for w, _ in vocab.most_common(20)],
    }


def format_stats(st: dict) -> str:
    lines = [f"samples                 {st['n_samples']} ({st['with_targets']} with targets)",
             f"vocabulary size         {st['vocabulary_size']}",
             f"total words             {st['total_words']}",
             f"avg instruction length  {st['avg_instruction_length']}",
             f"templates               {st['templates']}",
             f"target regions          {st['n_target_regions']}",
             f"distractor share        {st['distractor_share']} (same category: "
             f"{st['same_category_distractor_share']})"]
    for key in ("types", "no_target_kinds", "families", "phrasings", "categories", "relations",
                "targets_per_sample", "distractor_attributes", "target_landmark_distance_m",
                "in_view_landmark_distance_m"):
        lines.append(f"{key:23s} " + ", ".join(f"{k}: {v}" for k, v in st[key].items()))
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# benchmark
# ---------------------------------------------------------------------------

def bench_dataset(n: int = 400, workers: int = 1, resolution=None, split: str = "train", seed: int = 12345) -> dict:
    """Samples/s of a full export (generation, rendering, PNG encoding,
    writing, annotations) into a temporary directory, after a warm-up."""
    n = _check_n(n)
    if workers < 1:
        raise DatasetError(f"--workers {workers}: must be a positive integer")
    camera = _camera(resolution)
    try:
        import cv2
        cv2.setNumThreads(1)
    except Exception:  # pragma: no cover
        pass
    with tempfile.TemporaryDirectory(prefix="sim-eval-bench-") as d:
        warm = Path(d) / "warm"
        from envs.meshes import warm_landmark_meshes
        warm_landmark_meshes()
        export_dataset(warm, split, 2, seed=seed + 1, resolution=(camera.width, camera.height))  # JIT, caches
        out = Path(d) / "out"
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        cpu0 = _cpu_seconds()
        t0 = time.perf_counter()
        summary = export_dataset(out, split, n, seed=seed, resolution=(camera.width, camera.height),
                                 workers=workers)
        seconds = time.perf_counter() - t0
        cpu = _cpu_seconds() - cpu0
        size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    return {"samples_per_s": round(n / seconds, 1), "n": n, "workers": workers,
            "resolution": f"{camera.width}x{camera.height}", "seconds": round(seconds, 3),
            "ms_per_sample": round(1000 * seconds / n, 2),
            # CPU time of this process and its workers: what one core needs per sample,
            # independent of other load on the machine (wall-clock figures are not)
            "cpu_ms_per_sample": round(1000 * cpu / n, 2), "samples_per_cpu_s": round(n / cpu, 1) if cpu else None,
            "load_average_at_start": round(load, 2) if load is not None else None,
            "cpu_count": os.cpu_count(), "bytes_per_sample": int(size / n), "types": summary["types"]}


def _cpu_seconds() -> float:
    import resource
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def format_export_summary(summary: dict) -> str:
    """An export's summary in one line (what `sim-eval dataset` prints)."""
    types = ", ".join(f"{k}: {v}" for k, v in summary["types"].items())
    check = summary.get("check") or {}
    checked = (f"; COCO annotations checked against the gt PNGs ({check['ms_per_sample']:.1f} ms/sample)"
               if check else "")
    return (f"wrote {summary['n']} {summary['split']} samples ({types}) to {summary['out']} "
            f"in {summary['seconds']:.1f} s ({summary['samples_per_s']} samples/s){checked}")
