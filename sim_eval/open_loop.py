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
from typing import Iterable

import cv2
import numpy as np

from envs.raster_area import resize_area
from policies.base import GroundTruth, Observation, Policy
from sim_eval.backends.base import Job, PolicySpec, Worker
from sim_eval.backends.local import InProcessBackend
from sim_eval.dataset import InMemorySplit, load_dataset
from sim_eval.eval_data import item_to_sample, split_row_id
from sim_eval.eval_sample import EvalSample
from sim_eval.errors import UserError
from sim_eval.failures import classify_exception, failed_calls_text, format_errors, meta_error
from sim_eval.metrics.intervals import fmt_ci
from sim_eval.records import SampleRow
from sim_eval.rundir import RunDir
from sim_eval.runid import open_identity, policy_identity
from sim_eval.scoring import failed_row, score
from sim_eval.stress.apply import Stressor, check_open_loop
from sim_eval.stress.camera import camera_values, sample_jitter
from sim_eval.stress.conditions import parse_stress
from sim_eval.stress.shuffle import other_ref, with_others
from sim_eval.summaries import summarize_rows  # noqa: F401 (sim_eval.open_loop's name, read by the report)

SUMMARY_KEYS = ("msIoU", "P@0.1", "P@0.2", "accuracy", "gIoU", "cIoU", "N-acc", "T-acc", "confusion",
                "by_type", "ms_per_sample")


def _sized(buf: np.ndarray | None, w: int, h: int) -> bool:
    return buf is not None and buf.shape[:2] == (int(h), int(w))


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
        # a buffer already at the policy's size (the closed loop's native view, fresh arrays each frame) as is
        rgb = rgb if _sized(rgb, w, h) else resize_area(rgb, (w, h))   # cv2's INTER_AREA, byte for byte
        if depth is not None:
            depth = depth if _sized(depth, w, h) else \
                cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        if road is not None:
            road = road if _sized(road, w, h) else \
                cv2.resize(np.ascontiguousarray(road, np.bool_).view(np.uint8), (w, h),
                           interpolation=cv2.INTER_NEAREST).view(np.bool_)   # 0/1 bytes, no copies
        cam = replace(cam, width=w, height=h)
        sx, sy = W / w, H / h
    gt = None
    if req.ground_truth:
        gt = GroundTruth(sample.gt_exists, tuple(sample.gt_polygons), sample.gt_mask, sample.type,
                         None if sample.gt_amodal_polygons is None else tuple(sample.gt_amodal_polygons))
    return Observation(sample.instruction, rgb if req.rgb else None, cam, depth, road, gt, sample.id), sx, sy


def evaluate_sample(policy: Policy, sample: EvalSample, stress: tuple = (), other=None) -> dict:
    """One row: the policy's answer scored against the sample's ground truth
    (`stress`: conditions on the frame and instruction the policy receives;
    `other`: another sample's frame, for shuffled_image)."""
    said = sample.instruction
    mounted = bool(stress) and parse_stress(list(stress)).has("camera_mount")   # the sample's camera was drawn
    if stress:      # the policy's copy only: the GT fields are shared, untouched
        sample = Stressor(stress, sample.id, sample.camera.fov_deg).sample(sample, 0, None, other)
    obs, sx, sy = make_observation(sample, policy)
    t = time.perf_counter()
    extra = {}   # per-sample record of adapters (e.g. the MLLM's status and raw answer)
    try:
        pred = policy.predict(obs)
        ms = (time.perf_counter() - t) * 1000
        extra = {k: v for k, v in (getattr(pred, "meta", None) or {}).items() if k.startswith("mllm_") or k in ("raw", "server_ms")}
        if sx != 1.0 or sy != 1.0:
            pred = pred.scaled(sx, sy)
        fields, _ = score(pred, sample.gt_mask, sample.gt_exists)
        status, error, error_class = "ok", None, meta_error(pred)
        if error_class is not None:     # the adapter answered no-target because its call failed
            status = "policy_error"
            meta = pred.meta or {}
            error = str(meta.get("mllm_error") or meta.get("policy_error_message") or meta.get("mllm_status")
                        or error_class)
        polys = [np.round(np.asarray(p, dtype=np.float64), 1).tolist() for p in (pred.polygons or [])]
    except Exception as exc:  # a policy that raises: scored by the documented rule, run goes on
        ms = (time.perf_counter() - t) * 1000
        fields = failed_row(sample.gt_mask, sample.gt_exists)
        status, error, error_class = "policy_error", f"{type(exc).__name__}: {exc}", classify_exception(exc)
        polys = []
        tb = traceback.format_exc(limit=3)
        fields["traceback"] = tb[-2000:]
    row = SampleRow.scored(sample, said, ms, status, error, error_class, polys, stress, fields, extra)
    if mounted:
        row.camera = camera_values(sample.camera)
    return row.to_json()


