"""The rows of a run directory as typed records (docs/runs.md): `EpisodeRow`
(closed loop, one per episode, with a `FrameRecord` per grounding) and
`SampleRow` (open loop, one per sample).

`to_json()` is the object written to results.jsonl; `from_json(obj)` reads
one back and raises `RowError` (one line: the field and what is allowed) for
a row no summary or report could use. A field a row does not have is
`ABSENT` (left out of the JSON, as rows of older versions or failed episodes
lack it), so a row read and written again is the row that was read; keys this
version does not know are kept in `extra`. At the bottom of the harness:
imports nothing from the loops, the run directory or the report."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

ROW_SCHEMA_VERSION = 2          # rows carry it as `schema`; run.json's identity as `row_schema`
STATUSES = ("ok", "policy_error", "sim_error")   # row status classes
TYPES = ("no-target", "single-target", "multi-target")
EXISTENCE = ("TP", "TN", "FP", "FN")
OUTCOMES = ("success", "wrong_stop", "missed", "declined", "false_stop", "collision", "offroad", "timeout")
TIMING = ("wall_s", "sim_ms", "render_ms", "policy_ms", "control_ms", "scoring_ms")   # sim_eval.phase_timing


class _Absent:
    """A field the row does not have (not written)."""

    def __repr__(self) -> str:
        return "ABSENT"

    def __bool__(self) -> bool:
        return False

    def __reduce__(self):            # one ABSENT across processes (rows travel from workers)
        return "ABSENT"


ABSENT = _Absent()


class RowError(ValueError):
    """A row that is not a usable row (one-line reason)."""


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _one_of(name: str, value, allowed: tuple) -> str:
    return f"{name} {value!r} is not one of {', '.join(allowed)}"


def _row_status(obj) -> str:
    """The checks every row passes first (an object with an id and a known status); its status."""
    if not isinstance(obj, dict):
        raise RowError("not a JSON object")
    if not isinstance(obj.get("id"), str) or not obj["id"]:
        raise RowError("no id")
    status = obj.get("status", "ok")
    if status not in STATUSES:
        raise RowError(_one_of("status", status, STATUSES))
    return status


class _Record:
    """to_json / from_json shared by the records: present fields, then `extra`."""

    def to_json(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "extra" or v is ABSENT:
                continue
            if isinstance(v, list) and any(isinstance(x, _Record) for x in v):
                v = [x.to_json() if isinstance(x, _Record) else x for x in v]
            out[f.name] = v
        out.update(self.extra)
        return out

    @classmethod
    def _build(cls, obj: dict):
        names = {f.name for f in fields(cls)} - {"extra"}
        return cls(**{k: v for k, v in obj.items() if k in names},
                   extra={k: v for k, v in obj.items() if k not in names})

    def update(self, values: dict) -> "_Record":
        """Set fields from `values` (keys that are no field go to `extra`), as dict.update would."""
        names = {f.name for f in fields(self)} - {"extra"}
        for k, v in values.items():
            if k in names:
                setattr(self, k, v)
            else:
                self.extra[k] = v
        return self

    def get(self, key: str, default=None):
        """The field's value (also extra keys), `default` if absent: rows read like their JSON."""
        v = getattr(self, key, ABSENT) if key != "extra" else ABSENT
        if v is ABSENT:
            v = self.extra.get(key, ABSENT)
        return default if v is ABSENT else v


@dataclass
class FrameRecord(_Record):
    """One grounding of a closed-loop episode, scored against that frame's ground truth."""

    step: int = ABSENT
    gt_type: str = ABSENT
    pred_exists: bool = ABSENT
    exist_prob: float = ABSENT
    iou: float = ABSENT
    intersection: int = ABSENT
    union: int = ABSENT
    outcome: str = ABSENT               # TP | TN | FP | FN
    invalid: int = ABSENT
    distance_m: float | None = ABSENT   # nearest target region in view
    ms: float = ABSENT                  # the policy call
    pred_polygons: list = ABSENT
    error: str | None = ABSENT          # the failure class of an answered-but-failed call
    server_ms: float = ABSENT           # a remote policy: the server's own time
    ctrl: str = ABSENT                  # the controller's phase after this grounding
    extra: dict = field(default_factory=dict)

    @classmethod
    def scored(cls, step: int, gt_type: str, fields_: dict, exist_prob: float, distance_m, ms: float,
               polygons: list, error: str | None) -> "FrameRecord":
        """A frame from its scoring fields (sim_eval.scoring.score), as the loop records it."""
        return cls(step, gt_type, fields_["pred_exists"], round(float(exist_prob), 4), round(fields_["iou"], 5),
                   fields_["intersection"], fields_["union"], fields_["outcome"], fields_["invalid"], distance_m,
                   round(ms, 3), polygons, error)

    @classmethod
    def from_json(cls, obj, where: str = "frame") -> "FrameRecord":
        if not isinstance(obj, dict):
            raise RowError(f"{where} is not an object")
        for k in ("step", "iou", "intersection", "union"):
            if not is_number(obj.get(k)):
                raise RowError(f"{where}.{k} is missing or not a number")
        if obj.get("gt_type") not in TYPES:
            raise RowError(f"{where}.{_one_of('gt_type', obj.get('gt_type'), TYPES)}")
        if not isinstance(obj.get("pred_exists"), bool):
            raise RowError(f"{where}.pred_exists is missing or not true/false")
        return cls._build(obj)


