"""Per-sample GRNR metrics and their one-shot summary (docs/metrics.md, GENNAV paper).

Rules fixed here:

* IoU is only meaningful for TP samples; ``mask_iou`` of two empty masks returns
  (0.0, 0, 0) for definiteness.
* sIoU@k = min(k * IoU, 1) for TP, 1 for TN, 0 for FP/FN; msIoU = mean over
  k = 1..5 of the per-k sample means.  P@K uses the per-sample ``p_iou``
  (TP -> IoU, TN -> 1, FP/FN -> 0) with a strict ``p_iou > K``.
* cIoU = sum(intersection) / sum(union) over TP, FN and FP samples (TN samples
  are excluded even if they carry a union); samples with union 0 add nothing.
* Every rate is a percent (0-100) float; a rate whose denominator is 0 is None.
* Sums are exact (``fractions.Fraction`` of the floats) and each rate is rounded
  once, so results do not depend on sample order or batching and e.g.
  30 of 100 gives exactly 30.0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from fractions import Fraction
from typing import Any, Literal

import numpy as np

Outcome = Literal["TP", "TN", "FP", "FN"]
SAMPLE_TYPES = ("no-target", "single-target", "multi-target")
DISTANCE_BINS = (("0-25", 0.0, 25.0), ("25-40", 25.0, 40.0), ("40+", 40.0, math.inf))
K_STEPS = (1, 2, 3, 4, 5)  # 1/K for K = 0.2
P_THRESHOLDS = (0.1, 0.2)


@dataclass(frozen=True)
class SampleRecord:
    """What scoring needs from one sample (extra keys in dict records are ignored).

    ``distance_m``: distance of the nearest target landmark (target samples only,
    for ``by_distance``); ``ms``: inference time; ``invalid``: rejected polygons.
    """

    gt_exists: bool
    pred_exists: bool
    iou: float
    intersection: int
    union: int
    type: str
    distance_m: float | None = None
    ms: float | None = None
    invalid: int = 0

    def __post_init__(self) -> None:
        if self.type not in SAMPLE_TYPES:
            raise ValueError(f"type must be one of {SAMPLE_TYPES}, got {self.type!r}")
        if (self.type == "no-target") != (not self.gt_exists):
            raise ValueError(f"type {self.type!r} contradicts gt_exists={self.gt_exists}")
        if not 0.0 <= self.iou <= 1.0:  # also rejects NaN
            raise ValueError(f"iou must be in [0, 1], got {self.iou}")
        if not 0 <= self.intersection <= self.union:
            raise ValueError(f"need 0 <= intersection <= union, got {self.intersection}, {self.union}")
        if self.distance_m is not None and not self.distance_m >= 0.0:
            raise ValueError(f"distance_m must be >= 0 or None, got {self.distance_m}")
        if self.ms is not None and not (math.isfinite(self.ms) and self.ms >= 0.0):
            raise ValueError(f"ms must be finite and >= 0 or None, got {self.ms}")
        if self.invalid < 0:
            raise ValueError(f"invalid must be >= 0, got {self.invalid}")


_FIELDS = tuple(f.name for f in fields(SampleRecord))


def as_record(record: SampleRecord | Mapping[str, Any]) -> SampleRecord:
    """Coerce a dict (extra keys ignored) to a validated SampleRecord."""
    if isinstance(record, SampleRecord):
        return record
    r = {k: record[k] for k in _FIELDS if k in record}
    for k in ("gt_exists", "pred_exists"):
        r[k] = bool(r[k])
    for k in ("intersection", "union", "invalid"):
        if k in r:
            r[k] = int(r[k])
    r["iou"] = float(r["iou"])
    for k in ("distance_m", "ms"):
        if r.get(k) is not None:
            r[k] = float(r[k])
    return SampleRecord(**r)


def mask_iou(pred_mask: np.ndarray, gt_mask: np.ndarray) -> tuple[float, int, int]:
    """(IoU, |pred & gt|, |pred | gt|) of two boolean masks; (0.0, 0, 0) if both are empty."""
    pred, gt = np.asarray(pred_mask, dtype=bool), np.asarray(gt_mask, dtype=bool)
    if pred.shape != gt.shape:
        raise ValueError(f"mask shapes differ: {pred.shape} vs {gt.shape}")
    inter = int(np.count_nonzero(pred & gt))
    union = int(np.count_nonzero(pred)) + int(np.count_nonzero(gt)) - inter   # |pred | gt|, one array op fewer
    return (inter / union if union else 0.0), inter, union


def existence_outcome(gt_exists: bool, pred_exists: bool) -> Outcome:
    """Confusion cell of the existence prediction."""
    if gt_exists:
        return "TP" if pred_exists else "FN"
    return "FP" if pred_exists else "TN"


def siou_at_k(iou: float, outcome: Outcome, k: int) -> float:
    """Stuff IoU at step k: min(k * IoU, 1) if TP, 1 if TN, 0 if FP/FN."""
    if outcome == "TP":
        return min(k * iou, 1.0)
    if outcome == "TN":
        return 1.0
    if outcome in ("FP", "FN"):
        return 0.0
    raise ValueError(f"unknown outcome {outcome!r}")


def p_iou(iou: float, outcome: Outcome) -> float:
    """The IoU used by P@K and gIoU: TP -> IoU, TN -> 1, FP/FN -> 0."""
    return iou if outcome == "TP" else siou_at_k(iou, outcome, 1)


def sample_scores(iou: float, outcome: Outcome) -> dict[str, float]:
    """``siou@1``..``siou@5``, their mean ``siou_mean``, and ``p_iou`` for one sample."""
    s = {f"siou@{k}": siou_at_k(iou, outcome, k) for k in K_STEPS}
    s["siou_mean"] = math.fsum(s.values()) / len(K_STEPS)
    s["p_iou"] = p_iou(iou, outcome)
    return s


def pct(num: int | float | Fraction, den: int | float | Fraction) -> float | None:
    """100 * num / den as a float rounded once, or None when den is 0."""
    return None if den == 0 else float(Fraction(num) * 100 / Fraction(den))


def distance_bin(distance_m: float) -> str:
    """Name of the DISTANCE_BINS bin ([lo, hi) metres, the last one open) holding a distance >= 0."""
    if not distance_m >= 0.0:
        raise ValueError(f"distance must be >= 0, got {distance_m}")
    return next((name for name, _, hi in DISTANCE_BINS if distance_m < hi), DISTANCE_BINS[-1][0])


def _block(rows: list[tuple[SampleRecord, Outcome]], accuracy: bool = True) -> dict[str, Any]:
    """msIoU, P@0.1, P@0.2 (and accuracy) over a group of samples."""
    n = len(rows)
    siou = sum((Fraction(siou_at_k(r.iou, o, k)) for r, o in rows for k in K_STEPS), Fraction(0))
    out: dict[str, Any] = {"msIoU": pct(siou, len(K_STEPS) * n)}
    for t in P_THRESHOLDS:
        out[f"P@{t}"] = pct(sum(p_iou(r.iou, o) > t for r, o in rows), n)
    if accuracy:
        out["accuracy"] = pct(sum(o in ("TP", "TN") for _, o in rows), n)
    out["n"] = n
    return out


def summarize(records: Iterable[SampleRecord | Mapping[str, Any]]) -> dict[str, Any]:
    """All section-6 metrics of a set of sample records (see module docstring for rules).

    Keys: msIoU, P@0.1, P@0.2, P@0.1_target, P@0.2_target, accuracy, gIoU, cIoU,
    N-acc, T-acc, confusion, by_type, by_distance, ms_per_sample,
    invalid_predictions, n.
    """
    rows = [(r, existence_outcome(r.gt_exists, r.pred_exists)) for r in map(as_record, records)]
    conf = {c: sum(o == c for _, o in rows) for c in ("TP", "TN", "FP", "FN")}
    n, n_target, n_none = len(rows), conf["TP"] + conf["FN"], conf["TN"] + conf["FP"]
    target = [(r, o) for r, o in rows if r.gt_exists]
    scored = [(r, o) for r, o in rows if o != "TN"]
    ms = [Fraction(r.ms) for r, _ in rows if r.ms is not None]
    overall = _block(rows)
    out: dict[str, Any] = {"msIoU": overall["msIoU"], "P@0.1": overall["P@0.1"], "P@0.2": overall["P@0.2"]}
    for t in P_THRESHOLDS:
        out[f"P@{t}_target"] = pct(sum(p_iou(r.iou, o) > t for r, o in target), n_target)
    out.update(
        {
            "accuracy": overall["accuracy"],
            "gIoU": pct(sum((Fraction(p_iou(r.iou, o)) for r, o in rows), Fraction(0)), n),
            "cIoU": pct(sum(r.intersection for r, _ in scored), sum(r.union for r, _ in scored)),
            "N-acc": pct(conf["TN"], n_none),
            "T-acc": pct(conf["TP"], n_target),
            "confusion": conf,
            "by_type": {t: _block([(r, o) for r, o in rows if r.type == t]) for t in SAMPLE_TYPES},
            "by_distance": {
                name: _block(
                    [(r, o) for r, o in target if r.distance_m is not None and distance_bin(r.distance_m) == name],
                    accuracy=False,
                )
                for name, _, _ in DISTANCE_BINS
            },
            "ms_per_sample": float(sum(ms) / len(ms)) if ms else None,
            "invalid_predictions": sum(r.invalid for r, _ in rows),
            "n": n,
        }
    )
    return out
