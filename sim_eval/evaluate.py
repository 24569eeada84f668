"""Open-loop evaluation: run a policy over benchmark samples, score every
answer, write `results.jsonl` as it goes and `summary.json` from the rows.

Rows are the source of truth: the summary is always recomputed from them, and
`resume=True` skips the samples whose rows are already there.
"""
from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from envs.spec import CameraSpec
from policies.base import GroundTruth, Observation, Policy
from sim_eval.metrics import summarize
from sim_eval.runlog import RowWriter, read_rows, truncate_partial_last_line, write_json
from sim_eval.scoring import failed_row, score

SUMMARY_KEYS = ("msIoU", "P@0.1", "P@0.2", "accuracy", "gIoU", "cIoU", "N-acc", "T-acc", "confusion",
                "by_type", "ms_per_sample")


@dataclass
class EvalSample:
    """What evaluation needs of one benchmark sample."""

    id: str
    type: str
    family: str
    instruction: str
    rgb: np.ndarray
    depth: np.ndarray | None
    road: np.ndarray | None
    gt_mask: np.ndarray
    gt_polygons: list[np.ndarray]
    camera: CameraSpec
    distance_m: float | None = None

    @property
    def gt_exists(self) -> bool:
        return self.type != "no-target"


def make_observation(sample: EvalSample, policy: Policy) -> tuple[Observation, float, float]:
    """The observation a policy asked for, and the factors that map its pixel
    coordinates back to the sample's resolution."""
    req = policy.requirements
    H, W = sample.gt_mask.shape
    cam = sample.camera
    rgb, depth, road = sample.rgb, sample.depth if req.depth else None, sample.road if req.road else None
    sx = sy = 1.0
    if req.resolution is not None and tuple(req.resolution) != (W, H):
        w, h = req.resolution
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        if depth is not None:
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        if road is not None:
            road = cv2.resize(road.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        cam = replace(cam, width=w, height=h)
        sx, sy = W / w, H / h
    gt = None
    if req.ground_truth:
        gt = GroundTruth(sample.gt_exists, tuple(sample.gt_polygons), sample.gt_mask, sample.type)
    return Observation(sample.instruction, rgb if req.rgb else None, cam, depth, road, gt, sample.id), sx, sy


def evaluate_sample(policy: Policy, sample: EvalSample) -> dict:
    """One row: the policy's answer scored against the sample's ground truth."""
    obs, sx, sy = make_observation(sample, policy)
    t = time.perf_counter()
    extra = {}   # per-sample record of adapters (e.g. the MLLM's status and raw answer)
    try:
        pred = policy.predict(obs)
        ms = (time.perf_counter() - t) * 1000
        extra = {k: v for k, v in (getattr(pred, "meta", None) or {}).items() if k.startswith("mllm_") or k == "raw"}
        if sx != 1.0 or sy != 1.0:
            pred = pred.scaled(sx, sy)
        fields, _ = score(pred, sample.gt_mask, sample.gt_exists)
        status, error = "ok", None
        polys = [np.round(np.asarray(p, dtype=np.float64), 1).tolist() for p in (pred.polygons or [])]
    except Exception as exc:  # a policy that raises: scored by the documented rule, run goes on
        ms = (time.perf_counter() - t) * 1000
        fields = failed_row(sample.gt_mask, sample.gt_exists)
        status, error = "policy_error", f"{type(exc).__name__}: {exc}"
        polys = []
        tb = traceback.format_exc(limit=3)
        fields["traceback"] = tb[-2000:]
    return {"id": sample.id, "type": sample.type, "family": sample.family, "instruction": sample.instruction,
            "distance_m": sample.distance_m, "ms": ms, "status": status, "error": error,
            "pred_polygons": polys, **extra, **fields}


def summarize_rows(rows: list[dict], policy: Policy | None = None) -> dict:
    """summary.json content, computed from rows only."""
    summary = summarize(rows)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.get("status", "ok")] = counts.get(r.get("status", "ok"), 0) + 1
    summary["status_counts"] = counts
    if policy is not None:
        summary["policy"] = policy.name
        summary["reads_ground_truth"] = bool(policy.requirements.ground_truth)
    elif rows:
        summary["policy"] = rows[0].get("policy")
        summary["reads_ground_truth"] = bool(rows[0].get("reads_ground_truth"))
    return summary


def evaluate(policy: Policy, samples: Iterable[EvalSample], out_dir: str | Path, resume: bool = False,
             total: int | None = None, quiet: bool = False) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.jsonl"
    if results.exists() and not resume:
        if results.stat().st_size > 0:
            raise ValueError(f"{results} exists; pass --resume to continue it or choose another --out")
    truncate_partial_last_line(results)
    done_rows, _ = read_rows(results)
    done = {r["id"] for r in done_rows}
    from tqdm import tqdm
    bar = tqdm(total=total, disable=quiet, desc=f"eval {policy.name}", unit="sample", dynamic_ncols=True)
    with RowWriter(results) as writer:
        for sample in samples:
            bar.update(1)
            if sample.id in done:
                continue
            row = evaluate_sample(policy, sample)
            row["policy"] = policy.name
            row["reads_ground_truth"] = bool(policy.requirements.ground_truth)
            writer.write(row)
            done.add(sample.id)
    bar.close()
    rows, problems = read_rows(results)
    summary = summarize_rows(rows, policy)
    if problems:
        summary["skipped_rows"] = problems
    write_json(out / "summary.json", summary)
    return summary


def _fmt(v, digits=2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def format_table(entries: list[tuple[str, dict]]) -> str:
    """A table like the paper's Table 1; methods that read ground truth are marked."""
    head = f"{'Method':28s} {'msIoU':>7s} {'P@0.1':>7s} {'P@0.2':>7s} {'Acc':>7s} {'gIoU':>7s} {'ms/sample':>10s}"
    lines = [head, "-" * len(head)]
    for name, s in entries:
        label = name + (" [reads GT]" if s.get("reads_ground_truth") else "")
        lines.append(f"{label:28s} {_fmt(s.get('msIoU')):>7s} {_fmt(s.get('P@0.1')):>7s} {_fmt(s.get('P@0.2')):>7s} "
                     f"{_fmt(s.get('accuracy')):>7s} {_fmt(s.get('gIoU')):>7s} {_fmt(s.get('ms_per_sample')):>10s}")
    return "\n".join(lines)


def format_breakdown(summary: dict) -> str:
    lines = [f"{'type':16s} {'n':>5s} {'msIoU':>7s} {'P@0.2':>7s} {'Acc':>7s}"]
    for t, s in (summary.get("by_type") or {}).items():
        lines.append(f"{t:16s} {s.get('n', 0):>5d} {_fmt(s.get('msIoU')):>7s} {_fmt(s.get('P@0.2')):>7s} "
                     f"{_fmt(s.get('accuracy')):>7s}")
    for b, s in (summary.get("by_distance") or {}).items():
        lines.append(f"{'dist ' + b + ' m':16s} {s.get('n', 0):>5d} {_fmt(s.get('msIoU')):>7s} "
                     f"{_fmt(s.get('P@0.2')):>7s} {'':>7s}")
    lines.append(f"invalid predictions: {summary.get('invalid_predictions', 0)}; status: {summary.get('status_counts')}")
    return "\n".join(lines)


def iter_limit(it: Iterable, n: int | None) -> Iterator:
    for i, x in enumerate(it):
        if n is not None and i >= n:
            return
        yield x