def evaluate(policy: Policy, samples: Iterable[EvalSample], out_dir: str | Path, resume: bool = False,
             total: int | None = None, quiet: bool = False, source: dict | None = None, stress=()) -> dict:
    """Evaluate `policy` on `samples` into `out_dir` (rows, summary.json, run.json), in this process.

    `source` says where the samples come from ({"split", "n", "seed",
    "resolution"} or {"data": DIR}) for the run identity; the summary covers
    exactly the samples given (resumed or not). `stress`: conditions
    (`NAME[:SEVERITY]`) on what the policy receives (sim_eval.stress)."""
    source = source if source is not None else getattr(samples, "source", None)   # eval_data.SampleStream
    st = parse_stress(list(stress))
    check_open_loop(st, (source or {}).get("data"))
    if st.has("camera_mount") and getattr(samples, "camera_mount", None) != st.severity("camera_mount"):
        raise UserError(f"--stress {st.label}: the samples must be rendered through the drawn cameras; allowed on "
                        "samples from eval_samples(split=..., stress=...) under the same condition (sim-eval eval "
                        "--split NAME --n N)")
    tasks = ((s.id, ("sample", s, other)) for s, other in with_others(samples, st.has("shuffled_image")))
    with InProcessBackend(policy) as backend:
        return evaluate_samples(backend, SampleJob(None, st.labels), tasks, out_dir, resume, source, total, quiet)


def evaluate_samples(backend, job: "SampleJob", tasks: Iterable, out_dir, resume: bool = False,
                     source: dict | None = None, total: int | None = None, quiet: bool = False,
                     checkpoint: str | None = None) -> dict:
    """Tasks `(sample id, sample reference)` run as `job` on `backend` into `out_dir`; the summary
    of exactly those samples."""
    backend.start(job)
    info = backend.info
    pol = policy_identity(info.get("describe"), info.get("policy"), checkpoint)
    run = RunDir.open(out_dir, open_identity(pol, source, job.stress), resume, open_run_info(pol, source, total))
    where = "" if backend.name == "in-process" else f" [{backend.name} x{backend.workers}]"
    keys = run.run(backend, job, tasks, desc=f"eval {info.get('policy')}{where}", unit="sample", total=total,
                   quiet=quiet)
    return run.finish(keys, info)


def open_run_info(pol: dict, source: dict | None, total: int | None) -> dict:
    """run.json fields the report reads (kind, policy, checkpoint, source, expected rows)."""
    info = {"checkpoint": pol["checkpoint"], "command": "eval"}
    if source:
        info["source"] = ({"data": str(Path(source["data"]).resolve())} if source.get("data") else
                          {k: source.get(k) for k in ("split", "n", "seed", "resolution")})
    if total is not None:
        info["expected_rows"] = int(total)
    return info


@dataclass
class SampleJob(Job):
    """Open-loop samples: payload is a sample reference (see `load_sample`),
    row = evaluate_sample's plus the policy fields."""

    policy: PolicySpec | None
    stress: tuple = ()        # stress conditions (sim_eval.stress)
    count: int = 0            # samples in the run (shuffled_image names the other sample by index)
    kind = "sample"
    prefetch = 2

    def run(self, worker: Worker, ref) -> dict:
        sample = load_sample(ref, worker.cache, self.stress)
        other = None
        if ref[0] == "sample" and len(ref) > 2:       # in-process: the other sample's frame comes along
            other = ref[2]
        elif "shuffled_image" in self.stress:
            oref = other_ref(ref, self.count)
            other = (lambda: load_sample(oref, worker.cache, self.stress).rgb) if oref is not None else None
        row = evaluate_sample(worker.policy, sample, self.stress, other)
        row["policy"] = worker.policy.name
        row["reads_ground_truth"] = bool(worker.policy.requirements.ground_truth)
        return row

    def failure_row(self, key, ref, error: str, info: dict) -> dict:
        s = load_sample(ref, {}, self.stress)
        row = SampleRow.failed(s, error, failed_row(s.gt_mask, s.gt_exists), self.stress, info.get("policy"),
                               bool(info.get("reads_ground_truth")))
        if parse_stress(list(self.stress)).has("camera_mount"):
            row.camera = camera_values(s.camera)
        return row.to_json()


