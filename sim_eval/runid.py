"""Run identity and safe resume (docs/runs.md).

`run.json` records what defines a run (`RunIdentity`): its kind, the policy
(as it describes itself, and its checkpoint's content hash), the suite or the
sample source with its seed, the resolution, the controller and loop
settings, stress conditions, the sim-eval version and the row schema version.
Every row carries the identity's hash (`run`). Which episodes or samples a
run covers (`--episodes N`, `--n N`) is its selection, not its identity: a
resumed run may ask for more or fewer, and its summary covers exactly those.

`sim_eval.rundir.RunDir.open` is what every run (CLI, `run_suite`,
`evaluate`, the parallel backends) calls before any work: it checks `--out`,
refuses to resume a run with another identity (naming the first field that
differs), writes run.json, and reads back the rows already done. A row is
done only if it parses into the row record (sim_eval.records) and carries
this run's hash; other lines are moved to `results.rejected.jsonl` and their
episodes run again.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from sim_eval.errors import UserError
from sim_eval.records import ROW_SCHEMA_VERSION
from sim_eval.rows import CLOSED, OPEN, RESULTS_FILE, STATUSES, atomic_write, row_problem
from sim_eval.runlog import parse_lines
from sim_eval.summaries import summarize_episodes, summarize_rows

REJECTED_FILE = "results.rejected.jsonl"


class RunError(UserError):
    """A run directory that cannot be used as asked (one line, exit 2)."""


def sim_eval_version() -> str:
    try:
        from importlib.metadata import version
        return version("sim-eval")
    except Exception:  # noqa: BLE001 - not installed: still a valid run
        return "unknown"


_SHA_CACHE: dict[tuple, str] = {}


def file_sha256(path) -> str | None:
    """Content hash of a file (None if there is no such file); cached per (path, size, mtime)."""
    if not path:
        return None
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        return None
    if not p.is_file():
        return None
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _SHA_CACHE:
        h = hashlib.sha256()
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        _SHA_CACHE[key] = h.hexdigest()
    return _SHA_CACHE[key]


def _plain(obj):
    return json.loads(json.dumps(obj, sort_keys=True, default=str))


@dataclass(frozen=True)
class RunIdentity:
    """What defines a run; two runs with equal identities may share a directory."""

    kind: str                          # closed-loop | open-loop
    policy: str
    policy_config: dict = field(default_factory=dict)   # Policy.describe() without name and checkpoint path
    checkpoint_sha256: str | None = None
    suite: str | None = None           # closed loop: the suite name or file
    split: str | None = None           # open loop, generated: the split ...
    seed: int | None = None            # ... and its seed
    data_sha256: str | None = None     # open loop, a dataset directory: its annotations.json hash
    resolution: str | None = None      # WxH, or None for the suite's / dataset's own
    controller: dict = field(default_factory=dict)
    loop: dict = field(default_factory=dict)
    stress: tuple = ()
    sim_eval_version: str = ""
    row_schema: int = ROW_SCHEMA_VERSION

    def as_dict(self) -> dict:
        return _plain(asdict(self))

    @property
    def hash(self) -> str:
        return hashlib.sha256(json.dumps(self.as_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def first_difference(self, other: dict) -> str | None:
        """The first field (in declaration order) whose value differs from `other`'s, with both values."""
        mine = self.as_dict()
        for name in (f.name for f in fields(self)):
            if mine[name] != other.get(name):
                return f"{name} differs (this run: {_short(other.get(name))}; now: {_short(mine[name])})"
        return None


def _short(v) -> str:
    text = json.dumps(v, sort_keys=True, default=str)
    return text if len(text) <= 120 else text[:117] + "..."


def policy_identity(describe: dict | None, name: str | None = None, checkpoint: str | None = None) -> dict:
    """policy, policy_config and checkpoint fields from a policy's describe()."""
    d = dict(describe or {})
    name = str(d.pop("name", None) or name or "policy")
    ckpt = d.pop("checkpoint", None) or checkpoint
    return {"policy": name, "policy_config": _plain(d), "checkpoint": None if ckpt is None else str(ckpt),
            "checkpoint_sha256": file_sha256(ckpt)}


def describe_policy(policy) -> dict:
    d = policy.describe() if hasattr(policy, "describe") else {"name": getattr(policy, "name", "policy")}
    if "checkpoint" not in d and getattr(policy, "checkpoint", None):
        d["checkpoint"] = policy.checkpoint
    return d


