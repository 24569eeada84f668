"""Outside policies in real runs: a served policy gives the in-process rows
(in one process and on worker processes), plug-ins (entry point,
pkg.module:factory) run in local and Ray workers, the CLI commands for them."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from policies.registry import make_policy
from policies.remote import shm
from policies.remote.server import PolicyServer, ServerConfig
from sim_eval.backends import PolicySpec, run_parallel
from sim_eval.cli import main
from sim_eval.closed_loop import LoopConfig
from sim_eval.runlog import read_rows
from sim_eval.run import load_episodes, run_suite
from sim_eval.suites import suite_path

CFG = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=10.0)
TIMING = {"wall_s", "sim_ms", "render_ms", "policy_ms", "control_ms", "scoring_ms", "ms", "server_ms", "run"}


def rows(out: Path) -> dict:
    rs, problems = read_rows(Path(out) / "results.jsonl")
    assert not problems

    def clean(d):
        d = {k: v for k, v in d.items() if k not in TIMING}
        if "frames" in d:
            d["frames"] = [{k: v for k, v in f.items() if k not in TIMING} for f in d["frames"]]
        return d
    return {r["id"]: clean(r) for r in rs}


@pytest.fixture(scope="module")
def specs():
    return load_episodes(suite_path("smoke"))


@pytest.fixture(scope="module")
def reference(specs, tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc")
    run_suite(specs, make_policy("random", seed=5), out, cfg=CFG, quiet=True)
    return rows(out)


@pytest.fixture(scope="module")
def server():
    with PolicyServer(make_policy("random", seed=5), ServerConfig(port=0, max_wait_ms=5)) as srv:
        yield srv


def segments() -> set[str]:
    """Shared-memory segments of the remote fast path in /dev/shm (each client unlinks its own once mapped)."""
    return {p.name for p in Path("/dev/shm").glob("sim-eval-*")}


@pytest.mark.parametrize("use_shm", [True, False])
def test_remote_gives_the_in_process_rows_on_smoke(specs, reference, server, tmp_path, use_shm):
    before, attached = segments(), server.segments_attached
    policy = make_policy("remote", url=server.url, shm=use_shm)
    run_suite(specs, policy, tmp_path, cfg=CFG, quiet=True)
    policy.close()
    got = rows(tmp_path)
    assert len(got) == 10 and got == reference
    assert sum(len(r["frames"]) for r in got.values()) > 20
    assert (server.segments_attached > attached) == (use_shm and shm.AVAILABLE)   # the fast path, or not
    assert segments() <= before                                                  # nothing left in /dev/shm


def test_remote_gives_the_in_process_rows_on_two_workers(specs, reference, server, tmp_path):
    before, attached = segments(), server.segments_attached
    summary = run_parallel(specs, PolicySpec.of("remote", options={"url": server.url}), tmp_path, backend="local",
                           workers=2, cfg=CFG, quiet=True)
    assert rows(tmp_path) == reference and summary["n"] == 10
    assert server.segments_attached >= attached + (2 if shm.AVAILABLE else 0) and segments() <= before
    raw, _ = read_rows(tmp_path / "results.jsonl")
    assert all("server_ms" in f for r in raw for f in r["frames"])    # the server's time beside ours


def test_remote_server_down_mid_run_gives_policy_error_rows(specs, tmp_path):
    srv = PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0)).start()
    policy = make_policy("remote", url=srv.url, retries=1, backoff_s=0.01, connect_timeout_s=1)
    run_suite(specs[:1], policy, tmp_path / "a", cfg=CFG, quiet=True)
    srv.stop()
    summary = run_suite(specs[:2], policy, tmp_path / "b", cfg=CFG, quiet=True)
    raw, _ = read_rows(tmp_path / "b" / "results.jsonl")
    assert len(raw) == 2 and all(r["status"] == "policy_error" for r in raw)
    assert raw[0]["error_class"] == "connection"
    assert summary["n"] == 2


def test_plugins_run_in_local_workers(specs, tmp_path):
    for name, opts in (("my-policy", {"ahead_m": 12.0}), ("policies.baselines:LaneAheadPolicy", {"ahead_m": 12.0})):
        out = tmp_path / name.replace(":", "_")
        inproc = tmp_path / (name.replace(":", "_") + "-1")
        run_suite(specs[:2], make_policy(name, **opts), inproc, cfg=CFG, quiet=True)
        run_parallel(specs[:2], PolicySpec.of(name, options=opts), out, backend="local", workers=2, cfg=CFG,
                     quiet=True)
        assert rows(out) == rows(inproc)


def test_plugins_and_remote_run_in_ray_workers(specs, reference, server, tmp_path):
    pytest.importorskip("ray")
    from sim_eval.backends.ray_backend import import_ray
    ray = import_ray()
    ray.init(num_cpus=1, include_dashboard=False, object_store_memory=128 * 2 ** 20, logging_level="warning")
    try:
        for name, out in (("my-policy", "ray"), ("policies.baselines:LaneAheadPolicy", "ray2")):
            run_parallel(specs[:1], PolicySpec.of(name), tmp_path / out, backend="ray", workers=1, cfg=CFG,
                         quiet=True)
        run_parallel(specs[:2], PolicySpec.of("remote", options={"url": server.url}), tmp_path / "ray3",
                     backend="ray", workers=1, cfg=CFG, quiet=True)
    finally:
        ray.shutdown()
    run_suite(specs[:1], make_policy("my-policy"), tmp_path / "in", cfg=CFG, quiet=True)
    run_suite(specs[:1], make_policy("lane-ahead"), tmp_path / "in2", cfg=CFG, quiet=True)
    assert rows(tmp_path / "ray") == rows(tmp_path / "in")
    assert rows(tmp_path / "ray2") == rows(tmp_path / "in2")
    assert rows(tmp_path / "ray3") == {k: v for k, v in reference.items() if k in rows(tmp_path / "ray3")}
    assert len(rows(tmp_path / "ray3")) == 2


# -- the CLI ------------------------------------------------------------------------------------------------
def test_policies_lists_sources(capsys):
    assert main(["policies", "--json"]) == 0
    listed = {e["name"]: e for e in json.loads(capsys.readouterr().out)}
    assert listed["oracle"]["source"] == "built-in" and listed["oracle"]["reads_ground_truth"] is True
    assert listed["my-policy"]["source"].startswith("entry point")
    assert listed["remote"]["reads_ground_truth"] is False


def test_eval_and_run_with_a_remote_policy(server, tmp_path, capsys):
    url = f"url={server.url}"
    assert main(["eval", "--policy", "remote", "--policy-opt", url, "--split", "val", "--n", "3",
                 "--resolution", "320x180", "--out", str(tmp_path / "e"), "--quiet"]) == 0
    assert main(["eval", "--policy", "random", "--policy-opt", "seed=5", "--split", "val", "--n", "3",
                 "--resolution", "320x180", "--out", str(tmp_path / "e2"), "--quiet"]) == 0
    a, b = rows(tmp_path / "e"), rows(tmp_path / "e2")
    assert a == b and len(a) == 3
    assert main(["run", "--suite", "smoke", "--episodes", "1", "--policy", "remote", "--policy-opt", url,
                 "--out", str(tmp_path / "r"), "--quiet"]) == 0


def test_cli_remote_errors_are_one_line(tmp_path, capsys):
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = main(["run", "--suite", "smoke", "--episodes", "1", "--policy", "remote", "--policy-opt",
                 f"url=ws://127.0.0.1:{port}", "--policy-opt", "connect_timeout_s=1", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "cannot connect" in err
    assert main(["run", "--suite", "smoke", "--policy", "no_such_mod:f", "--out", str(tmp_path / "y")]) == 2
    assert "does not import" in capsys.readouterr().err
    assert main(["check-policy", "remote", "--policy-opt", "url=ftp://x"]) == 2
    assert "ws://HOST:PORT" in capsys.readouterr().err
