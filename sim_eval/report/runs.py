"""Run directories as the report sees them (docs/runs.md).

A run directory holds `results.jsonl` (the rows, the source of truth) and,
written by this package so that pictures can be made later:

- `scenarios.yaml`: the closed-loop episodes' ScenarioSpecs exactly as they
  ran (camera override applied), so an episode's frames can be re-rendered
  by replaying its recorded trajectory;
- `run.json`: what kind of run it was and, for open-loop runs, where its
  samples came from (an exported dataset or an in-memory split), so sample
  images can be regenerated.

`load_run` reads a directory tolerantly: rows that are not JSON, have no id,
repeat an id or lack the fields a report needs are skipped, each with the
reason, and the report is built from the rest.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from envs.errors import InputError
from envs.safeload import LimitError, safe_yaml
from envs.scenario_file import load_episodes
from sim_eval.rows import (CLOSED, EXISTENCE, OPEN, RESULTS_FILE, RUN_INFO_FILE, SCENARIOS_FILE,  # noqa: F401
                           STATUSES, TYPES, read_run_info, row_polygons, row_problem, write_run_info)
from sim_eval.runlog import parse_lines
from sim_eval.rundir import plain_spec as _plain, save_scenarios  # noqa: F401 (written by the run; names of this module)
from sim_eval.summaries import summarize_episodes, summarize_rows


# --------------------------------------------------------------- scenarios.yaml

def load_scenarios(run_dir) -> tuple[dict, list[str]]:
    """{id: ScenarioSpec} from the run's scenarios.yaml, and problems."""
    import yaml
    from envs.config import ConfigError, from_dict
    from envs.spec import ScenarioSpec
    path = Path(run_dir) / SCENARIOS_FILE
    if not path.exists():
        return {}, []
    try:
        data = safe_yaml(path.read_text())
    except (yaml.YAMLError, OSError, UnicodeDecodeError, LimitError) as exc:
        return {}, [f"{SCENARIOS_FILE}: unreadable ({str(exc).splitlines()[0]}); frames cannot be re-rendered"]
    items = data.get("scenarios") if isinstance(data, dict) else None
    if not isinstance(items, list):
        return {}, [f"{SCENARIOS_FILE}: no 'scenarios' list; frames cannot be re-rendered"]
    out, problems = {}, []
    for i, d in enumerate(items):
        try:
            spec = from_dict(ScenarioSpec, d, f"scenarios[{i}]")
        except (ConfigError, TypeError, ValueError) as exc:
            problems.append(f"{SCENARIOS_FILE}: scenarios[{i}] unusable ({str(exc).splitlines()[0]})")
            continue
        out[spec.id] = spec
    return out, problems


# --------------------------------------------------------------- reading

@dataclass
class RunData:
    path: Path
    name: str
    kind: str                                   # closed-loop | open-loop
    rows: list[dict]
    skipped: list[str] = field(default_factory=list)    # "line N (id X): why"
    notes: list[str] = field(default_factory=list)      # other problems (files, missing rows)
    missing: list[str] = field(default_factory=list)    # episode ids with no row
    info: dict = field(default_factory=dict)
    scenarios: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)

    @property
    def policy(self) -> str:
        return str(self.summary.get("policy") or self.info.get("policy") or self.name)

    @property
    def label(self) -> str:
        return self.name if self.name == self.policy else f"{self.name} ({self.policy})"

    def row(self, rid: str) -> dict | None:
        if getattr(self, "_by_id", None) is None or len(self._by_id) != len(self.rows):
            self._by_id = {r["id"]: r for r in self.rows}
        return self._by_id.get(rid)


def _guess_kind(rows: list[dict]) -> str:
    closed = sum(1 for r in rows if "trajectory" in r or "frames" in r)
    return CLOSED if closed * 2 >= max(1, len(rows)) and closed else OPEN


def _summarize(kind: str, rows: list[dict]) -> dict:
    if kind == CLOSED:
        return summarize_episodes(rows)
    return summarize_rows(rows)


def _suite_fallback(info: dict, notes: list[str]) -> dict:
    """No scenarios.yaml: take the episodes from the suite file run.json names (as it is now)."""
    try:
        specs = load_episodes(info["suite"])
    except Exception as exc:  # noqa: BLE001 - only pictures depend on it
        notes.append(f"no {SCENARIOS_FILE}, and the suite {info['suite']} cannot be loaded "
                     f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); frames cannot be re-rendered")
        return {}
    if isinstance(info.get("episodes"), int):
        specs = specs[:info["episodes"]]
    cam = info.get("camera")
    if isinstance(cam, list) and len(cam) == 2:
        specs = [replace(s, camera=replace(s.camera, width=int(cam[0]), height=int(cam[1]))) for s in specs]
    notes.append(f"no {SCENARIOS_FILE}: frames re-rendered from the suite file {info['suite']} as it is now")
    return {s.id: s for s in specs}


