"""What a run directory holds, timing and provenance aside: the output that
issue 19's restructuring must leave unchanged. Covers a closed-loop run
(rows, summary.json, run.json), an open-loop run (rows, summary.json,
run.json) and a small dataset export (annotations.json, file digests).
`python -m tests.sim_eval.refactor_fixture` records
tests/sim_eval/data/refactor_fixture.json from the code as it is."""
from __future__ import annotations

import hashlib
import json
import re
import tempfile
from pathlib import Path

import sim_eval
from sim_eval.closed_loop import LoopConfig
from sim_eval.dataset import export_dataset

FIXTURE = Path(__file__).parent / "data" / "refactor_fixture.json"
REPO = str(Path(__file__).resolve().parents[2])     # paths inside the checkout are recorded relative to it
# keys whose values are clocks, paths, versions or hosts, not results
VOLATILE = re.compile(r"(^|_)(ms|s|wall|fps|per_min|per_s|time|seconds|started|finished|created|host|hostname|"
                      r"python|platform|version|versions|git|commit|path|out|dir|cwd|argv|command|pid|elapsed|"
                      r"episodes_per_min|samples_per_s|ms_per_sample|cpu)($|_)")
KEEP = {"sim_time_s", "time_to_goal_s", "final_distance_m", "target_distance_m", "distance_m"}


def _stable(obj):
    """`obj` without volatile keys (recursively), as canonical JSON values."""
    if isinstance(obj, dict):
        return {k: _stable(v) for k, v in obj.items() if k in KEEP or not VOLATILE.search(k)}
    if isinstance(obj, list):
        return [_stable(v) for v in obj]
    if isinstance(obj, str) and obj.startswith(REPO):
        return "<repo>" + obj[len(REPO):]
    return obj


def _rows(path: Path) -> list[dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return sorted((_stable(r) for r in rows), key=lambda r: str(r.get("id")))


def _run_dir(d: Path) -> dict:
    return {"rows": _rows(d / "results.jsonl"),
            "summary": _stable(json.loads((d / "summary.json").read_text())),
            "run": _stable(json.loads((d / "run.json").read_text()))}


def closed_loop_case(tmp: Path) -> dict:
    out = tmp / "closed"
    sim_eval.run_suite("smoke", "oracle", out, episodes=4, loop=LoopConfig(camera_width=320, camera_height=180))
    return _run_dir(out)


def open_loop_case(tmp: Path) -> dict:
    out = tmp / "open"
    sim_eval.evaluate("gennav", sim_eval.benchmark_samples("val", n=6, resolution="320x180"), out)
    return _run_dir(out)


def export_case(tmp: Path) -> dict:
    out = tmp / "export"
    export_dataset(out, "val", n=3, resolution="320x180")
    files = sorted(p for p in out.rglob("*") if p.is_file() and p.name != "annotations.json" and p.suffix != ".md")
    return {"annotations": _stable(json.loads((out / "annotations.json").read_text())),
            "files": {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}}


def record() -> dict:
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        data = {"closed": closed_loop_case(tmp), "open": open_loop_case(tmp), "export": export_case(tmp)}
    return json.loads(json.dumps(data, sort_keys=True))


if __name__ == "__main__":
    data = record()
    FIXTURE.write_text(json.dumps(data, sort_keys=True) + "\n")
    print(FIXTURE, FIXTURE.stat().st_size)
