"""Runs that cannot lie (issue #18): resume refuses another run, failures are
counted and shown, bad rows are moved aside and re-run, the summary covers
exactly the episodes asked for, values are checked where they enter."""
import json

import pytest

from policies.base import Policy
from policies.registry import make_policy
from sim_eval.cli import main
from sim_eval.closed_loop import LoopConfig
from sim_eval.eval_data import eval_samples
from sim_eval.open_loop import evaluate
from sim_eval.run import load_episodes, run_suite
from sim_eval.runid import REJECTED_FILE, RunError
from sim_eval.suites import suite_path
from tests.policies.fake_openai import FakeOpenAI, status

CFG = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0)


class Raises(Policy):
    name = "raises"

    def _predict(self, obs):
        raise RuntimeError("boom")


def cli(args) -> int:
    """main()'s exit code, also for argparse's own errors (SystemExit)."""
    try:
        return main(args)
    except SystemExit as exc:
        return int(exc.code)


def rows_of(d):
    return [json.loads(line) for line in (d / "results.jsonl").read_text().splitlines() if line.strip()]


def err_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    return err[-1] if err else ""


@pytest.fixture(scope="module")
def smoke():
    return load_episodes(suite_path("smoke"), 2)


@pytest.fixture(scope="module")
def oracle_run(smoke, tmp_path_factory):
    out = tmp_path_factory.mktemp("r") / "run"
    run_suite(smoke[:1], make_policy("oracle"), out, cfg=CFG, quiet=True, suite="smoke")
    return out


def copy_run(src, dst):
    import shutil
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------- 1. resume refuses another run

def test_resume_with_another_policy_refuses_naming_the_field(oracle_run, tmp_path, capsys):
    out = copy_run(oracle_run, tmp_path / "r")
    before = (out / "results.jsonl").read_text()
    assert main(["run", "--suite", "smoke", "--policy", "no-target", "--out", str(out), "--episodes", "2",
                 "--resume", "--no-report", "--quiet"]) == 2
    line = err_line(capsys)
    assert "holds another run: policy differs" in line and '"oracle"' in line and '"no-target"' in line
    assert (out / "results.jsonl").read_text() == before


@pytest.mark.parametrize("change, field", [
    (dict(cfg=LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0, ground_every=3)), "loop"),
    (dict(cfg=LoopConfig(camera_width=640, camera_height=360, policy_timeout_s=5.0)), "resolution"),
    (dict(suite="core"), "suite"),
])
def test_resume_with_other_settings_refuses(oracle_run, smoke, tmp_path, change, field):
    out = copy_run(oracle_run, tmp_path / "r")
    kw = dict(cfg=CFG, quiet=True, suite="smoke", resume=True)
    kw.update(change)
    with pytest.raises(RunError, match=f"another run: {field} differs"):
        run_suite(smoke[:1], make_policy("oracle"), out, **kw)


def test_resume_of_a_closed_loop_run_with_eval_refuses(oracle_run, tmp_path, capsys):
    out = copy_run(oracle_run, tmp_path / "r")
    assert main(["eval", "--policy", "oracle", "--split", "test", "--n", "2", "--resolution", "320x180",
                 "--out", str(out), "--resume", "--no-report", "--quiet"]) == 2
    assert "another run: kind differs" in err_line(capsys)
    assert all("trajectory" in r for r in rows_of(out))


def test_resume_with_another_seed_or_split_refuses_and_ids_name_the_seed(tmp_path, capsys):
    out = tmp_path / "ev"
    base = ["eval", "--policy", "no-target", "--n", "2", "--resolution", "320x180", "--out", str(out),
            "--no-report", "--quiet", "--json"]
    assert main(base + ["--split", "test", "--seed", "3"]) == 0
    assert [r["id"] for r in rows_of(out)] == ["test-000000@seed3", "test-000001@seed3"]
    assert main(base + ["--split", "test", "--seed", "4", "--resume"]) == 2
    assert "another run: seed differs (this run: 3; now: 4)" in err_line(capsys)
    assert main(base + ["--split", "val", "--seed", "3", "--resume"]) == 2
    assert "another run: split differs" in err_line(capsys)
    assert main(base + ["--split", "test", "--seed", "3", "--resume"]) == 0


