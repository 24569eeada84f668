"""What a run directory holds, at the bottom of the harness (no imports from the
loops or the report): its files, the row record of each kind of run and why a
row is not usable (sim_eval.records), the predicted polygons as rows store
them, `run.json`, and the one atomic file write (docs/runs.md)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from envs.safeload import LimitError, safe_json
from sim_eval.records import (EXISTENCE, OUTCOMES, STATUSES, TYPES, EpisodeRow, RowError,  # noqa: F401 (names of
                              SampleRow)                                                   # this module before)

SCENARIOS_FILE = "scenarios.yaml"
RUN_INFO_FILE = "run.json"
RESULTS_FILE = "results.jsonl"
CLOSED, OPEN = "closed-loop", "open-loop"
RECORDS = {CLOSED: EpisodeRow, OPEN: SampleRow}     # the row record of each kind of run


def row_problem(row, kind: str) -> str | None:
    """Why `row` (a results.jsonl object) is not a row of a `kind` run, in one line; None if it is."""
    try:
        RECORDS[kind].from_json(row)
    except RowError as exc:
        return str(exc)
    return None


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


def atomic_write(path, data: str | bytes) -> Path:
    """Write `path` whole or not at all (a temp file beside it, then a rename): a
    run killed mid-write leaves the old file, never half a new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(data, bytes):
        tmp.write_bytes(data)
    else:
        tmp.write_text(data, encoding="utf-8")
    os.replace(tmp, path)
    return path


def write_run_info(out_dir, info: dict) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / RUN_INFO_FILE
    old = read_run_info(out)[0]
    old.update(info)
    atomic_write(path, json.dumps(old, indent=2, sort_keys=True, default=str) + "\n")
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