def metric_sample(frame) -> dict:
    """A frame (record or its JSON) as the metrics' sample record (sim_eval.metrics.SampleRecord's fields):
    the one place closed-loop frames are re-keyed for the open-loop metrics."""
    f = frame.to_json() if isinstance(frame, FrameRecord) else frame
    return {"gt_exists": f["gt_type"] != "no-target", "pred_exists": f["pred_exists"], "iou": f["iou"],
            "intersection": f["intersection"], "union": f["union"], "type": f["gt_type"],
            "distance_m": f.get("distance_m"), "ms": f.get("ms"), "invalid": f.get("invalid", 0)}


def frame_samples(rows) -> list[dict]:
    """The grounded frames of closed-loop rows (records or JSON) as metric sample records."""
    return [metric_sample(f) for r in rows for f in (r.get("frames") or [])]


@dataclass
class EpisodeRow(_Record):
    """One closed-loop episode (docs/runs.md, "Closed-loop rows")."""

    id: str
    family: str = ABSENT
    type: str = ABSENT                  # no-target | single-target | multi-target
    instruction: str = ABSENT
    seed: int = ABSENT
    policy: str | None = ABSENT
    reads_ground_truth: bool = ABSENT
    stress: list = ABSENT
    pair: dict = ABSENT                 # {"id", "role"} of a paired episode
    camera: dict = ABSENT               # the drawn mount and FOV (camera_jitter / camera_mount)
    policy_instruction: str = ABSENT    # what the policy was told, if a stress condition changed it
    solvable: bool | None = ABSENT      # sim_eval.solvability
    solvable_reason: str | None = ABSENT
    status: str = ABSENT                # ok | policy_error | sim_error
    error: str | None = ABSENT
    error_class: str | None = ABSENT
    outcome: str | None = ABSENT
    policy_calls: int = ABSENT
    failed_calls: int = ABSENT
    error_classes: dict = ABSENT
    steps: int = ABSENT
    sim_time_s: float = ABSENT
    time_to_goal_s: float | None = ABSENT
    final_distance_m: float | None = ABSENT
    final_speed_mps: float = ABSENT
    crashed: bool = ABSENT
    target_distance_m: float | None = ABSENT
    frames: list = ABSENT               # FrameRecord per grounding
    goal_trace: list = ABSENT           # [step, x, y]
    trajectory: list = ABSENT           # [x, y, heading, speed] per control step
    regions: list = ABSENT              # target region polygons
    commit_step: int | None = ABSENT
    temporal: dict = ABSENT             # sim_eval.metrics.temporal
    wall_s: float = ABSENT
    sim_ms: float = ABSENT
    render_ms: float = ABSENT
    policy_ms: float = ABSENT
    control_ms: float = ABSENT
    scoring_ms: float = ABSENT
    worker_deaths: int = ABSENT         # a backend's worker died running it this many times
    run: str = ABSENT                   # the run identity's hash (sim_eval.runid)
    schema: int = ABSENT                # ROW_SCHEMA_VERSION
    extra: dict = field(default_factory=dict)

    @classmethod
    def start(cls, spec, scenario_type: str, policy: str | None, reads_ground_truth: bool, stress) -> "EpisodeRow":
        """The fields an episode's row has before it runs (from its ScenarioSpec)."""
        row = cls(spec.id, spec.family, scenario_type, spec.instruction, spec.seed, policy,
                  bool(reads_ground_truth), list(stress or ()))
        if spec.pair is not None:
            row.pair = {"id": spec.pair.id, "role": spec.pair.role}
        return row

    @classmethod
    def failed(cls, spec, scenario_type: str, status: str, error: str, policy: str | None = None,
               reads_ground_truth: bool = False, stress=(), timing: dict | None = None) -> "EpisodeRow":
        """The row of an episode that could not run: `status` sim_error (or policy_error), no outcome,
        no frames; `timing` the phase fields (zero if not given)."""
        return cls.start(spec, scenario_type, policy, reads_ground_truth, stress).ended(status, error, timing)

    def ended(self, status: str, error: str, timing: dict | None = None) -> "EpisodeRow":
        """This row as one that ended before its episode ran (no outcome, no frames)."""
        if status not in STATUSES[1:]:
            raise ValueError(_one_of("status", status, STATUSES[1:]))
        self.status, self.error, self.outcome, self.frames = status, error, None, []
        return self.update(timing or dict.fromkeys(TIMING, 0.0))

    @classmethod
    def from_json(cls, obj, where: str = "row") -> "EpisodeRow":
        """The row `obj` (a results.jsonl object), or RowError saying what is wrong with it."""
        status = _row_status(obj)
        if status == "ok" and obj.get("outcome") not in OUTCOMES:
            raise RowError(_one_of("outcome", obj.get("outcome"), OUTCOMES))
        if obj.get("type") not in TYPES:
            raise RowError(_one_of("type", obj.get("type"), TYPES))
        for key in ("frames", "trajectory", "goal_trace", "regions"):
            if key in obj and not isinstance(obj[key], list):
                raise RowError(f"'{key}' is not a list")
        frames = [FrameRecord.from_json(f, f"frames[{j}]") for j, f in enumerate(obj.get("frames", []))]
        for j, p in enumerate(obj.get("trajectory", [])):
            if not (isinstance(p, list) and len(p) >= 3 and all(is_number(v) for v in p[:3])):
                raise RowError(f"trajectory[{j}] is not [x, y, heading, speed]")
        for j, g in enumerate(obj.get("goal_trace", [])):
            if not (isinstance(g, list) and len(g) == 3 and all(is_number(v) for v in g)):
                raise RowError(f"goal_trace[{j}] is not [step, x, y]")
        for key in ("final_distance_m", "time_to_goal_s", "wall_s", "target_distance_m"):
            if obj.get(key) is not None and not is_number(obj[key]):
                raise RowError(f"'{key}' is not a number")
        row = cls._build(obj)
        if "frames" in obj:
            row.frames = frames
        return row


