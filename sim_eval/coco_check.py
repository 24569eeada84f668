"""Check an exported GRiN-Sim directory's COCO annotations against its PNG masks.

Every annotation's `segmentation` is decoded (by pycocotools, as users'
loaders do, or by envs.coco_masks, which needs numpy only: the export
checks itself that way) and compared with the sample's `gt_file`: the mask
must lie inside it, `area` must be its pixel count, `bbox` its box, and the
union of an image's annotations must equal the PNG. One line per problem.
"""
from __future__ import annotations

import contextlib
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from envs.errors import InputError
from envs.coco_masks import decode_segmentation, mask_box

DECODERS = ("auto", "pycocotools", "sim-eval")


class CheckError(InputError):
    """The directory cannot be checked at all (one-line message)."""


@dataclass
class CheckResult:
    """Outcome of `check_export`; `problems` empty means the export is exact."""
    images: int = 0
    annotations: int = 0
    decoder: str = "sim-eval"
    problems: list[str] = field(default_factory=list)
    min_iou: float | None = None              # union of an image's annotations vs its gt PNG
    min_area_ratio: float | None = None       # decoded mask pixels / `area`
    median_area_ratio: float | None = None
    max_area_ratio: float | None = None
    max_bbox_diff_px: float | None = None     # `bbox` vs the decoded mask's box
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def ms_per_image(self) -> float:
        return 1000.0 * self.seconds / self.images if self.images else 0.0

    def summary(self) -> str:
        def f(v, nd=4):
            return "n/a" if v is None else f"{v:.{nd}f}"
        return (f"{self.images} images, {self.annotations} annotations decoded by {self.decoder}: "
                f"min IoU with gt_file {f(self.min_iou)}, mask px / area {f(self.min_area_ratio)} "
                f"(median {f(self.median_area_ratio)}, max {f(self.max_area_ratio)}), max bbox diff "
                f"{f(self.max_bbox_diff_px, 1)} px; {len(self.problems)} problem(s) "
                f"[{self.ms_per_image:.2f} ms/image]")

    def to_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items()}
        d.update(ok=self.ok, ms_per_image=round(self.ms_per_image, 3), seconds=round(self.seconds, 4))
        return d


def _read_mask(path: Path) -> np.ndarray | None:
    import cv2
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return None if arr is None else (arr > 0 if arr.ndim == 2 else arr.max(axis=2) > 0)


def _pycocotools_decoder(path: Path) -> Callable[[dict, int, int], np.ndarray]:
    try:
        from pycocotools.coco import COCO
    except ImportError:
        raise CheckError("pycocotools is not installed: pip install pycocotools "
                         "(or --decoder sim-eval)") from None
    try:
        with contextlib.redirect_stdout(io.StringIO()):      # COCO() prints progress
            coco = COCO(str(path))
    except Exception as exc:
        raise CheckError(f"{path}: pycocotools cannot load it ({type(exc).__name__}: {exc})") from None
    return lambda ann, h, w: coco.annToMask(ann).astype(bool)


def _own_decoder(ann: dict, h: int, w: int) -> np.ndarray:
    return decode_segmentation(ann.get("segmentation"), h, w)


def _pick_decoder(decoder: str, path: Path) -> tuple[str, Callable]:
    if decoder not in DECODERS:
        raise CheckError(f"--decoder {decoder!r}: allowed: {', '.join(DECODERS)}")
    if decoder == "auto":
        try:
            import pycocotools  # noqa: F401
            decoder = "pycocotools"
        except ImportError:
            decoder = "sim-eval"
    if decoder == "pycocotools":
        return decoder, _pycocotools_decoder(path)
    return decoder, _own_decoder


def load_coco(root: str | Path) -> dict:
    """annotations.json of an export, with its structural keys checked."""
    path = Path(root) / "annotations.json"
    if not path.is_file():
        raise CheckError(f"{root}: no annotations.json; not a GRiN-Sim dataset directory")
    try:
        coco = json.loads(path.read_text())
    except ValueError as exc:
        raise CheckError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(coco, dict) or not all(isinstance(coco.get(k), list) for k in ("images", "annotations")):
        raise CheckError(f"{path}: no 'images' and 'annotations' lists; not a COCO file")
    return coco