def test_resume_with_another_checkpoint_refuses(tmp_path):
    import shutil

    from policies.gennav.policy import default_checkpoint
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    shutil.copy(default_checkpoint("gennav"), a)
    shutil.copy(default_checkpoint("gennav-paper"), b)
    for src in ("gennav", "gennav-paper"):      # the checkpoints' sidecar metadata, if any
        side = default_checkpoint(src).with_suffix(".json")
        if side.exists():
            shutil.copy(side, (a if src == "gennav" else b).with_suffix(".json"))
    samples, total = eval_samples(split="test", n=1, seed=0, resolution="320x180")
    evaluate(make_policy("gennav", checkpoint=str(a)), samples, tmp_path / "ev", total=total, quiet=True)
    samples, total = eval_samples(split="test", n=1, seed=0, resolution="320x180")
    with pytest.raises(RunError, match="another run: (policy_config|checkpoint_sha256) differs"):
        evaluate(make_policy("gennav", checkpoint=str(b)), samples, tmp_path / "ev", resume=True, total=total,
                 quiet=True)


def test_run_json_from_python_is_the_cli_one(oracle_run, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(out), "--episodes", "1",
                 "--no-report", "--quiet", "--json"]) == 0
    capsys.readouterr()
    py = json.loads((oracle_run / "run.json").read_text())
    cli = json.loads((out / "run.json").read_text())
    a, b = dict(py["identity"]), dict(cli["identity"])
    assert a.pop("resolution") == "320x180" and b.pop("resolution") is None   # the test ran at 320x180
    a.pop("loop"), b.pop("loop")                                                # ... with a 5 s timeout
    assert a == b and a["stress"] == [] and a["row_schema"] >= 2 and a["sim_eval_version"]
    assert all(r["run"] == cli["run_hash"] for r in rows_of(out))


# ---------------------------------------------------------------- 2. failures never look like results

def test_an_all_failing_mllm_run_exits_non_zero_and_shows_the_error_count(tmp_path, capsys):
    with FakeOpenAI(default=status(401)) as srv:
        rc = main(["eval", "--policy", "mllm", "--policy-opt", f"base_url={srv.base_url}", "--policy-opt",
                   "model=fake", "--policy-opt", "health_check=false", "--policy-opt", "retries=0",
                   "--policy-opt", "cache_dir=none", "--policy-opt", "resolution=320x180",
                   "--split", "test", "--n", "2", "--resolution", "320x180", "--out", str(tmp_path / "m"),
                   "--no-report", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 3
    assert "2 of 2 policy calls failed" in cap.err.strip().splitlines()[-1]
    assert "2/2" in cap.out and "http_4xx 2" in cap.out                       # the table shows the count
    s = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert s["errors"]["failed_calls"] == 2 and s["errors"]["errors_by_class"] == {"http_4xx": 2}
    assert {r["status"] for r in rows_of(tmp_path / "m")} == {"policy_error"}


def test_a_policy_that_raises_is_counted_per_call_in_closed_loop(smoke, tmp_path):
    s = run_suite(smoke[:1], Raises(), tmp_path / "r", cfg=CFG, quiet=True)
    row = rows_of(tmp_path / "r")[0]
    assert row["status"] == "policy_error" and row["error_class"] == "exception"
    assert s["errors"]["failed_calls"] == 1 == s["errors"]["policy_calls"]
    assert s["errors"]["failed_call_rate"] == 100.0


@pytest.mark.parametrize("value", ["-1", "nan", "0", "inf"])
def test_policy_timeout_must_be_positive_and_finite(tmp_path, capsys, value):
    assert cli(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(tmp_path / "r"),
                f"--policy-timeout={value}"]) == 2
    assert "--policy-timeout" in err_line(capsys)
    assert not (tmp_path / "r").exists()


def test_controller_values_have_upper_bounds(tmp_path, capsys):
    assert main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(tmp_path / "r"),
                 "--controller", "cruise_speed_mps=1e308"]) == 2
    assert "--controller.cruise_speed_mps" in err_line(capsys)
    assert main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(tmp_path / "r"),
                 "--controller", "cruise_speed_mps=100"]) == 2
    assert "allowed: at most 40" in err_line(capsys)


# ---------------------------------------------------------------- 3. resume and bad rows

def test_a_bad_row_is_moved_aside_and_its_episode_re_run(smoke, tmp_path):
    out = tmp_path / "r"
    run_suite(smoke, make_policy("oracle"), out, cfg=CFG, quiet=True)
    good, second = (out / "results.jsonl").read_text().splitlines()
    bad = json.dumps({"id": smoke[1].id, "status": 5})
    (out / "results.jsonl").write_text(good + "\n" + bad + "\n")
    s = run_suite(smoke, make_policy("oracle"), out, cfg=CFG, quiet=True, resume=True)
    rows = rows_of(out)
    assert [r["id"] for r in rows] == [smoke[0].id, smoke[1].id] and rows[1]["status"] == "ok"
    assert (out / REJECTED_FILE).read_text().strip() == bad
    assert s["n"] == 2 and len(s["rejected_rows"]) == 1 and "status 5" in s["rejected_rows"][0]


