"""What a run directory holds, at the bottom of the harness (no imports from the
loops or the report): the row fields and their checks, the predicted polygons
as rows store them, and `run.json` (docs/runs.md)."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from envs.safeload import LimitError, safe_json

SCENARIOS_FILE = "scenarios.yaml"
RUN_INFO_FILE = "run.json"
RESULTS_FILE = "results.jsonl"
CLOSED, OPEN = "closed-loop", "open-loop"
STATUSES = ("ok", "policy_error", "sim_error")   # row status classes (docs/runs.md)
TYPES = ("no-target", "single-target", "multi-target")
EXISTENCE = ("TP", "TN", "FP", "FN")
OUTCOMES = ("success", "wrong_stop", "missed", "declined", "false_stop", "collision", "offroad", "timeout")


def row_polygons(polygons) -> list[list[list[float]]]:
    """Predicted polygons as a row stores them: (M, 2) lists rounded to 0.1 px;
    anything that is not a finite (M, 2) array of numbers is left out (it is
    scored as invalid elsewhere and cannot be drawn)."""
    out = []
    for p in polygons or []:
        try:
            a = np.asarray(p, dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if a.ndim == 2 and a.shape[1] == 2 and len(a) and np.isfinite(a).all():
            out.append(np.round(a, 1).tolist())
    return out


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_run_info(out_dir, info: dict) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / RUN_INFO_FILE
    old = read_run_info(out)[0]
    old.update(info)
    _atomic_write(path, json.dumps(old, indent=2, sort_keys=True, default=str) + "\n")
    return path


def read_run_info(run_dir) -> tuple[dict, str | None]:
    path = Path(run_dir) / RUN_INFO_FILE
    if not path.exists():
        return {}, None
    try:
        info = safe_json(path.read_text())
    except (json.JSONDecodeError, OSError, UnicodeDecodeError, LimitError) as exc:
        return {}, f"{RUN_INFO_FILE}: unreadable ({exc}); ignored"
    if not isinstance(info, dict):
        return {}, f"{RUN_INFO_FILE}: not a JSON object; ignored"
    return info, None


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_closed(row: dict) -> str | None:
    if row.get("status", "ok") not in STATUSES:
        return f"status {row.get('status')!r} is not one of {', '.join(STATUSES)}"
    if row.get("status", "ok") == "ok" and row.get("outcome") not in OUTCOMES:
        return f"outcome {row.get('outcome')!r} is not one of {', '.join(OUTCOMES)}"
    if row.get("type") not in TYPES:
        return f"type {row.get('type')!r} is not one of {', '.join(TYPES)}"
    for key in ("frames", "trajectory", "goal_trace", "regions"):
        if key in row and not isinstance(row[key], list):
            return f"'{key}' is not a list"
    for j, f in enumerate(row.get("frames", [])):
        if not isinstance(f, dict):
            return f"frames[{j}] is not an object"
        for k in ("step", "iou", "intersection", "union"):
            if not _num(f.get(k)):
                return f"frames[{j}].{k} is missing or not a number"
        if f.get("gt_type") not in TYPES:
            return f"frames[{j}].gt_type {f.get('gt_type')!r} is not one of {', '.join(TYPES)}"
        if not isinstance(f.get("pred_exists"), bool):
            return f"frames[{j}].pred_exists is missing or not true/false"
    for j, p in enumerate(row.get("trajectory", [])):
        if not (isinstance(p, list) and len(p) >= 3 and all(_num(v) for v in p[:3])):
            return f"trajectory[{j}] is not [x, y, heading, speed]"
    for j, g in enumerate(row.get("goal_trace", [])):
        if not (isinstance(g, list) and len(g) == 3 and all(_num(v) for v in g)):
            return f"goal_trace[{j}] is not [step, x, y]"
    for key in ("final_distance_m", "time_to_goal_s", "wall_s", "target_distance_m"):
        if row.get(key) is not None and not _num(row[key]):
            return f"'{key}' is not a number"
    return None


def _check_open(row: dict) -> str | None:
    if row.get("status", "ok") not in STATUSES:
        return f"status {row.get('status')!r} is not one of {', '.join(STATUSES)}"
    if row.get("type") not in TYPES:
        return f"type {row.get('type')!r} is not one of {', '.join(TYPES)}"
    if row.get("outcome") not in EXISTENCE:
        return f"outcome {row.get('outcome')!r} is not one of {', '.join(EXISTENCE)}"
    if not _num(row.get("iou")):
        return "'iou' is missing or not a number"
    if "pred_polygons" in row and not isinstance(row["pred_polygons"], list):
        return "'pred_polygons' is not a list"
    return None