def check_export(root: str | Path, decoder: str = "sim-eval", coco: dict | None = None) -> CheckResult:
    """Check every annotation of the export in `root` against its gt PNG.
    `coco`: the annotations already in memory (the export's self-check)."""
    t0 = time.perf_counter()
    root = Path(root)
    coco = load_coco(root) if coco is None else coco
    name, decode = _pick_decoder(decoder, root / "annotations.json")
    res = CheckResult(images=len(coco["images"]), annotations=len(coco["annotations"]), decoder=name)
    by_image: dict = {}
    images = {}
    for im in coco["images"]:
        images[im.get("id")] = im
        by_image[im.get("id")] = []
    for a in coco["annotations"]:
        if a.get("image_id") not in images:
            res.problems.append(f"annotation {a.get('id')}: image_id {a.get('image_id')!r} is not an image")
        else:
            by_image[a["image_id"]].append(a)
    ious, ratios, bdiffs = [], [], []
    for img_id, im in images.items():
        _check_image(root, im, by_image[img_id], decode, res.problems, ious, ratios, bdiffs)
    if ious:
        res.min_iou = float(min(ious))
    if ratios:
        res.min_area_ratio, res.median_area_ratio, res.max_area_ratio = (
            float(np.min(ratios)), float(np.median(ratios)), float(np.max(ratios)))
    if bdiffs:
        res.max_bbox_diff_px = float(max(bdiffs))
    res.seconds = time.perf_counter() - t0
    return res


def _check_image(root: Path, im: dict, anns: list[dict], decode, problems: list[str], ious: list[float],
                 ratios: list[float], bdiffs: list[float]) -> None:
    tag = im.get("sample_id", f"image {im.get('id')}")
    h, w = int(im.get("height", 0)), int(im.get("width", 0))
    gt_rel = im.get("gt_file")
    gt = _read_mask(root / gt_rel) if gt_rel else None
    if gt is None:
        problems.append(f"{tag}: gt_file {gt_rel!r} missing or unreadable")
        return
    if gt.shape != (h, w):
        problems.append(f"{tag}: {gt_rel} is {gt.shape[1]}x{gt.shape[0]}, the image record says {w}x{h}")
        return
    union = np.zeros((h, w), dtype=bool)
    for a in anns:
        what = f"{tag} annotation {a.get('id')}"
        try:
            m = np.asarray(decode(a, h, w), dtype=bool)
            if m.shape != (h, w):
                raise ValueError(f"it is {m.shape[1] if m.ndim > 1 else '?'}x{m.shape[0]}, the image {w}x{h}")
        except Exception as exc:
            problems.append(f"{what}: segmentation does not decode ({type(exc).__name__}: {exc})")
            continue
        union |= m
        px = int(np.count_nonzero(m))
        area = a.get("area")
        if isinstance(area, (int, float)) and area > 0:
            ratios.append(px / area)
        if area != px:
            problems.append(f"{what}: area {area} but its segmentation covers {px} px")
        box = mask_box(m)
        bbox = a.get("bbox")
        try:
            bdiffs.append(max(abs(float(p) - q) for p, q in zip(bbox, box)) if len(bbox) == 4 else float("inf"))
        except (TypeError, ValueError):
            bdiffs.append(float("inf"))
        if bbox != box:
            problems.append(f"{what}: bbox {bbox} but its segmentation's box is {box}")
        outside = int(np.count_nonzero(m & ~gt))
        if outside:
            problems.append(f"{what}: {outside} of its {px} px lie outside {gt_rel}")
    inter, uni = int(np.count_nonzero(union & gt)), int(np.count_nonzero(union | gt))
    iou = inter / uni if uni else 1.0
    if uni:
        ious.append(iou)
    if iou != 1.0:
        problems.append(f"{tag}: union of its {len(anns)} annotation(s) vs {gt_rel}: IoU {iou:.4f} "
                        f"({int(np.count_nonzero(gt & ~union))} px missing, "
                        f"{int(np.count_nonzero(union & ~gt))} px extra)")