def test_resume_summarises_exactly_the_episodes_asked_for(smoke, tmp_path, capsys):
    out = tmp_path / "r"
    run_suite(smoke, make_policy("oracle"), out, cfg=CFG, quiet=True)
    s = run_suite(smoke[:1], make_policy("oracle"), out, cfg=CFG, quiet=True, resume=True)
    assert s["n"] == 1 and len(rows_of(out)) == 2
    samples, total = eval_samples(split="test", n=3, seed=0, resolution="320x180")
    evaluate(make_policy("no-target"), samples, tmp_path / "ev", total=total, quiet=True)
    assert main(["eval", "--policy", "no-target", "--split", "test", "--n", "2", "--seed", "0", "--resolution",
                 "320x180", "--out", str(tmp_path / "ev"), "--resume", "--json", "--no-report", "--quiet"]) == 0
    assert sum(json.loads(capsys.readouterr().out)["confusion"].values()) == 2


KILL_AT = 3        # the run is killed while writing its third row


def _killed_mid_row(out, kind: str) -> None:
    """Run in a subprocess that writes half of row KILL_AT (flushed to disk) and is SIGKILLed there."""
    import os
    import signal
    import subprocess
    import sys
    import time
    marker = out.parent / f"{out.name}.half-written"
    code = f"""
import os, time
from sim_eval.runlog import RowWriter
real = RowWriter.write
def write(self, row):
    self.n = getattr(self, "n", 0) + 1
    if self.n < {KILL_AT}:
        return real(self, row)
    import json
    line = json.dumps(row, sort_keys=True)
    self._fh.write(line[: len(line) // 2]); self._fh.flush(); os.fsync(self._fh.fileno())
    open({str(marker)!r}, "w").close()
    time.sleep(600)
RowWriter.write = write
from policies.registry import make_policy
if {kind!r} == "closed":
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.run import load_episodes, run_suite
    from sim_eval.suites import suite_path
    run_suite(load_episodes(suite_path("smoke"), 4), make_policy("oracle"), {str(out)!r},
              cfg=LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0), quiet=True, suite="smoke")
else:
    from sim_eval.eval_data import eval_samples
    from sim_eval.open_loop import evaluate
    samples, total = eval_samples(split="test", n=5, seed=0, resolution="320x180")
    evaluate(make_policy("oracle"), samples, {str(out)!r}, total=total, quiet=True,
             source=dict(split="test", n=5, seed=0, resolution="320x180"))
"""
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not marker.exists():
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "row 3 was not reached within 300 s"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _untimed(rows):
    timing = {"wall_s", "sim_ms", "render_ms", "policy_ms", "control_ms", "scoring_ms", "ms"}
    out = []
    for r in rows:
        r = {k: v for k, v in r.items() if k not in timing}
        if "frames" in r:
            r["frames"] = [{k: v for k, v in f.items() if k != "ms"} for f in r["frames"]]
        out.append(r)
    return out


@pytest.mark.parametrize("kind", ["closed", "open"])
def test_a_run_killed_mid_row_resumes_to_the_uninterrupted_rows(kind, tmp_path):
    out = tmp_path / "killed"
    _killed_mid_row(out, kind)
    data = (out / "results.jsonl").read_bytes()
    whole = data[:data.rfind(b"\n") + 1].decode().splitlines()
    assert len(whole) == KILL_AT - 1 and not data.endswith(b"\n")      # two rows, then half of the third
    policy = make_policy("oracle")
    if kind == "closed":
        specs = load_episodes(suite_path("smoke"), 4)
        s = run_suite(specs, policy, out, cfg=CFG, quiet=True, suite="smoke", resume=True)
        ref = run_suite(specs, policy, tmp_path / "ref", cfg=CFG, quiet=True, suite="smoke")
    else:
        kw = dict(split="test", n=5, seed=0, resolution="320x180")
        s = evaluate(policy, eval_samples(**kw)[0], out, total=5, quiet=True, source=kw, resume=True)
        ref = evaluate(policy, eval_samples(**kw)[0], tmp_path / "ref", total=5, quiet=True, source=kw)
    rows = rows_of(out)
    assert (out / "results.jsonl").read_text().splitlines()[:KILL_AT - 1] == whole   # kept, not redone
    assert [r["id"] for r in rows] == [r["id"] for r in rows_of(tmp_path / "ref")]    # none lost or repeated
    assert _untimed(rows) == _untimed(rows_of(tmp_path / "ref"))
    assert not (out / REJECTED_FILE).exists() and "rejected_rows" not in s
    assert s["n" if kind == "closed" else "confusion"] == ref["n" if kind == "closed" else "confusion"]


