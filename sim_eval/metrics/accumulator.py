"""Streaming, mergeable metric state whose ``compute()`` equals ``summarize`` of the records seen.

The state is sufficient statistics (counts and exact ``Fraction`` sums) for the
whole set, each sample type and each distance bin, so parallel shards merge
cheaply, and merging is exactly associative and commutative.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from fractions import Fraction
from typing import Any

from .functional import (
    DISTANCE_BINS,
    K_STEPS,
    P_THRESHOLDS,
    SAMPLE_TYPES,
    SampleRecord,
    as_record,
    distance_bin,
    existence_outcome,
    p_iou,
    pct,
    siou_at_k,
)

STATE_VERSION = 1
_GROUPS = ("all", *(f"type:{t}" for t in SAMPLE_TYPES), *(f"distance:{b}" for b, _, _ in DISTANCE_BINS))


@dataclass
class _Stats:
    """Sufficient statistics of one group of samples."""

    n: int = 0
    TP: int = 0
    TN: int = 0
    FP: int = 0
    FN: int = 0
    siou_sum: Fraction = Fraction(0)  # sum over samples and k of sIoU@k
    p_iou_sum: Fraction = Fraction(0)
    p_above: list[int] = field(default_factory=lambda: [0] * len(P_THRESHOLDS))
    p_above_target: list[int] = field(default_factory=lambda: [0] * len(P_THRESHOLDS))
    intersection: int = 0  # cIoU sums over non-TN samples
    union: int = 0
    ms_sum: Fraction = Fraction(0)
    ms_n: int = 0
    invalid: int = 0

    def add(self, r: SampleRecord) -> None:
        o = existence_outcome(r.gt_exists, r.pred_exists)
        self.n += 1
        setattr(self, o, getattr(self, o) + 1)
        self.siou_sum += sum((Fraction(siou_at_k(r.iou, o, k)) for k in K_STEPS), Fraction(0))
        p = p_iou(r.iou, o)
        self.p_iou_sum += Fraction(p)
        for i, t in enumerate(P_THRESHOLDS):
            self.p_above[i] += p > t
            self.p_above_target[i] += r.gt_exists and p > t
        if o != "TN":
            self.intersection += r.intersection
            self.union += r.union
        if r.ms is not None:
            self.ms_sum += Fraction(r.ms)
            self.ms_n += 1
        self.invalid += r.invalid

    def merged(self, other: _Stats) -> _Stats:
        out = _Stats()
        for f in fields(_Stats):
            a, b = getattr(self, f.name), getattr(other, f.name)
            setattr(out, f.name, [x + y for x, y in zip(a, b)] if isinstance(a, list) else a + b)
        return out

    def block(self, accuracy: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {"msIoU": pct(self.siou_sum, len(K_STEPS) * self.n)}
        for i, t in enumerate(P_THRESHOLDS):
            out[f"P@{t}"] = pct(self.p_above[i], self.n)
        if accuracy:
            out["accuracy"] = pct(self.TP + self.TN, self.n)
        out["n"] = self.n
        return out

    def to_json(self) -> dict[str, Any]:
        return {f.name: str(v) if isinstance(v := getattr(self, f.name), Fraction) else v for f in fields(_Stats)}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> _Stats:
        kw = {f.name: d[f.name] for f in fields(cls)}
        for name in ("siou_sum", "p_iou_sum", "ms_sum"):
            kw[name] = Fraction(kw[name])
        kw["p_above"], kw["p_above_target"] = list(kw["p_above"]), list(kw["p_above_target"])
        return cls(**kw)


class MetricAccumulator:
    """Accumulates sample records; ``compute()`` == ``summarize(all records seen)``."""

    def __init__(self) -> None:
        self._g: dict[str, _Stats] = {}
        self.reset()

    def reset(self) -> None:
        """Forget every record."""
        self._g = {name: _Stats() for name in _GROUPS}

    def update(self, record: SampleRecord | Mapping[str, Any]) -> None:
        """Add one record (a SampleRecord or a dict with its fields)."""
        r = as_record(record)
        self._g["all"].add(r)
        self._g[f"type:{r.type}"].add(r)
        if r.gt_exists and r.distance_m is not None:
            self._g[f"distance:{distance_bin(r.distance_m)}"].add(r)

    def update_many(self, records: Iterable[SampleRecord | Mapping[str, Any]]) -> None:
        """Add several records."""
        for r in records:
            self.update(r)

    def merge(self, other: MetricAccumulator) -> MetricAccumulator:
        """A new accumulator holding both states (neither input is changed)."""
        out = MetricAccumulator()
        out._g = {name: self._g[name].merged(other._g[name]) for name in _GROUPS}
        return out

    def compute(self) -> dict[str, Any]:
        """The same dict as ``functional.summarize`` (same keys, rules and values)."""
        a = self._g["all"]
        n_target, n_none = a.TP + a.FN, a.TN + a.FP
        out: dict[str, Any] = {"msIoU": pct(a.siou_sum, len(K_STEPS) * a.n)}
        for i, t in enumerate(P_THRESHOLDS):
            out[f"P@{t}"] = pct(a.p_above[i], a.n)
        for i, t in enumerate(P_THRESHOLDS):
            out[f"P@{t}_target"] = pct(a.p_above_target[i], n_target)
        out.update(
            {
                "accuracy": pct(a.TP + a.TN, a.n),
                "gIoU": pct(a.p_iou_sum, a.n),
                "cIoU": pct(a.intersection, a.union),
                "N-acc": pct(a.TN, n_none),
                "T-acc": pct(a.TP, n_target),
                "confusion": {"TP": a.TP, "TN": a.TN, "FP": a.FP, "FN": a.FN},
                "by_type": {t: self._g[f"type:{t}"].block() for t in SAMPLE_TYPES},
                "by_distance": {b: self._g[f"distance:{b}"].block(accuracy=False) for b, _, _ in DISTANCE_BINS},
                "ms_per_sample": float(a.ms_sum / a.ms_n) if a.ms_n else None,
                "invalid_predictions": a.invalid,
                "n": a.n,
            }
        )
        return out

    def state_dict(self) -> dict[str, Any]:
        """Plain JSON-able state (exact sums as "num/den" strings)."""
        return {"version": STATE_VERSION, "groups": {name: s.to_json() for name, s in self._g.items()}}

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Any]) -> MetricAccumulator:
        """Rebuild an accumulator from ``state_dict()`` output."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"unsupported metric state version {state.get('version')!r}")
        out = cls()
        out._g = {name: _Stats.from_json(state["groups"][name]) for name in _GROUPS}
        return out