def load_run(run_dir) -> RunData:
    """A run directory's rows (bad ones skipped with reasons), its summary
    recomputed from them, and what is known about how to re-render it.
    Raises ValueError (one line) if `run_dir` is not a run directory at all."""
    path = Path(run_dir)
    if not path.is_dir():
        raise InputError(f"{run_dir}: no such run directory")
    results = path / RESULTS_FILE
    if not results.exists():
        raise InputError(f"{run_dir}: not a run directory (no {RESULTS_FILE})")
    info, note = read_run_info(path)
    notes = [note] if note else []
    parsed, skipped = [], []
    try:
        data = results.read_bytes()
    except OSError as exc:
        raise InputError(f"{results}: cannot read ({exc})") from None
    for i, _, row, why in parse_lines(data):
        if why is not None:
            skipped.append(f"line {i}: {why}")
            continue
        if not isinstance(row, dict):
            skipped.append(f"line {i}: not a JSON object")
            continue
        if not isinstance(row.get("id"), str) or not row["id"]:
            skipped.append(f"line {i}: no id")
            continue
        parsed.append((i, row))
    kind = info.get("kind") if info.get("kind") in (CLOSED, OPEN) else _guess_kind([r for _, r in parsed])
    rows, seen = [], {}
    for i, row in parsed:
        rid = row["id"]
        if rid in seen:
            skipped.append(f"line {i} (id {rid}): repeats the id of line {seen[rid]}; the first is kept")
            continue
        why = row_problem(row, kind)
        if why is None:
            try:                                   # the summary must be computable from the row
                _summarize(kind, [row])
            except Exception as exc:               # noqa: BLE001 - any failure is a reason to skip
                why = f"cannot be summarized ({type(exc).__name__}: {exc})"
        if why is not None:
            skipped.append(f"line {i} (id {rid}): {why}")
            continue
        seen[rid] = i
        rows.append(row)
    scenarios, problems = load_scenarios(path) if kind == CLOSED else ({}, [])
    notes += problems
    if kind == CLOSED and not scenarios and not problems and info.get("suite"):
        scenarios = _suite_fallback(info, notes)
    missing = [sid for sid in scenarios if sid not in seen]
    if kind == OPEN and isinstance(info.get("expected_rows"), int) and info["expected_rows"] > len(rows):
        notes.append(f"{info['expected_rows'] - len(rows)} of {info['expected_rows']} samples have no row "
                     "(interrupted run, or rows skipped)")
    if missing:
        notes.append(f"{len(missing)} episode(s) of {SCENARIOS_FILE} have no row: "
                     + ", ".join(missing[:10]) + (" ..." if len(missing) > 10 else ""))
    summary = _summarize(kind, rows) if rows else {}
    name = info.get("name") or path.resolve().name
    return RunData(path, str(name), kind, rows, skipped, notes, missing, info, scenarios, summary)


def write_closed_run_info(out_dir, suite: str, policy: str, checkpoint: str | None, episodes: int | None,
                          ground_every: int) -> Path:
    """run.json of a `sim-eval run`: the suite's file and draws (`core@7`), so its episodes can be rebuilt."""
    from sim_eval.draws import split_label
    from sim_eval.suites import suite_path
    name, draws = split_label(suite)      # `core@7`: the builder's file and the draws
    return write_run_info(out_dir, {"kind": CLOSED, "policy": policy, "checkpoint": checkpoint,
                                    "suite": str(suite_path(name)), "draws": list(draws) or None,
                                    "episodes": episodes, "ground_every": ground_every, "command": "run"})


def write_open_run_info(out_dir, policy: str, checkpoint: str | None, data: str | None = None,
                        split: str | None = None, n: int | None = None, seed: int = 0,
                        resolution: str | None = None) -> Path:
    """run.json of a `sim-eval eval`: where the samples came from, so images can be regenerated."""
    source = ({"data": str(Path(data).resolve())} if data else
              {"split": split, "n": n, "seed": seed, "resolution": resolution})
    info = {"kind": OPEN, "policy": policy, "checkpoint": checkpoint, "source": source, "command": "eval"}
    if split and n:
        info["expected_rows"] = int(n)
    return write_run_info(out_dir, info)
