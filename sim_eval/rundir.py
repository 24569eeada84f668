"""`RunDir`: an output directory opened for one run (docs/runs.md), and the
one row loop every run goes through (closed or open loop; in-process, local
processes or Ray).

`RunDir.open` checks `--out`, refuses to resume another run (sim_eval.runid),
writes run.json and knows the keys already done; `run` streams a backend's
rows into results.jsonl (one writer, each key once, a line flushed and
fsynced per row); `finish` writes summary.json from exactly the run's rows.
A run killed at any point resumes where its file stops: a half-written last
line is dropped, unusable rows are moved aside and run again."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterable

import yaml
from tqdm import tqdm

from envs.config import to_dict
from envs.safeload import LimitError, safe_yaml
from sim_eval.rows import CLOSED, RESULTS_FILE, SCENARIOS_FILE, atomic_write, read_run_info, write_run_info
from sim_eval.records import ROW_SCHEMA_VERSION
from sim_eval.runid import RunError, RunIdentity, precheck_out, scan_rows
from sim_eval.runlog import RowWriter, truncate_partial_last_line, write_json
from sim_eval.summaries import summarize_episodes, summarize_rows

SUMMARY_FILE = "summary.json"


@dataclass
class RunDir:
    """An opened run directory: where rows go and which keys are done."""

    out: Path
    identity: RunIdentity
    done: dict                      # key -> row (the valid rows of this run)
    rejected: list = field(default_factory=list)   # "line N (id X): why", moved to results.rejected.jsonl
    io_ms: float = 0.0              # time this invocation spent writing rows

    @property
    def results(self) -> Path:
        return self.out / RESULTS_FILE

    @property
    def run_hash(self) -> str:
        return self.identity.hash

    @classmethod
    def open(cls, out_dir, identity: RunIdentity, resume: bool, info: dict | None = None) -> "RunDir":
        """Check `--out` and resume (a directory with rows needs `resume` and the same identity), write
        run.json (the identity and `info`), and read back the rows already done."""
        out = precheck_out(out_dir, resume)
        results = out / RESULTS_FILE
        if results.exists() and results.stat().st_size > 0:
            old, note = read_run_info(out)
            if not isinstance(old.get("identity"), dict):
                raise RunError(f"--resume: {out} has rows but {'an unreadable' if note else 'no'} run identity in "
                               "run.json (written by an older sim-eval?); choose another --out")
            diff = identity.first_difference(old["identity"])
            if diff:
                raise RunError(f"--resume: {out} holds another run: {diff}; choose another --out or the same "
                               "settings")
        write_run_info(out, {"identity": identity.as_dict(), "run_hash": identity.hash, "kind": identity.kind,
                             "policy": identity.policy, **(info or {})})
        truncate_partial_last_line(results)
        done, rejected = scan_rows(results, identity.kind, identity.hash, move_bad=True)
        return cls(out, identity, done, rejected)

    def stamp(self, row: dict) -> dict:
        """A row as written: with this run's hash and the row schema version."""
        if isinstance(row, dict):
            row["run"] = self.run_hash
            row["schema"] = ROW_SCHEMA_VERSION
        return row

    def write_scenarios(self, specs, cfg=None) -> Path:
        """scenarios.yaml: the closed-loop episodes as they run (for reports and replay)."""
        return save_scenarios(self.out, specs, cfg)

    def run(self, backend, job, tasks: Iterable, *, desc: str, unit: str, total: int | None = None,
            quiet: bool = False) -> list:
        """The row loop: every task `(key, payload)` not done yet goes to `backend`; each row that comes
        back is appended (stamped) once per key, in completion order. Returns the tasks' keys in their
        order (done ones included), for `finish`."""
        keys: list = []
        counted: set = set()
        bar = tqdm(total=total, disable=quiet, desc=desc, unit=unit, dynamic_ncols=True)

        def todo():
            for key, payload in tasks:
                keys.append(key)
                if key in self.done:
                    if key not in counted:
                        counted.add(key)
                        bar.update(1)
                    continue
                yield key, payload
        try:
            with RowWriter(self.results) as writer:
                for key, row in backend.map_unordered(job, todo()):
                    if key in self.done:            # a retried task racing its first attempt: the first row wins
                        continue
                    writer.write(self.stamp(row))
                    self.io_ms = writer.write_ms
                    self.done[key] = row
                    counted.add(key)
                    bar.update(1)                   # counts finished rows
                    if isinstance(row, dict):
                        bar.set_postfix_str(str(row.get("outcome") or row.get("status")))
        finally:
            bar.close()
        return keys

    def rows_for(self, ids) -> list[dict]:
        """The run's rows of exactly these ids (in this order; ids without a row are left out), as written."""
        done, _ = scan_rows(self.results, self.identity.kind, self.run_hash, move_bad=False)
        return [done[i] for i in dict.fromkeys(ids) if i in done]

    def finish(self, ids, policy=None) -> dict:
        """summary.json of exactly the run's rows of `ids` (`policy`: names the policy of an open-loop
        summary, a Policy or a backend's info)."""
        rows = self.rows_for(ids)
        if self.identity.kind == CLOSED:
            summary = summarize_episodes(rows, self.io_ms)
        else:
            summary = summarize_rows(rows, policy)
        if self.rejected:
            summary["rejected_rows"] = self.rejected
        write_json(self.out / SUMMARY_FILE, summary)
        return summary


def plain_spec(obj):
    """A spec as a scenario file writes it (None fields left out)."""
    d = to_dict(obj)

    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v
    return strip(d)


def save_scenarios(out_dir, specs, cfg=None) -> Path:
    """Write `scenarios.yaml` (a valid scenario file) with the episodes as they
    run: `cfg`'s camera override (a LoopConfig) is applied. Episodes already
    in the file and not in `specs` are kept (a resumed run with other -n)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    w, h = (getattr(cfg, "camera_width", None), getattr(cfg, "camera_height", None)) if cfg else (None, None)
    if w and h:
        specs = [replace(s, camera=replace(s.camera, width=w, height=h)) for s in specs]
    new = [plain_spec(s) for s in specs]
    ids = {d["id"] for d in new}
    path = out / SCENARIOS_FILE
    old = []
    if path.exists():
        try:
            old = [d for d in (safe_yaml(path.read_text()) or {}).get("scenarios", [])
                   if isinstance(d, dict) and d.get("id") not in ids]
        except (yaml.YAMLError, AttributeError, OSError, LimitError):
            old = []
    header = "# The episodes of this run as they ran (written by sim-eval; used to re-render frames for reports).\n"
    return atomic_write(path, header + yaml.safe_dump({"scenarios": old + new}, sort_keys=False, width=120))