def load_sample(ref, cache: dict, stress=()) -> EvalSample:
    """An EvalSample from a reference: ("sample", EvalSample[, other]) as is;
    ("split", split, n, seed, resolution, index) generated (deterministic;
    under camera_mount in `stress`, through the sample's drawn camera);
    ("data", directory, index) read from an exported dataset."""
    kind = ref[0]
    if kind == "sample":
        return ref[1]
    if kind == "split":
        _, split, n, seed, resolution, index = ref
        mount = parse_stress(list(stress)).severity("camera_mount")
        key = ("split", split, n, seed, resolution, mount)
        if key not in cache:
            cache[key] = InMemorySplit(split, n=n, seed=seed, resolution=resolution)
            cache[key].jitter = sample_jitter(stress, cache[key].camera)
        sample = item_to_sample(cache[key][index])
        sample.id = split_row_id(sample.id, seed)      # the row id (as in-process evaluation names it)
        return sample
    if kind == "data":
        _, root, index = ref
        key = ("data", root)
        if key not in cache:
            cache[key] = load_dataset(root)
        return item_to_sample(cache[key][index])
    raise ValueError(f"unknown sample reference {kind!r}")


def _fmt(v, digits=2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def format_table(entries: list[tuple[str, dict]]) -> str:
    """A table like the paper's Table 1, each figure with its 95% interval; methods that read ground truth are marked."""
    c = lambda s, k: fmt_ci(s.get(k), s.get(f"{k}_ci"), 2)  # noqa: E731
    head = (f"{'Method':28s} {'msIoU':>23s} {'P@0.1':>23s} {'P@0.2':>23s} {'Acc':>23s} {'gIoU':>23s} "
            f"{'ms/sample':>10s} {'failed calls':>14s}")
    lines = [head, "-" * len(head)]
    for name, s in entries:
        label = name + (" [reads GT]" if s.get("reads_ground_truth") else "")
        failed = failed_calls_text(s)
        lines.append(f"{label:28s} {c(s, 'msIoU'):>23s} {c(s, 'P@0.1'):>23s} {c(s, 'P@0.2'):>23s} "
                     f"{c(s, 'accuracy'):>23s} {c(s, 'gIoU'):>23s} {_fmt(s.get('ms_per_sample')):>10s} "
                     f"{failed:>14s}")
    lines.append(f"{'':28s} N-acc {c(entries[-1][1], 'N-acc') if entries else '-'}, "
                 f"T-acc {c(entries[-1][1], 'T-acc') if entries else '-'}" if len(entries) == 1 else "")
    return "\n".join(line for line in lines if line)


def format_breakdown(summary: dict) -> str:
    c = lambda s, k: fmt_ci(s.get(k), s.get(f"{k}_ci"), 2)  # noqa: E731
    lines = [f"{'type':16s} {'n':>5s} {'msIoU':>23s} {'P@0.2':>23s} {'Acc':>23s}"]
    for t, s in (summary.get("by_type") or {}).items():
        lines.append(f"{t:16s} {s.get('n', 0):>5d} {c(s, 'msIoU'):>23s} {c(s, 'P@0.2'):>23s} "
                     f"{c(s, 'accuracy'):>23s}")
    for b, s in (summary.get("by_distance") or {}).items():
        lines.append(f"{'dist ' + b + ' m':16s} {s.get('n', 0):>5d} {c(s, 'msIoU'):>23s} "
                     f"{c(s, 'P@0.2'):>23s} {'':>23s}")
    lines.append(f"invalid predictions: {summary.get('invalid_predictions', 0)}; status: {summary.get('status_counts')}")
    lines.append(format_errors(summary))
    return "\n".join(lines)