@dataclass
class SampleRow(_Record):
    """One open-loop sample (docs/runs.md, "Open-loop rows"): the answer scored against the ground truth."""

    id: str
    type: str = ABSENT
    family: str = ABSENT
    instruction: str = ABSENT
    distance_m: float | None = ABSENT
    ms: float | None = ABSENT
    status: str = ABSENT
    error: str | None = ABSENT
    error_class: str | None = ABSENT
    pred_polygons: list = ABSENT
    stress: list = ABSENT
    policy_instruction: str = ABSENT    # what the policy was told, if a stress condition changed it
    camera: dict = ABSENT               # the sample's drawn mount and FOV (camera_mount)
    # the scoring fields (sim_eval.scoring.score)
    gt_exists: bool = ABSENT
    pred_exists: bool = ABSENT
    exist_prob: float | None = ABSENT
    outcome: str = ABSENT               # TP | TN | FP | FN
    iou: float = ABSENT
    intersection: int = ABSENT
    union: int = ABSENT
    invalid: int = ABSENT
    invalid_reasons: list = ABSENT
    n_polygons: int = ABSENT
    traceback: str = ABSENT             # a policy that raised
    policy: str | None = ABSENT
    reads_ground_truth: bool = ABSENT
    worker_deaths: int = ABSENT
    run: str = ABSENT
    schema: int = ABSENT
    extra: dict = field(default_factory=dict)   # sIoU@k, adapters' per-sample fields (mllm_*, raw, server_ms)

    @classmethod
    def scored(cls, sample, said: str, ms: float | None, status: str, error, error_class, polygons: list,
               stress, scoring: dict, adapter: dict | None = None) -> "SampleRow":
        """A sample's row: `said` the instruction as the benchmark has it (the sample's may be stressed),
        `scoring` the fields of sim_eval.scoring.score, `adapter` the policy's per-sample extras."""
        row = cls(sample.id, sample.type, sample.family, said, sample.distance_m, ms, status, error, error_class,
                  polygons, list(stress))
        if sample.instruction != said:
            row.policy_instruction = sample.instruction
        return row.update(adapter or {}).update(scoring)

    @classmethod
    def failed(cls, sample, error: str, scoring: dict, stress=(), policy: str | None = None,
               reads_ground_truth: bool = False, status: str = "sim_error") -> "SampleRow":
        """The row of a sample that could not be evaluated (a worker kept dying): scored as no answer."""
        row = cls(sample.id, sample.type, sample.family, sample.instruction, sample.distance_m, None, status,
                  error, pred_polygons=[])
        row.update(scoring)
        row.policy, row.reads_ground_truth, row.stress = policy, bool(reads_ground_truth), list(stress)
        return row

    @classmethod
    def from_json(cls, obj, where: str = "row") -> "SampleRow":
        """The row `obj` (a results.jsonl object), or RowError saying what is wrong with it."""
        _row_status(obj)
        if obj.get("type") not in TYPES:
            raise RowError(_one_of("type", obj.get("type"), TYPES))
        if obj.get("outcome") not in EXISTENCE:
            raise RowError(_one_of("outcome", obj.get("outcome"), EXISTENCE))
        if not is_number(obj.get("iou")):
            raise RowError("'iou' is missing or not a number")
        if "pred_polygons" in obj and not isinstance(obj["pred_polygons"], list):
            raise RowError("'pred_polygons' is not a list")
        return cls._build(obj)