# ---------------------------------------------------------------- 4./5. values checked up front

@pytest.mark.parametrize("args, needle", [
    (["eval", "--policy", "oracle", "--split", "test", "--n", "2", "--seed", "-5"], "--seed -5"),
    (["run", "--suite", "smoke", "--policy", "oracle", "--out", "", "--episodes", "1"], "--out ''"),
    (["run", "--suite", "smoke", "--policy", "oracle", "--episodes", "1", "--workers", "100000"],
     "--workers 100000: allowed: 1 to"),
])
def test_bad_values_fail_before_any_work(tmp_path, capsys, args, needle):
    if "--out" not in args:
        args = args + ["--out", str(tmp_path / "o")]
    assert cli(args + ["--no-report", "--quiet"]) == 2
    assert needle in err_line(capsys)
    assert not (tmp_path / "o" / "results.jsonl").exists()


def test_out_that_is_a_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(f), "--episodes", "1",
                 "--no-report", "--quiet"]) == 2
    assert "is a file, not a directory" in err_line(capsys)


def test_video_names_of_ids_that_differ_in_unsafe_characters_differ():
    from sim_eval.report.video import video_name
    assert video_name("a/b") != video_name("a_b") and video_name("a/b").endswith(".mp4")


def test_a_key_error_inside_the_library_is_not_a_user_error(monkeypatch, tmp_path):
    import sim_eval.run as run_mod

    def broken(*a, **k):
        raise KeyError("gt_exists")
    monkeypatch.setattr(run_mod, "run_suite", broken)
    with pytest.raises(KeyError):
        main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(tmp_path / "r"), "--episodes", "1",
              "--no-report", "--quiet"])


@pytest.mark.parametrize("exc", [ValueError("bad shape deep in the library"), OSError(5, "I/O error"),
                                 TypeError("unsupported operand")])
def test_a_library_bug_keeps_its_traceback_and_user_errors_are_one_line(tmp_path, monkeypatch, capsys, exc):
    import sim_eval.run as run_mod
    from envs.errors import InputError

    def broken(*a, **k):
        raise exc
    monkeypatch.setattr(run_mod, "run_suite", broken)
    argv = ["run", "--suite", "smoke", "--policy", "oracle", "--out", str(tmp_path / "r"), "--episodes", "1",
            "--no-report", "--quiet"]
    with pytest.raises(type(exc)):
        main(argv)

    def user(*a, **k):
        raise InputError("scenarios[0].seed: -1 is out of range; allowed: >= 0")
    monkeypatch.setattr(run_mod, "run_suite", user)
    assert main(argv[:5] + ["--out", str(tmp_path / "u")] + argv[7:]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "sim-eval: error: scenarios[0].seed: -1 is out of range; allowed: >= 0"


def test_the_progress_bar_counts_finished_episodes(smoke, tmp_path, monkeypatch):
    import tqdm

    import sim_eval.run as run_mod
    seen = []
    real = run_mod.run_episode

    def spy(spec, policy, cfg, pool):
        seen.append(bars[0].n)
        return real(spec, policy, cfg, pool)
    bars = []
    orig = tqdm.tqdm.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        bars.append(self)
    monkeypatch.setattr(tqdm.tqdm, "__init__", init)
    monkeypatch.setattr(run_mod, "run_episode", spy)
    run_suite(smoke, make_policy("oracle"), tmp_path / "r", cfg=CFG, quiet=False)
    assert seen == [0, 1] and bars[0].n == 2


def test_gennav_eval_default_checkpoints_resolve_from_the_package():
    from pathlib import Path

    from sim_eval.gennav import ABLATIONS
    assert all(Path(p).is_absolute() and Path(p).exists() for p in ABLATIONS.values())


@pytest.mark.parametrize("value", [float("nan"), -1.0, 0.0, float("inf")])
def test_loop_config_from_python_checks_the_timeout(value):
    from envs.config import ConfigError
    with pytest.raises(ConfigError, match="policy_timeout_s"):
        LoopConfig(policy_timeout_s=value)


def test_a_quiet_run_and_its_report_print_nothing_on_stderr(tmp_path, capfd):
    """No library warnings (OpenCV, matplotlib, transformers' loading bars) reach the user."""
    out = tmp_path / "q"
    assert main(["run", "--suite", "smoke", "--policy", "gennav", "--out", str(out), "--episodes", "1",
                 "--quiet", "--json"]) == 0
    assert capfd.readouterr().err == ""
    assert main(["report", str(out)]) == 0
    err = capfd.readouterr().err
    assert "Warning" not in err and "warn" not in err.lower(), err
