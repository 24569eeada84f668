"""Execution backends: local processes and Ray give the in-process rows and
summary; dead workers are retried, rows are written once; resume after a
killed driver; bad backend input fails in one line before any work."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from policies.registry import make_policy
from sim_eval.backends import (BackendError, EpisodeJob, PolicySpec, check_backend, evaluate_parallel,
                               export_dataset_parallel, run_parallel)
from sim_eval.backends.base import Attempts, TaskQueue
from sim_eval.backends.local import InProcessBackend, ProcessBackend
from sim_eval.backends.testing import arm, crashes
from sim_eval.cli import main
from sim_eval.closed_loop import LoopConfig
from sim_eval.open_loop import evaluate
from sim_eval.eval_data import eval_samples
from sim_eval.run import load_episodes, run_suite
from sim_eval.rundir import RunDir
from sim_eval.runid import RunIdentity
from sim_eval.runlog import read_rows
from sim_eval.suites import suite_path

CFG = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0)
TIMING = {"wall_s", "sim_ms", "render_ms", "policy_ms", "control_ms", "scoring_ms"}
SUMMARY_TIMING = {"io_ms", "episodes_per_min", "time_split", "policy_ms_per_frame", "ms_per_sample"}
CRASH = "sim_eval.backends.testing:crash_policy"


def clean(row: dict, drop=()) -> dict:
    r = {k: v for k, v in row.items() if k not in TIMING and k not in drop and k != "ms"}
    if "frames" in r:
        r["frames"] = [{k: v for k, v in f.items() if k != "ms"} for f in r["frames"]]
    return r


def rows_by_id(out: Path, drop=()) -> dict:
    rows, problems = read_rows(Path(out) / "results.jsonl")
    assert not problems
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids)), f"duplicate rows: {ids}"
    return {r["id"]: clean(r, drop) for r in rows}


def summary_wo_timing(s: dict) -> dict:
    return {k: v for k, v in s.items() if k not in SUMMARY_TIMING}


@pytest.fixture(scope="module")
def specs():
    return load_episodes(suite_path("smoke"), 4)


@pytest.fixture(scope="module")
def reference(specs, tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc")
    summary = run_suite(specs, make_policy("oracle"), out, cfg=CFG, quiet=True)
    return rows_by_id(out), summary


@pytest.fixture(scope="module")
def markers(tmp_path_factory):
    return tmp_path_factory.mktemp("markers")


@pytest.fixture(scope="module")
def crashable(markers):
    """oracle, unless an episode is armed to kill its worker (sim_eval.backends.testing)."""
    return PolicySpec("oracle", factory=CRASH, options={"marker_dir": str(markers)})


@pytest.fixture(scope="module")
def local2(crashable):
    be = ProcessBackend(2)
    be.start(EpisodeJob(crashable, CFG))       # started once, shared by the local tests below
    yield be
    be.close()


@pytest.fixture(scope="module")
def ray_cluster():
    pytest.importorskip("ray")
    from sim_eval.backends.ray_backend import import_ray
    ray = import_ray()
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=256 * 2 ** 20, logging_level="warning")
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def ray2(ray_cluster, crashable):
    from sim_eval.backends.ray_backend import RayBackend
    be = RayBackend(2)
    be.start(EpisodeJob(crashable, CFG))
    yield be
    be.close()


# ---------------------------------------------------------------------------
# same rows whatever the backend
# ---------------------------------------------------------------------------

def test_local_processes_give_the_in_process_rows(specs, reference, local2, crashable, tmp_path):
    summary = run_parallel(specs, crashable, tmp_path, backend=local2, cfg=CFG, quiet=True)
    ref_rows, ref_summary = reference
    assert rows_by_id(tmp_path) == ref_rows
    assert summary_wo_timing(summary) == summary_wo_timing(ref_summary)
    assert json.loads((tmp_path / "summary.json").read_text())["n"] == 4
    assert (tmp_path / "scenarios.yaml").exists()


# (before any test that holds the ray2 actors: the cluster has 2 CPUs)
def test_ray_dataset_export_is_byte_identical(ray_cluster, tmp_path):
    kw = dict(split="val", n=4, seed=2, resolution="320x180")
    export_dataset_parallel(tmp_path / "local", **kw)
    export_dataset_parallel(tmp_path / "ray", backend="ray", workers=2, **kw)
    files = sorted(p.relative_to(tmp_path / "local") for p in (tmp_path / "local").rglob("*") if p.is_file())
    assert len(files) == 2 + 4 * 4
    for rel in files:
        assert (tmp_path / "ray" / rel).read_bytes() == (tmp_path / "local" / rel).read_bytes(), rel


def test_ray_gives_the_in_process_rows(specs, reference, ray2, crashable, tmp_path):
    summary = run_parallel(specs, crashable, tmp_path, backend=ray2, cfg=CFG, quiet=True)
    ref_rows, ref_summary = reference
    assert rows_by_id(tmp_path) == ref_rows
    assert summary_wo_timing(summary) == summary_wo_timing(ref_summary)


def test_local_processes_give_the_in_process_eval_rows(tmp_path):
    kw = dict(split="test", n=6, seed=3, resolution="320x180")
    samples, total = eval_samples(**kw)
    ref = evaluate(make_policy("oracle"), samples, tmp_path / "a", total=total, quiet=True)
    par = evaluate_parallel("oracle", tmp_path / "b", workers=2, quiet=True, **kw)
    assert rows_by_id(tmp_path / "b") == rows_by_id(tmp_path / "a")
    assert summary_wo_timing(par) == summary_wo_timing(ref)


# ---------------------------------------------------------------------------
# dead workers
# ---------------------------------------------------------------------------

def test_killed_local_worker_is_retried_and_every_row_written_once(specs, reference, local2, crashable, markers,
                                                                   tmp_path):
    arm(markers, "smoke-002", times=1)
    old = set(local2.pids())
    run_parallel(specs, crashable, tmp_path, backend=local2, cfg=CFG, quiet=True)
    assert crashes(markers, "smoke-002") == 1            # a worker really died mid-episode...
    assert set(local2.pids()) != old                     # ...and was replaced
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(lines) == 4
    raw = {r["id"]: r for r in read_rows(tmp_path / "results.jsonl")[0]}
    assert raw["smoke-002"]["worker_deaths"] == 1 and raw["smoke-002"]["status"] == "ok"
    assert rows_by_id(tmp_path, drop={"worker_deaths"}) == reference[0]


def test_ray_actor_death_exhausting_retries_gives_a_sim_error_row(specs, reference, ray2, crashable, markers,
                                                                  tmp_path):
    arm(markers, "smoke-003", times=1)
    ray2.retries = 0
    try:
        summary = run_parallel(specs, crashable, tmp_path, backend=ray2, cfg=CFG, quiet=True)
    finally:
        ray2.retries = 2
    assert crashes(markers, "smoke-003") == 1
    raw = {r["id"]: r for r in read_rows(tmp_path / "results.jsonl")[0]}
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 4
    bad = raw["smoke-003"]
    assert bad["status"] == "sim_error" and bad["outcome"] is None and bad["worker_deaths"] == 1
    assert "worker died" in bad["error"] and bad["policy"] == "oracle"
    assert summary["status_counts"] == {"ok": 3, "sim_error": 1}
    ref = reference[0]
    assert {k: v for k, v in rows_by_id(tmp_path).items() if k != "smoke-003"} == \
        {k: v for k, v in ref.items() if k != "smoke-003"}


def test_attempts_retry_then_fail():
    job = EpisodeJob(PolicySpec("oracle"), CFG)
    spec = load_episodes(suite_path("smoke"), 1)[0]
    a = Attempts(job, retries=1)
    a.info = {"policy": "oracle"}
    assert a.died(spec.id, spec, "exit code 9") is None
    row = a.died(spec.id, spec, "exit code 9")
    assert row["status"] == "sim_error" and row["id"] == spec.id and row["worker_deaths"] == 2


# ---------------------------------------------------------------------------
# one writer, resume
# ---------------------------------------------------------------------------

class Duplicating:
    """A backend that answers every task twice (as a retried task racing its first attempt might)."""

    name, workers, shared_filesystem = "dup", 1, True
    info: dict = {}

    def start(self, job):
        return 0.0

    def map_unordered(self, job, tasks):
        for key, payload in tasks:
            yield key, {"id": key, "n": 1}
            yield key, {"id": key, "n": 2}

    def close(self):
        pass


def test_the_driver_writes_each_key_once(tmp_path):
    run = RunDir.open(tmp_path, RunIdentity("open-loop", "dup"), resume=False)
    run.done["a"] = {"id": "a"}
    keys = run.run(Duplicating(), None, [("a", 0), ("b", 0), ("c", 0)], desc="dup", unit="x", quiet=True)
    rows = read_rows(tmp_path / "results.jsonl")[0]
    assert [(r["id"], r["n"]) for r in rows] == [("b", 1), ("c", 1)]
    assert keys == ["a", "b", "c"] and all(r["run"] == run.run_hash for r in rows)
    q = TaskQueue([("x", 1), ("y", 2), ("x", 3)])
    assert [q.pop(), q.pop(), q.pop()] == [("x", 1), ("y", 2), None]


def test_in_process_backend_runs_a_listed_id_once(specs):
    with InProcessBackend() as be:
        out = list(be.map_unordered(EpisodeJob(PolicySpec("oracle"), CFG), [(specs[0].id, specs[0])] * 2))
    assert [k for k, _ in out] == [specs[0].id]


def _children(pid: int) -> list[int]:
    kids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                if int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    kids.append(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return kids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_resume_after_the_driver_was_killed(specs, reference, local2, crashable, tmp_path):
    out = tmp_path / "run"
    code = ("from sim_eval.backends import run_parallel\n"
            "from sim_eval.closed_loop import LoopConfig\n"
            "from sim_eval.run import load_episodes\n"
            "from sim_eval.suites import suite_path\n"
            f"run_parallel(load_episodes(suite_path('smoke'), 4), 'oracle', {str(out)!r}, workers=2,\n"
            "             cfg=LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0), quiet=True)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    results = out / "results.jsonl"
    try:
        deadline = time.monotonic() + 120
        while not (results.exists() and results.read_bytes().count(b"\n") >= 1):
            assert proc.poll() is None, "the driver ended before it could be killed"
            assert time.monotonic() < deadline, "no row within 120 s"
            time.sleep(0.05)
        workers = _children(proc.pid)
        proc.send_signal(signal.SIGKILL)                 # the driver only: its workers see the pipe close
        proc.wait()
        deadline = time.monotonic() + 30
        while any(Path(f"/proc/{w}").exists() and "Z" not in Path(f"/proc/{w}/stat").read_text().split()[2]
                  for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        orphans = [w for w in workers if Path(f"/proc/{w}").exists()
                   and "Z" not in Path(f"/proc/{w}/stat").read_text().split()[2]]
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not orphans, "workers outlived their driver"
    before = read_rows(results)[0]
    assert 1 <= len(before) < 4
    with open(results, "a") as fh:
        fh.write('{"id": "smoke-00')                    # as if killed in the middle of a write
    run_parallel(specs, crashable, out, backend=local2, cfg=CFG, resume=True, quiet=True)
    after = read_rows(results)[0]
    assert after[:len(before)] == before                 # rows already there were kept, not redone
    assert rows_by_id(out) == reference[0]               # every episode exactly once


# ---------------------------------------------------------------------------
# bad input: one line, before any work
# ---------------------------------------------------------------------------

def _one_line_error(capsys, argv, expect: str):
    try:
        rc = main(argv)
    except SystemExit as exc:      # argparse
        rc = exc.code
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and expect in err, err
    return err


@pytest.mark.parametrize("cmd", [["run", "--suite", "smoke"], ["eval", "--split", "test", "--n", "2"]])
def test_workers_zero_is_a_one_line_error(capsys, tmp_path, cmd):
    _one_line_error(capsys, cmd + ["--policy", "oracle", "--out", str(tmp_path / "o"), "--workers", "0"],
                    "--workers 0: must be a positive integer")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("cmd", [["run", "--suite", "smoke", "--policy", "oracle"],
                                 ["eval", "--split", "test", "--n", "2", "--policy", "oracle"],
                                 ["dataset", "--split", "test", "--n", "2"]])
def test_unreachable_ray_address_is_a_one_line_error(capsys, tmp_path, cmd):
    pytest.importorskip("ray")
    t = time.monotonic()
    _one_line_error(capsys, cmd + ["--out", str(tmp_path / "o"), "--backend", "ray", "--ray-address", "127.0.0.1:1"],
                    "--ray-address 127.0.0.1:1: cannot reach a Ray cluster")
    assert time.monotonic() - t < 10
    assert not (tmp_path / "o").exists()


def test_ray_not_installed_is_a_one_line_error(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)       # `import ray` now raises ImportError
    for cmd in (["run", "--suite", "smoke", "--policy", "oracle"], ["eval", "--split", "test", "--policy", "oracle"]):
        _one_line_error(capsys, cmd + ["--out", str(tmp_path / "o"), "--backend", "ray"],
                        "Ray is not installed; pip install 'sim-eval[ray]'")
    _one_line_error(capsys, ["bench", "loop", "--workers", "1,2", "--backend", "ray"], "Ray is not installed")
    assert not (tmp_path / "o").exists()


def test_other_bad_backend_input():
    with pytest.raises(BackendError, match="needs --backend ray"):
        check_backend("local", 2, "10.0.0.1:6379")
    with pytest.raises(BackendError, match="expected HOST:PORT"):
        check_backend("ray", None, "nowhere")
    with pytest.raises(BackendError, match="unknown policy"):
        run_parallel([], "no-such-policy", "unused", workers=2)
    with pytest.raises(BackendError, match="positive"):
        ProcessBackend(0)


def test_more_ray_workers_than_cpus_is_an_error(ray_cluster, ray2, monkeypatch):
    from sim_eval.backends import ray_backend
    from sim_eval.backends.ray_backend import RayBackend
    monkeypatch.setattr(ray_backend, "FREE_CPU_WAIT_S", 0.5)
    with pytest.raises(BackendError, match="has 2 CPU"):
        RayBackend(3).start(EpisodeJob(PolicySpec("oracle"), CFG))
    with pytest.raises(BackendError, match="CPUs are free"):     # ray2 holds both CPUs here
        RayBackend(1).start(EpisodeJob(PolicySpec("oracle"), CFG))
