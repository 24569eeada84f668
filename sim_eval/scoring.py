"""Score one prediction against one frame's ground truth.

Rules (documented, tested):
- Existence: the policy says "exists" when `exist_prob >= 0.5`. An
  `exist_prob` that is NaN, infinite or outside [0, 1] is an invalid
  prediction: counted in `invalid` and answered as "absent".
- Polygons are rasterised at the frame's resolution (union, pixel centres);
  an invalid polygon (NaN/inf, < 3 vertices, zero area, |coord| > 1e6) adds no
  mask and counts in `invalid`; self-intersecting ones are filled even-odd.
  A policy may also return a pixel mask (OR-ed in).
- A "present" answer with no usable mask pixel counts as a no-target answer
  (the paper's rule for pixel baselines that produce no mask).
- A policy that raises is answered as "absent", `invalid` += 1, status
  `policy_error` with the error text.
"""
from __future__ import annotations

import math

import numpy as np

from sim_eval.metrics import existence_outcome, mask_iou, rasterize_polygons, sample_scores


def prediction_mask(pred, height: int, width: int) -> tuple[np.ndarray, int, list[str]]:
    """Union mask of a prediction's polygons (and mask), and its invalid count."""
    invalid = 0
    reasons: list[str] = []
    polys = list(pred.polygons or [])
    try:
        mask, bad = rasterize_polygons(polys, height, width)
    except (TypeError, ValueError) as exc:
        mask, bad = np.zeros((height, width), bool), [f"polygons:{exc}"]
    invalid += len(bad)
    reasons += bad
    if pred.mask is not None:
        m = np.asarray(pred.mask)
        if m.shape == (height, width):
            mask = mask | m.astype(bool)
        else:
            invalid += 1
            reasons.append(f"mask:shape {m.shape} != {(height, width)}")
    return mask, invalid, reasons


def score(pred, gt_mask: np.ndarray, gt_exists: bool) -> dict:
    """Per-sample row fields: existence, IoU, sIoU@k, invalid count and reasons."""
    h, w = gt_mask.shape
    invalid = 0
    reasons: list[str] = []
    p = pred.exist_prob
    try:
        p = float(p)
    except (TypeError, ValueError):
        p = float("nan")
    if not math.isfinite(p) or not (0.0 <= p <= 1.0):
        invalid += 1
        reasons.append(f"exist_prob:{pred.exist_prob!r}")
        says_exists = False
    else:
        says_exists = p >= 0.5
    mask, n_bad, bad = prediction_mask(pred, h, w)
    invalid += n_bad
    reasons += bad
    pred_exists = says_exists and bool(mask.any())
    if pred_exists:
        iou, inter, union = mask_iou(mask, gt_mask)
    else:
        iou, inter, union = 0.0, 0, int(np.count_nonzero(gt_mask))
    outcome = existence_outcome(bool(gt_exists), pred_exists)
    if outcome != "TP":
        iou = 0.0
        inter = 0
    s = sample_scores(iou, outcome)
    return {"gt_exists": bool(gt_exists), "pred_exists": pred_exists, "exist_prob": p if math.isfinite(p) else None,
            "outcome": outcome, "iou": float(iou), "intersection": int(inter), "union": int(union),
            **{k: float(v) for k, v in s.items()}, "invalid": invalid, "invalid_reasons": reasons,
            "n_polygons": len(pred.polygons or [])}, mask


def failed_row(gt_mask: np.ndarray, gt_exists: bool) -> dict:
    """Row fields for a policy that raised: an absent answer, one invalid prediction."""
    from policies.base import Prediction
    row, _ = score(Prediction(0.0, []), gt_mask, gt_exists)
    row["invalid"] = 1
    return row
