"""Metric functions and the accumulator, against hand-computed values (docs/metrics.md)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_eval.metrics import (
    MetricAccumulator,
    SampleRecord,
    existence_outcome,
    mask_iou,
    rasterize_polygons,
    sample_scores,
    siou_at_k,
    summarize,
)

SUMMARY_KEYS = {
    "msIoU", "P@0.1", "P@0.2", "P@0.1_target", "P@0.2_target", "accuracy", "gIoU", "cIoU",
    "N-acc", "T-acc", "confusion", "by_type", "by_distance", "ms_per_sample", "invalid_predictions", "n",
}  # fmt: skip


def rec(outcome: str, iou: float = 0.0, i: int = 0, u: int = 0, **kw) -> SampleRecord:
    gt, pred = outcome in ("TP", "FN"), outcome in ("TP", "FP")
    kw.setdefault("type", "single-target" if gt else "no-target")
    return SampleRecord(gt_exists=gt, pred_exists=pred, iou=iou, intersection=i, union=u, **kw)


# ---------------------------------------------------------------- per-sample functions


def test_mask_iou_hand_case_and_empty() -> None:
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[0, :3] = True
    b[0, 1:] = True
    assert mask_iou(a, b) == (0.5, 2, 4)
    assert mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == (0.0, 0, 0)
    assert mask_iou(a, np.zeros((4, 4), bool)) == (0.0, 0, 3)
    with pytest.raises(ValueError):
        mask_iou(a, np.zeros((3, 4), bool))


def test_existence_outcome_all_cells() -> None:
    assert existence_outcome(True, True) == "TP"
    assert existence_outcome(False, False) == "TN"
    assert existence_outcome(False, True) == "FP"
    assert existence_outcome(True, False) == "FN"


def test_siou_clipping_and_branches() -> None:
    assert [siou_at_k(0.3, "TP", k) for k in range(1, 6)] == pytest.approx([0.3, 0.6, 0.9, 1.0, 1.0])
    assert [siou_at_k(0.7, "TN", k) for k in range(1, 6)] == [1.0] * 5
    for o in ("FP", "FN"):
        assert [siou_at_k(0.7, o, k) for k in range(1, 6)] == [0.0] * 5
    with pytest.raises(ValueError):
        siou_at_k(0.5, "XX", 1)  # type: ignore[arg-type]


def test_sample_scores() -> None:
    s = sample_scores(0.3, "TP")
    assert set(s) == {"siou@1", "siou@2", "siou@3", "siou@4", "siou@5", "siou_mean", "p_iou"}
    assert s["siou_mean"] == pytest.approx((0.3 + 0.6 + 0.9 + 1 + 1) / 5)
    assert s["p_iou"] == 0.3
    assert sample_scores(0.0, "TN")["siou_mean"] == 1.0 and sample_scores(0.0, "TN")["p_iou"] == 1.0
    assert sample_scores(0.9, "FP")["siou_mean"] == 0.0 and sample_scores(0.9, "FN")["p_iou"] == 0.0


# ---------------------------------------------------------------- summarize


def test_summarize_hand_case() -> None:
    recs = [
        rec("TP", 0.3, 3, 10, type="single-target", distance_m=10.0, ms=10.0, invalid=1),
        rec("TP", 0.15, 3, 20, type="multi-target", distance_m=30.0, ms=20.0),
        rec("TN", ms=30.0),
        rec("FP", 0.0, 0, 5, invalid=2),
        rec("FN", 0.0, 0, 8, type="multi-target", distance_m=50.0),
    ]
    s = summarize(recs)
    assert set(s) == SUMMARY_KEYS
    # sIoU rows: TP .3 -> (.3,.6,.9,1,1)=3.8 ; TP .15 -> (.15,.3,.45,.6,.75)=2.25 ; TN 5 ; FP 0 ; FN 0
    assert s["msIoU"] == pytest.approx(100 * (3.8 + 2.25 + 5) / 25)
    assert s["P@0.1"] == 60.0 and s["P@0.2"] == 40.0  # p_iou = .3, .15, 1, 0, 0
    assert s["P@0.1_target"] == pytest.approx(200 / 3) and s["P@0.2_target"] == pytest.approx(100 / 3)
    assert s["accuracy"] == 60.0
    assert s["gIoU"] == pytest.approx(100 * 1.45 / 5)
    assert s["cIoU"] == pytest.approx(100 * 6 / 43)
    assert s["N-acc"] == 50.0 and s["T-acc"] == pytest.approx(200 / 3)
    assert s["confusion"] == {"TP": 2, "TN": 1, "FP": 1, "FN": 1}
    assert s["by_type"]["no-target"] == {"msIoU": 50.0, "P@0.1": 50.0, "P@0.2": 50.0, "accuracy": 50.0, "n": 2}
    assert s["by_type"]["single-target"] == {"msIoU": 76.0, "P@0.1": 100.0, "P@0.2": 100.0, "accuracy": 100.0, "n": 1}
    mt = s["by_type"]["multi-target"]
    assert mt["msIoU"] == pytest.approx(22.5) and (mt["P@0.1"], mt["P@0.2"], mt["accuracy"], mt["n"]) == (50, 0, 50, 2)
    d = s["by_distance"]
    assert d["0-25"] == {"msIoU": 76.0, "P@0.1": 100.0, "P@0.2": 100.0, "n": 1}
    assert d["25-40"]["msIoU"] == pytest.approx(45.0) and d["25-40"]["P@0.2"] == 0.0
    assert d["40+"] == {"msIoU": 0.0, "P@0.1": 0.0, "P@0.2": 0.0, "n": 1}
    assert s["ms_per_sample"] == 20.0 and s["invalid_predictions"] == 3 and s["n"] == 5
    assert all(isinstance(s[k], float) for k in ("msIoU", "P@0.1", "gIoU", "cIoU", "accuracy"))


def test_p_at_k_is_strict() -> None:
    s = summarize([rec("TP", 0.1, 1, 10), rec("TP", 0.2, 2, 10)])
    assert s["P@0.1"] == 50.0 and s["P@0.2"] == 0.0


def test_no_target_answers_score_the_no_target_share_exactly() -> None:
    recs = [rec("TN") for _ in range(30)] + [rec("FN", 0.0, 0, 40) for _ in range(70)]
    s = summarize(recs)
    assert s["msIoU"] == 30.0 and s["accuracy"] == 30.0 and s["gIoU"] == 30.0
    assert s["P@0.1"] == 30.0 and s["P@0.1_target"] == 0.0
    assert s["N-acc"] == 100.0 and s["T-acc"] == 0.0 and s["cIoU"] == 0.0


def test_empty_denominators_are_none() -> None:
    s = summarize([])
    assert set(s) == SUMMARY_KEYS and s["n"] == 0
    for k in ("msIoU", "P@0.1", "P@0.2", "P@0.1_target", "accuracy", "gIoU", "cIoU", "N-acc", "T-acc", "ms_per_sample"):
        assert s[k] is None
    assert s["by_type"]["multi-target"] == {"msIoU": None, "P@0.1": None, "P@0.2": None, "accuracy": None, "n": 0}
    assert s["by_distance"]["40+"]["n"] == 0 and s["confusion"] == {"TP": 0, "TN": 0, "FP": 0, "FN": 0}
    only_tn = summarize([rec("TN"), rec("TN")])
    assert only_tn["msIoU"] == 100.0 and only_tn["N-acc"] == 100.0
    assert only_tn["T-acc"] is None and only_tn["P@0.2_target"] is None and only_tn["cIoU"] is None


def test_tn_with_stray_union_is_excluded_from_ciou() -> None:
    s = summarize([rec("TN", 0.0, 0, 50), rec("TP", 0.5, 5, 10)])
    assert s["cIoU"] == 50.0


def test_dict_records_with_extra_keys_and_validation() -> None:
    d = {"gt_exists": np.bool_(True), "pred_exists": 1, "iou": np.float32(0.5), "intersection": np.int64(1),
         "union": 2, "type": "single-target", "distance_m": None, "scenario_id": "x", "ground_truth_policy": "p"}  # fmt: skip
    assert summarize([d])["msIoU"] == pytest.approx(90.0)
    with pytest.raises(ValueError):
        rec("TP", 0.5, 1, 2, type="no-target")  # type contradicts gt
    with pytest.raises(ValueError):
        rec("TP", 0.5, 1, 2, type="two-target")
    with pytest.raises(ValueError):
        rec("TP", math.nan, 1, 2)
    with pytest.raises(ValueError):
        rec("TP", 0.5, 3, 2)
    with pytest.raises(ValueError):
        rec("TP", 0.5, 1, 2, distance_m=math.nan)


def test_nan_polygons_score_without_crashing() -> None:
    gt = np.zeros((20, 20), bool)
    gt[5:10, 5:10] = True
    polys = [[[np.nan, 1], [2, 3], [4, 5]], [[np.inf, 0], [1, 1], [0, 1]], [[5, 5], [10, 5], [10, 10], [5, 10]]]
    mask, invalid = rasterize_polygons(polys, 20, 20)
    iou, i, u = mask_iou(mask, gt)
    r = SampleRecord(True, True, iou, i, u, "single-target", invalid=len(invalid))
    s = summarize([r])
    assert iou == 1.0 and s["msIoU"] == 100.0 and s["invalid_predictions"] == 2


# ---------------------------------------------------------------- accumulator


def random_records(rng: np.random.Generator, n: int) -> list[SampleRecord]:
    out = []
    for _ in range(n):
        t = str(rng.choice(["no-target", "single-target", "multi-target"]))
        gt, pred = t != "no-target", bool(rng.random() < 0.6)
        u = int(rng.integers(0, 500)) if gt or pred else 0
        i = int(rng.integers(0, u + 1)) if gt and pred else 0
        dist = None if not gt or rng.random() < 0.2 else float(rng.uniform(0, 80))
        ms = None if rng.random() < 0.3 else float(rng.uniform(1, 50))
        out.append(SampleRecord(gt, pred, i / u if u else 0.0, i, u, t, dist, ms, int(rng.integers(0, 3))))
    return out


def test_batched_merges_equal_one_shot_exactly() -> None:
    rng = np.random.default_rng(7)
    recs = random_records(rng, 300)
    expected = summarize(recs)
    whole = MetricAccumulator()
    whole.update_many(recs)
    assert whole.compute() == expected
    for _ in range(5):
        cuts = np.sort(rng.choice(np.arange(1, len(recs)), size=int(rng.integers(1, 8)), replace=False))
        parts = []
        for chunk in np.split(np.arange(len(recs)), cuts):
            acc = MetricAccumulator()
            acc.update_many(recs[j] for j in chunk)
            parts.append(acc)
        left = parts[0]
        for p in parts[1:]:
            left = left.merge(p)
        shuffled = [parts[j] for j in rng.permutation(len(parts))]
        right = shuffled[-1]
        for p in reversed(shuffled[:-1]):
            right = p.merge(right)
        assert left.compute() == expected and right.compute() == expected
    assert MetricAccumulator().merge(whole).compute() == expected  # empty is the identity


def test_order_of_samples_does_not_matter() -> None:
    rng = np.random.default_rng(8)
    recs = random_records(rng, 200)
    expected = summarize(recs)
    for _ in range(3):
        assert summarize([recs[j] for j in rng.permutation(len(recs))]) == expected


def test_state_dict_round_trip_and_reset() -> None:
    recs = random_records(np.random.default_rng(9), 100)
    acc = MetricAccumulator()
    acc.update_many(recs)
    restored = MetricAccumulator.from_state_dict(json.loads(json.dumps(acc.state_dict())))
    assert restored.compute() == acc.compute() == summarize(recs)
    acc.reset()
    assert acc.compute() == summarize([])
    with pytest.raises(ValueError):
        MetricAccumulator.from_state_dict({"version": 99, "groups": {}})
