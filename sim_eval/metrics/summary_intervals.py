"""95% intervals for the rates of summary.json, added as sibling keys
(`goal_reach_rate_ci: [lo, hi]`, percent). Proportions: Wilson; means
(msIoU, gIoU, final distance, time to goal): seeded bootstrap over samples or
episodes; closed-loop frame figures: bootstrap over episodes (frames of one
episode are not independent)."""
from __future__ import annotations

from typing import Any

import numpy as np

from .functional import DISTANCE_BINS, K_STEPS, P_THRESHOLDS, SAMPLE_TYPES, as_record, distance_bin, \
    existence_outcome, p_iou, siou_at_k
from .intervals import BOOT, SEED, bootstrap_mean, resample_chunks, wilson_pct


def bootstrap_ratio(nums, dens, n_boot: int = BOOT, seed: int = SEED) -> list[float] | None:
    """Percentile interval of 100 * sum(num) / sum(den), resampling the clusters (e.g. episodes)."""
    num, den = np.asarray(nums, dtype=np.float64), np.asarray(dens, dtype=np.float64)
    if num.size == 0 or den.sum() <= 0:
        return None
    rng = np.random.default_rng(seed)
    parts = []
    for idx in resample_chunks(rng, num.size, n_boot):
        d = den[idx].sum(axis=1)
        parts.append(100.0 * num[idx].sum(axis=1) / np.where(d > 0, d, np.nan))
    r = np.concatenate(parts)
    r = r[np.isfinite(r)]
    lo, hi = np.quantile(r, [0.025, 0.975])
    return [round(float(lo), 2), round(float(hi), 2)]


def _pct_boot(values) -> list[float] | None:
    ci = bootstrap_mean([100.0 * v for v in values])
    return None if ci is None else [round(ci[0], 2), round(ci[1], 2)]


def _scored(records):
    return [(r, existence_outcome(r.gt_exists, r.pred_exists)) for r in map(as_record, records)]


def _siou(r, o) -> float:
    return sum(siou_at_k(r.iou, o, k) for k in K_STEPS) / len(K_STEPS)


def _block_ci(rows, accuracy: bool = True) -> dict[str, Any]:
    n = len(rows)
    out: dict[str, Any] = {"msIoU_ci": _pct_boot([_siou(r, o) for r, o in rows])}
    for t in P_THRESHOLDS:
        out[f"P@{t}_ci"] = wilson_pct(sum(p_iou(r.iou, o) > t for r, o in rows), n)
    if accuracy:
        out["accuracy_ci"] = wilson_pct(sum(o in ("TP", "TN") for _, o in rows), n)
    return out


def open_intervals(records) -> dict[str, Any]:
    """Interval keys for an open-loop summary (merged into it, by_type / by_distance too)."""
    rows = _scored(records)
    target = [(r, o) for r, o in rows if r.gt_exists]
    none = [(r, o) for r, o in rows if not r.gt_exists]
    out = _block_ci(rows)
    for t in P_THRESHOLDS:
        out[f"P@{t}_target_ci"] = wilson_pct(sum(p_iou(r.iou, o) > t for r, o in target), len(target))
    out["gIoU_ci"] = _pct_boot([p_iou(r.iou, o) for r, o in rows])
    scored = [(r, o) for r, o in rows if o != "TN"]
    out["cIoU_ci"] = bootstrap_ratio([r.intersection for r, _ in scored], [r.union for r, _ in scored])
    out["N-acc_ci"] = wilson_pct(sum(o == "TN" for _, o in none), len(none))
    out["T-acc_ci"] = wilson_pct(sum(o == "TP" for _, o in target), len(target))
    out["by_type"] = {t: _block_ci([(r, o) for r, o in rows if r.type == t]) for t in SAMPLE_TYPES}
    out["by_distance"] = {b: _block_ci([(r, o) for r, o in target if r.distance_m is not None
                                        and distance_bin(r.distance_m) == b], accuracy=False)
                          for b, _, _ in DISTANCE_BINS}
    return out


def merge_intervals(summary: dict, cis: dict) -> dict:
    """Put interval keys into a summary (nested blocks merged, values untouched)."""
    for k, v in cis.items():
        if isinstance(v, dict) and isinstance(summary.get(k), dict):
            for g, block in v.items():
                if isinstance(summary[k].get(g), dict):
                    summary[k][g].update(block)
        else:
            summary[k] = v
    return summary


def closed_group_intervals(rows: list[dict]) -> dict[str, Any]:
    """Interval keys of one closed-loop group, and reach over the solvable target episodes."""
    target = [r for r in rows if r.get("type") != "no-target"]
    none = [r for r in rows if r.get("type") == "no-target"]
    oc = lambda rs, o: sum(1 for r in rs if r.get("outcome") == o)  # noqa: E731
    solvable = [r for r in target if r.get("solvable") is not False]   # rows of older runs lack the field
    return {
        "goal_reach_rate_ci": wilson_pct(oc(target, "success"), len(target)),
        "decline_rate_ci": wilson_pct(oc(none, "declined"), len(none)),
        "collision_rate_ci": wilson_pct(oc(rows, "collision"), len(rows)),
        "false_stop_rate_ci": wilson_pct(oc(none, "false_stop"), len(none)),
        "mean_final_distance_m_ci": bootstrap_mean([r.get("final_distance_m") for r in target
                                                    if r.get("status") == "ok"]),
        "mean_time_to_goal_s_ci": bootstrap_mean([r.get("time_to_goal_s") for r in target
                                                  if r.get("outcome") == "success"]),
        "n_unsolvable": len(target) - len(solvable),
        "goal_reach_rate_solvable": None if not solvable else 100.0 * oc(solvable, "success") / len(solvable),
        "goal_reach_rate_solvable_ci": wilson_pct(oc(solvable, "success"), len(solvable)),
    }


def frame_intervals(rows: list[dict]) -> dict[str, Any]:
    """frame_msIoU_ci and frame_accuracy_ci, bootstrapped over episodes."""
    siou, right, n = [], [], []
    for r in rows:
        fs = r.get("frames") or []
        outs = [(f, existence_outcome(f["gt_type"] != "no-target", bool(f["pred_exists"]))) for f in fs]
        siou.append(sum(sum(siou_at_k(float(f["iou"]), o, k) for k in K_STEPS) / len(K_STEPS) for f, o in outs))
        right.append(sum(o in ("TP", "TN") for _, o in outs))
        n.append(len(fs))
    return {"frame_msIoU_ci": bootstrap_ratio(siou, n), "frame_accuracy_ci": bootstrap_ratio(right, n)}
