"""Remote policies: the wire format, the client against misbehaving servers,
and `serve` (batching several clients with answers identical to unbatched)."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from envs.spec import CameraSpec
from policies.base import GroundTruth, Observation
from policies.registry import PolicyError, make_policy
from policies.remote import shm
from policies.remote.client import RemotePolicy, RemotePolicyError
from policies.remote.protocol import ProtocolError, decode_prediction, pack, unpack
from policies.remote.server import PolicyServer, ServerConfig
from tests.policies.fake_remote import FakeServer


def obs(w=320, h=180, depth=False, instruction="Park behind the red car.", sid="s-1"):
    rng = np.random.default_rng(0)
    return Observation(instruction, rng.integers(0, 255, (h, w, 3), np.uint8), CameraSpec(width=w, height=h),
                       np.full((h, w), 12.0, np.float32) if depth else None, None,
                       GroundTruth(True, (np.zeros((3, 2)),)), sid)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def fake():
    servers = []

    def start(mode):
        s = FakeServer(mode)
        servers.append(s)
        return s
    yield start
    for s in servers:
        s.stop()


# -- wire format -----------------------------------------------------------------------------------------
def test_arrays_round_trip_without_pickle():
    arrays = [np.zeros((3, 4), bool), np.arange(6, dtype="<f4").reshape(2, 3), np.zeros((0, 2)), np.array(3.5),
              np.arange(12).reshape(3, 4)[:, ::2], np.arange(4, dtype=">f4")]
    for a in arrays:
        b = unpack(pack({"type": "x", "a": a}))["a"]
        assert b.shape == a.shape and b.dtype.str.lstrip("<|>") == a.dtype.str.lstrip("<|>") and (b == a).all()


def test_object_arrays_and_bad_sizes_are_refused():
    import msgpack
    frame = msgpack.packb({"type": "x", "a": {"__ndarray__": True, "data": b"\0" * 8, "dtype": "|O", "shape": [1]}})
    with pytest.raises(ProtocolError, match="dtype '|O' is not allowed"):
        unpack(frame)
    frame = msgpack.packb({"type": "x", "a": {"__ndarray__": True, "data": b"\0" * 7, "dtype": "<f4", "shape": [2]}})
    with pytest.raises(ProtocolError, match="needs 8 bytes, got 7"):
        unpack(frame)
    with pytest.raises(ProtocolError, match="malformed msgpack"):
        unpack(b"\xc1")


def test_prediction_rules():
    with pytest.raises(Exception, match="NaN"):
        decode_prediction({"exist_prob": 0.5, "polygons": [[[np.nan, 0], [1, 1], [2, 0]]]})
    with pytest.raises(Exception, match="not in"):
        decode_prediction({"exist_prob": 1.5, "polygons": []})
    with pytest.raises(Exception, match="sum to 1"):
        decode_prediction({"exist_prob": 0.5, "polygons": [], "class_probs": [0.5, 0.5, 0.5]})
    p = decode_prediction({"exist_prob": 0.5, "polygons": [[[0, 0], [1, 1], [2, 0]]], "class_probs": [0.2, 0.3, 0.5]})
    assert p.polygons[0].shape == (3, 2)


# -- serve + client ----------------------------------------------------------------------------------------
def test_served_policy_answers_like_in_process():
    local = make_policy("random", seed=3)
    with PolicyServer(make_policy("random", seed=3), ServerConfig(port=0)) as srv:
        rp = make_policy("remote", url=srv.url)
        rp.health_check()
        assert rp.name == "random" and rp.requirements.ground_truth is False
        for i in range(6):
            o = obs(sid=f"s-{i}", depth=True)
            a, b = local.predict(o), rp.predict(o)
            assert a.exist_prob == b.exist_prob and len(a.polygons) == len(b.polygons)
            for p, q in zip(a.polygons, b.polygons):
                assert np.array_equal(p, q)
            assert "server_ms" in b.meta
        assert len(rp.predict_batch([obs(sid=f"s-{i}") for i in range(5)])) == 5
        rp.reset()
        rp.close()


def test_ground_truth_is_never_sent_and_gt_policies_are_not_served(fake):
    with pytest.raises(PolicyError, match="reads ground truth"):
        PolicyServer(make_policy("oracle"))
    srv = fake("ok")
    rp = RemotePolicy(srv.url)
    from policies.remote.protocol import encode_observation
    assert "ground_truth" not in encode_observation(obs())
    assert rp.predict(obs()).exist_prob == 0.9


def test_server_batches_several_clients_with_identical_answers():
    ref = make_policy("random", seed=1)
    with PolicyServer(make_policy("random", seed=1), ServerConfig(port=0, max_batch=8, max_wait_ms=50)) as srv:
        clients = [RemotePolicy(srv.url) for _ in range(4)]
        results: dict = {}

        def work(k):
            results[k] = [clients[k].predict(obs(sid=f"c{k}-{i}")) for i in range(5)]
        threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
        [t.start() for t in threads]
        [t.join(30) for t in threads]
        assert srv.calls == 20 and srv.batches < srv.calls      # some calls were answered together
        for k in range(4):
            for i, p in enumerate(results[k]):
                q = ref.predict(obs(sid=f"c{k}-{i}"))
                assert p.exist_prob == q.exist_prob
                assert all(np.array_equal(a, b) for a, b in zip(p.polygons, q.polygons))


def test_server_keeps_serving_after_a_bad_call():
    with PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0)) as srv:
        rp = RemotePolicy(srv.url)
        rp._ws.send(b"\xc1")                                   # garbage from a client
        rp._ws.send(pack({"type": "infer", "id": 999, "obs": {"instruction": 3}}))
        time.sleep(0.2)
        rp._close()
        assert RemotePolicy(srv.url).predict(obs()).exist_prob == 1.0


# -- bad servers ---------------------------------------------------------------------------------------------
def test_server_down_is_one_line_at_the_start():
    with pytest.raises(PolicyError, match=r"policy 'remote' at ws://127.0.0.1:\d+: cannot connect"):
        RemotePolicy(f"ws://127.0.0.1:{free_port()}", connect_timeout_s=2)


def test_bad_urls():
    with pytest.raises(PolicyError, match="needs --policy-opt url"):
        RemotePolicy()
    with pytest.raises(PolicyError, match="must look like ws://HOST:PORT"):
        RemotePolicy("http://127.0.0.1:80")


@pytest.mark.parametrize("mode,match", [("protocol2", "server speaks protocol 2; this client speaks 1"),
                                        ("garbage_handshake", "handshake: malformed msgpack")])
def test_handshake_failures_are_one_line(fake, mode, match):
    with pytest.raises(PolicyError, match=match):
        RemotePolicy(fake(mode).url, connect_timeout_s=3)


def test_unhealthy_server_fails_the_health_check(fake):
    rp = RemotePolicy(fake("unhealthy").url)
    with pytest.raises(PolicyError, match="health check .* failed \\(HTTP 503\\)"):
        rp.health_check()


@pytest.mark.parametrize("mode,reason", [("malformed", "malformed"), ("schema", "malformed"),
                                         ("nan", "invalid_prediction"), ("oversized", "malformed"),
                                         ("silent", "timeout"), ("error", "server_error")])
def test_mid_run_failures_raise_with_a_reason(fake, mode, reason):
    rp = RemotePolicy(fake(mode).url, timeout_s=1.0, max_frame_mb=1.0, retries=1, backoff_s=0.01)
    with pytest.raises(RemotePolicyError) as e:
        rp.predict(obs())
    assert e.value.reason == reason
    if mode == "error":
        assert "CUDA out of memory" in str(e.value)


def test_dropped_connection_is_reopened_and_stale_answers_skipped(fake):
    srv = fake("drop_once")
    rp = RemotePolicy(srv.url, retries=2, backoff_s=0.01)
    assert rp.predict(obs()).exist_prob == 0.9 and srv.infers == 2
    rp2 = RemotePolicy(fake("stale_then_ok").url)
    assert rp2.predict(obs()).exist_prob == 0.9


def test_submit_sends_at_once_and_the_answer_waits_for_it(fake):
    """`submit` puts the call on the wire (the loop renders meanwhile); the returned function waits for the
    answer, and a connection dropped in between is reopened and the call sent again."""
    srv = fake("ok")
    rp = RemotePolicy(srv.url)
    answer = rp.submit(obs())
    deadline = time.monotonic() + 5
    while srv.infers == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert srv.infers == 1                       # arrived before the answer was asked for
    pred = answer()
    assert pred.exist_prob == 0.9 and pred.meta["server_ms"] == 1.5
    dropped = fake("drop_once")
    rp2 = RemotePolicy(dropped.url, retries=2, backoff_s=0.01)
    assert rp2.submit(obs())().exist_prob == 0.9 and dropped.infers == 2
    rp3 = RemotePolicy(fake("silent").url, timeout_s=0.3, retries=0)
    with pytest.raises(RemotePolicyError) as e:
        rp3.submit(obs())()
    assert e.value.reason == "timeout"


def test_a_server_that_goes_away_mid_run_gives_a_connection_error():
    srv = PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0)).start()
    rp = RemotePolicy(srv.url, retries=1, backoff_s=0.01, connect_timeout_s=1)
    rp.predict(obs())
    srv.stop()
    with pytest.raises(RemotePolicyError) as e:
        rp.predict(obs())
    assert e.value.reason == "connection"


# -- the same-host shared-memory extension ----------------------------------------------------------------------
def own_segments() -> list[str]:
    """Segments of this process left in /dev/shm (the client unlinks its own once the server maps it)."""
    return sorted(p.name for p in Path("/dev/shm").glob(f"{shm.PREFIX}{os.getpid()}-*"))


def mapped_segments(pid: int | str = "self") -> list[str]:
    return [line for line in Path(f"/proc/{pid}/maps").read_text().splitlines() if f"/{shm.PREFIX}" in line]


def same(a, b) -> bool:
    return a.exist_prob == b.exist_prob and len(a.polygons) == len(b.polygons) and \
        all(np.array_equal(p, q) for p, q in zip(a.polygons, b.polygons))


needs_shm = pytest.mark.skipif(not (shm.AVAILABLE and Path("/dev/shm").is_dir()), reason="POSIX shared memory")


@needs_shm
def test_shm_carries_the_arrays_on_the_same_host_with_identical_answers():
    local = make_policy("random", seed=4)
    with PolicyServer(make_policy("random", seed=4), ServerConfig(port=0)) as srv:
        rp = RemotePolicy(srv.url)
        for i, (w, h, depth) in enumerate(((320, 180, True), (1600, 900, False), (320, 180, False))):
            o = obs(w, h, depth=depth, sid=f"s-{i}")
            assert same(local.predict(o), rp.predict(o))
        assert rp._seg is not None and srv.segments_attached == 2       # grown once, for 1600x900
        batch = [obs(sid=f"b-{i}", depth=True) for i in range(3)]
        assert all(same(p, q) for p, q in zip([local.predict(o) for o in batch], rp.predict_batch(batch)))
        assert own_segments() == []                                     # unlinked as soon as the server mapped it
        assert mapped_segments()                                        # both ends map it while connected
        rp.close()
        deadline = time.monotonic() + 5
        while mapped_segments() and time.monotonic() < deadline:       # the server drops its mapping on close
            time.sleep(0.05)
        assert mapped_segments() == []


@needs_shm
def test_the_server_copies_shm_arrays_out():
    kept = []

    class Keeper(type(make_policy("lane-ahead"))):
        def _predict(self, o):
            kept.append(o.rgb)
            return super()._predict(o)
    with PolicyServer(Keeper(), ServerConfig(port=0)) as srv:
        rp = RemotePolicy(srv.url)
        a, b = obs(instruction="one"), obs(instruction="two")
        b.rgb[:] = 7
        rp.predict(a)
        rp.predict(b)
        assert rp._seg is not None and not np.array_equal(kept[0], kept[1]) and (kept[1] == 7).all()


@needs_shm
@pytest.mark.parametrize("how", ["server_without_it", "client_opts_out", "another_host", "other_dev_shm",
                                 "old_server"])
def test_shm_falls_back_to_plain_frames(fake, monkeypatch, how):
    cfg = ServerConfig(port=0, shm=how != "server_without_it")
    if how == "another_host":
        monkeypatch.setattr(shm, "is_local_host", lambda host: False)
    if how == "other_dev_shm":        # the server cannot open the segment (another host or container)
        monkeypatch.setattr(shm, "_map_read_only", lambda name: (_ for _ in ()).throw(FileNotFoundError(name)))
    if how == "old_server":
        rp = RemotePolicy(fake("ok").url)
        assert rp.predict(obs(depth=True)).exist_prob == 0.9 and rp._seg is None
        return
    local = make_policy("random", seed=2)
    with PolicyServer(make_policy("random", seed=2), cfg) as srv:
        rp = RemotePolicy(srv.url, shm=how != "client_opts_out")
        for i in range(3):
            o = obs(sid=f"s-{i}", depth=True)
            assert same(local.predict(o), rp.predict(o))
        assert rp._seg is None and srv.segments_attached == 0 and own_segments() == []
        rp.close()


def test_the_server_refuses_shm_from_another_host():
    srv = PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0))

    class Peer:
        remote_address = ("192.0.2.1", 40000)          # TEST-NET-1: never this machine
    seg, reply = srv._attach(Peer(), {"type": "shm_attach", "id": 3, "name": "sim-eval-1-x", "size": 4096,
                                      "nonce": b"\0" * 16}, True)
    assert seg is None and reply["type"] == "error" and reply["id"] == 3 and "on this host" in reply["message"]
    seg, reply = srv._attach(Peer(), {"type": "shm_attach", "id": 4}, False)
    assert "does not offer" in reply["message"]


@needs_shm
def test_a_segment_that_vanishes_gives_one_policy_error_then_recovers():
    with PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0)) as srv:
        rp = RemotePolicy(srv.url)
        rp.predict(obs())
        rp._seg._shm.close()                                  # the client's mapping is gone
        with pytest.raises(RemotePolicyError) as e:
            rp.predict(obs())
        assert e.value.reason == "connection" and "shared memory" in str(e.value) and "\n" not in str(e.value)
        assert rp.predict(obs()).exist_prob == 1.0 and rp._seg is not None   # a new connection, a new segment
        assert srv.segments_attached == 2


@needs_shm
def test_a_segment_that_vanishes_before_the_server_maps_it_falls_back(monkeypatch):
    offer = shm.ClientSegment.attach_message

    def vanish(self, mid):
        self.unlink()
        return offer(self, mid)
    monkeypatch.setattr(shm.ClientSegment, "attach_message", vanish)
    with PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0)) as srv:
        rp = RemotePolicy(srv.url)
        assert rp.predict(obs()).exist_prob == 1.0 and rp._seg is None and srv.segments_attached == 0


@needs_shm
def test_a_segment_too_small_gives_one_policy_error(monkeypatch):
    with PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0)) as srv:
        rp = RemotePolicy(srv.url)
        rp.predict(obs())
        # the client's own check: the observation does not fit (as if the segment had shrunk)
        rp._seg.size = shm.HEADER + 100
        monkeypatch.setattr(shm, "needed_bytes", lambda maps: 0)
        with pytest.raises(RemotePolicyError) as e:
            rp.predict(obs())
        assert e.value.reason == "connection" and "too small" in str(e.value)
        monkeypatch.undo()
        # the server's check: a reference beyond the segment it mapped
        rp.predict(obs())
        ref = {"__shm__": True, "offset": rp._seg.size, "dtype": "|u1", "shape": [180, 320, 3]}
        o = {"instruction": "x", "sample_id": "s", "camera": {"width": 320, "height": 180, "fov_deg": 60.0,
                                                                 "mount_height_m": 1.5, "pitch_deg": 0.0},
             "rgb": ref}
        rp._ws.send(pack({"type": "infer", "id": 10_000, "obs": o}))
        reply = unpack(rp._ws.recv(timeout=5))
        assert reply["type"] == "error" and "lies outside segment" in reply["message"]
        assert "\n" not in reply["message"]
        rp._close()
        # and a reference on a connection without a segment
        plain = RemotePolicy(srv.url, shm=False)
        plain._ws.send(pack({"type": "infer", "id": 1, "obs": dict(o, rgb=dict(ref, offset=64))}))
        assert "no segment is attached" in unpack(plain._ws.recv(timeout=5))["message"]


@needs_shm
def test_a_killed_client_leaves_no_segment():
    with PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0)) as srv:
        code = ("import sys, time, numpy as np\n"
                "from tests.policies.test_remote import obs\n"
                "from policies.remote.client import RemotePolicy\n"
                f"rp = RemotePolicy({srv.url!r})\n"
                "rp.predict(obs(1600, 900))\n"
                "print(rp._seg.name, flush=True)\n"
                "time.sleep(60)\n")
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[2])]
                                                          + [os.environ.get("PYTHONPATH", "")]))
        child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
        try:
            name = child.stdout.readline().strip()
            assert name.startswith(f"{shm.PREFIX}{child.pid}-")
            assert any(name in line for line in mapped_segments())        # the server maps it
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(10)
        assert not Path("/dev/shm", name).exists()
        deadline = time.monotonic() + 10
        while any(name in line for line in mapped_segments()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(name in line for line in mapped_segments())       # memory released with the connection


def test_a_drawn_camera_mount_reaches_the_server_and_bad_extras_are_refused():
    """roll/yaw (camera_mount) travel as optional camera extras; servers that
    know them rebuild the same camera, a non-number is a protocol error."""
    from dataclasses import replace

    from policies.remote.protocol import decode_observation, encode_observation
    o = obs()
    o = Observation(o.instruction, o.rgb, replace(o.camera, roll_deg=3.5, yaw_deg=-2.0), sample_id=o.sample_id)
    wire = unpack(pack({"type": "infer", "id": 1, "obs": encode_observation(o)}))["obs"]
    assert decode_observation(wire).camera == o.camera
    wire["camera"]["yaw_deg"] = "left"
    with pytest.raises(ProtocolError, match="roll_deg, yaw_deg"):
        decode_observation(wire)
    del wire["camera"]["yaw_deg"], wire["camera"]["roll_deg"]       # an older client: the defaults
    assert decode_observation(wire).camera.roll_deg == 0.0


def test_serve_threads_limits_the_served_models_torch_threads():
    """`serve --threads N` (ServerConfig.threads) sets torch's CPU threads, so a
    server beside its simulator leaves it cores; 0 is refused in one line."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    try:
        with PolicyServer(make_policy("lane-ahead"), ServerConfig(port=0, threads=before + 1)):
            assert torch.get_num_threads() == before + 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(PolicyError, match="--threads 0: must be 1-1024"):
        ServerConfig(port=0, threads=0)


def test_server_segment_refills_a_copy_only_when_nobody_kept_it():
    """The server copies arrays out of the shared segment; the last call's copy
    is reused only when the policy let go of it (a kept array never changes)."""
    seg = shm.ClientSegment(1 << 20)
    srv = shm.ServerSegment(seg.attach_message(1), 1 << 21)
    try:
        a = np.arange(12, dtype=np.float32).reshape(3, 4)
        ref = seg.place({"depth": a})["depth"]
        kept = srv.resolve(ref)                     # the policy keeps this one
        assert np.array_equal(kept, a) and sys.getrefcount(kept) > 2
        seg.place({"depth": a + 100})
        second = srv.resolve(ref)
        assert second is not kept and np.array_equal(kept, a) and np.array_equal(second, a + 100)
        second_id = id(second)
        del second                                  # the policy let go: its buffer is refilled
        seg.place({"depth": a + 200})
        third = srv.resolve(ref)
        assert id(third) == second_id and np.array_equal(third, a + 200) and np.array_equal(kept, a)
    finally:
        srv.close()
        seg.close()