def closed_identity(pol: dict, cfg, suite: str | None = None, view_matters: bool = True) -> RunIdentity:
    """`view_matters`: the policy may get a policy view (it declares a
    resolution); the view is recorded only then, and
    only when native (a resized run has the identity of runs made before the
    option existed)."""
    from envs.config import to_dict
    res = f"{cfg.camera_width}x{cfg.camera_height}" if cfg.camera_width and cfg.camera_height else None
    return RunIdentity(CLOSED, pol["policy"], pol["policy_config"], pol["checkpoint_sha256"], suite=suite,
                       resolution=res, controller=to_dict(cfg.controller),
                       loop={"ground_every": cfg.ground_every, "policy_timeout_s": cfg.policy_timeout_s,
                             "pass_margin_m": cfg.pass_margin_m,
                             **({"render_at_policy_resolution": True}
                                if view_matters and getattr(cfg, "render_at_policy_resolution", False) else {})},
                       stress=tuple(getattr(cfg, "stress", ())), sim_eval_version=sim_eval_version())


def suite_label(suite) -> str | None:
    """A shipped suite by name, a file by its absolute path."""
    if suite is None:
        return None
    from sim_eval.suites import SUITE_DIR
    p = Path(suite)
    if p.suffix in (".yaml", ".yml", ".json") and p.resolve().parent == SUITE_DIR.resolve():
        return p.stem
    if p.suffix in (".yaml", ".yml", ".json"):
        return str(p.resolve())
    return str(suite)


def open_identity(pol: dict, source: dict | None, stress: tuple = ()) -> RunIdentity:
    source = source or {}
    data_sha = None
    if source.get("data"):
        data_sha = file_sha256(Path(source["data"]) / "annotations.json")
    return RunIdentity(OPEN, pol["policy"], pol["policy_config"], pol["checkpoint_sha256"],
                       split=source.get("split"), seed=source.get("seed") if source.get("split") else None,
                       data_sha256=data_sha, resolution=source.get("resolution") if source.get("split") else None,
                       stress=tuple(stress), sim_eval_version=sim_eval_version())


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise RunError(f"--seed {seed}: must be a non-negative integer")
    return seed


def check_out(out_dir) -> Path:
    """`--out` as a usable directory: not empty, not a file, creatable."""
    if out_dir is None or not str(out_dir).strip():
        raise RunError("--out '': give a directory path")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out}: is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"--out {out}: cannot create the directory ({exc.strerror or type(exc).__name__})") from None
    if not os.access(out, os.W_OK):
        raise RunError(f"--out {out}: the directory is not writable")
    return out


def precheck_out(out_dir, resume: bool) -> Path:
    """The cheap part of opening a run (sim_eval.rundir), also before workers start: `--out` usable,
    rows there only with --resume."""
    out = check_out(out_dir)
    results = out / RESULTS_FILE
    if results.exists() and results.stat().st_size > 0 and not resume:
        raise RunError(f"{results} exists; pass --resume to continue it or choose another --out")
    return out


def check_row(row, kind: str, run_hash: str | None) -> str | None:
    """Why `row` is not a usable row of this run (None: it is)."""
    if not isinstance(row, dict):
        return "not a JSON object"
    if not isinstance(row.get("id"), str) or not row["id"]:
        return "no id"
    if row.get("status") not in STATUSES:
        return f"status {row.get('status')!r} is not one of {', '.join(STATUSES)}"
    why = row_problem(row, kind)
    if why:
        return why
    if run_hash is not None and row.get("run") != run_hash:
        return f"written by another run (run {row.get('run')!r}, this run {run_hash})"
    try:
        if kind == CLOSED:
            summarize_episodes([row])
        else:
            summarize_rows([row])
    except Exception as exc:  # noqa: BLE001 - a row the summary cannot read is not a row
        return f"cannot be summarized ({type(exc).__name__}: {exc})"
    return None


def scan_rows(results: Path, kind: str, run_hash: str | None, move_bad: bool = False) -> tuple[dict, list[str]]:
    """({id: row} of the good rows (the first of each id), reasons for the bad
    lines). With `move_bad`, bad lines go to results.rejected.jsonl and
    results.jsonl keeps the good ones only."""
    results = Path(results)
    if not results.exists():
        return {}, []
    good: dict = {}
    keep, bad, reasons = [], [], []
    for i, raw, row, why in parse_lines(results.read_bytes()):
        why = why or check_row(row, kind, run_hash)
        if why is None and row["id"] in good:
            why = "repeats an id of an earlier line"
        if why is not None:
            rid = row.get("id") if isinstance(row, dict) else None
            reasons.append(f"line {i}{f' (id {rid})' if isinstance(rid, str) else ''}: {why}")
            bad.append(raw)
            continue
        good[row["id"]] = row
        keep.append(raw)
    if move_bad and bad:
        with open(results.with_name(REJECTED_FILE), "ab") as fh:
            fh.write(b"".join(b + b"\n" for b in bad))
        atomic_write(results, b"".join(k + b"\n" for k in keep))
    return good, reasons
