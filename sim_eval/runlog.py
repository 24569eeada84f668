"""`results.jsonl`: rows written as they complete (one writer, flushed and
fsynced per row), and read back tolerantly for resume, reports and tools."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Iterator

from envs.safeload import LimitError, safe_json
from sim_eval.rows import atomic_write


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if hasattr(v, "item") and callable(v.item) and getattr(v, "shape", None) == ():
        return _clean(v.item())
    return v


class RowWriter:
    """Appends JSON rows to results.jsonl, flushing and fsyncing each one;
    `write_ms` is the time spent writing (the run's I/O)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.write_ms = 0.0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "a", encoding="utf-8")

    def write(self, row: dict) -> None:
        t = time.perf_counter()
        self._fh.write(json.dumps(_clean(row), sort_keys=True, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.write_ms += (time.perf_counter() - t) * 1000

    def close(self) -> None:
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_rows(path: Path) -> tuple[list[dict], list[str]]:
    """Rows of a results.jsonl (objects with an id, unchecked) and a list of problems (line number and why)."""
    rows, problems = [], []
    path = Path(path)
    if not path.exists():
        return rows, problems
    for i, _, row, why in parse_lines(path.read_bytes()):
        if why is None and not (isinstance(row, dict) and "id" in row):
            why = "not a row (no id)"
        if why is not None:
            problems.append(f"line {i}: {why}")
            continue
        rows.append(row)
    return rows, problems


def parse_lines(data: bytes) -> Iterator[tuple[int, bytes, object, str | None]]:
    """Each non-blank line of a results.jsonl as (line number, raw bytes, parsed object or None, why it
    does not parse or None): the one parser of rows read back (resume, reports). Depth- and
    size-limited (envs.safeload)."""
    lines = data.split(b"\n")
    for i, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            yield i, raw, safe_json(raw.decode("utf-8")), None
        except UnicodeDecodeError:
            yield i, raw, None, "not UTF-8 text"
        except LimitError as exc:
            yield i, raw, None, f"refused ({exc})"
        except json.JSONDecodeError as exc:
            last = i == len(lines) or (i == len(lines) - 1 and not lines[-1])
            yield i, raw, None, f"not JSON ({exc.msg}){' - cut off mid-write?' if last else ''}"


def truncate_partial_last_line(path: Path) -> None:
    """After a kill mid-write, drop an unterminated last line so appends stay valid."""
    path = Path(path)
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(cut)


def write_json(path: Path, obj) -> None:
    """Atomic JSON write (temp file + rename)."""
    atomic_write(path, json.dumps(_clean(obj), indent=2, sort_keys=True, allow_nan=False) + "\n")
