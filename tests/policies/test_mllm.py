"""MLLM baselines over an OpenAI-compatible API, against a fake server on 127.0.0.1."""
import base64
import json
import time

import cv2
import numpy as np
import pytest

from envs.config import ConfigError
from envs.spec import CameraSpec
from policies.base import Observation
from policies.mllm import BBOX_PROMPT, POLYGON_PROMPT, MLLMPolicy
from policies.mllm.client import ChatClient
from policies.mllm.config import config_from_options
from policies.mllm.parse import clip_polygon, parse_answer
from policies.registry import make_policy
from sim_eval.open_loop import EvalSample, evaluate
from tests.policies.fake_openai import FakeOpenAI, free_port, reply, status

W, H = 320, 180
INSTR = "Park behind the red car on the right."
GOOD_BBOX = '{"has_target": true, "bbox": [[[100, 60], [200, 120]]]}'
GOOD_POLY = '{"has_target": true, "polygon": [[[100, 60], [150, 55], [200, 60], [200, 120], [150, 125], [100, 120]]]}'
NO_TARGET = '{"has_target": false, "bbox": null}'


@pytest.fixture
def server():
    srv = FakeOpenAI(models=["fake", "other-model"]).start()
    yield srv
    srv.stop()


def make(srv, tmp_path, **kw):
    opts = dict(base_url=srv.base_url if srv else "http://127.0.0.1:9/v1", model="fake", resolution=(W, H),
                timeout_s=2.0, retries=2, backoff_s=0.01, backoff_max_s=0.05, cache_dir=str(tmp_path / "cache"))
    opts.update(kw)
    return MLLMPolicy(**opts)


def obs(instruction=INSTR, size=(W, H), seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
    return Observation(instruction, rgb, CameraSpec(width=size[0], height=size[1]), sample_id=f"s{seed}")


def sample(i, exists=True, size=(W, H)):
    w, h = size
    gt = np.zeros((h, w), bool)
    if exists:   # the region of GOOD_BBOX, in this sample's pixels
        gt[int(60 * h / H):int(120 * h / H), int(100 * w / W):int(200 * w / W)] = True
    rng = np.random.default_rng(i)
    return EvalSample(f"s{i}", "single-target" if exists else "no-target", "curbside", INSTR,
                      rng.integers(0, 255, (h, w, 3), dtype=np.uint8), None, None, gt, [],
                      CameraSpec(width=w, height=h))


def rows_of(out):
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]


# -- prompts and config ----------------------------------------------------------------------------------------

def test_prompts_are_the_papers_word_for_word():
    assert BBOX_PROMPT.startswith("Given an image and a movement instruction, analyze if there is a target region")
    assert ('Return the response in the following JSON format: {"has_target": boolean, "bbox": '
            '[[[x1, y1], [x2, y2]], ... [[x1, y1], [x2, y2]]] or null}.') in BBOX_PROMPT
    assert BBOX_PROMPT.endswith("If there is no target region, set 'bbox' to null")
    assert "specifying a 6 points polygon with 12 points in 2D coordinates." in POLYGON_PROMPT
    assert "[x5, y5], [x6, y6]]] or null}'. The coordinates should be in pixels" in POLYGON_PROMPT
    assert POLYGON_PROMPT.endswith("If there is no target region, set 'polygon' to null.")
    for p in (BBOX_PROMPT, POLYGON_PROMPT):
        assert "``" not in p and "\\" not in p and "''" not in p


def test_config_rejects_unknown_and_bad_values():
    cfg = config_from_options({"model": "m", "resolution": "640x360", "temperature": 0})
    assert cfg.resolution == (640, 360) and cfg.temperature == 0.0 and cfg.format == "bbox"
    assert cfg.label == "mllm:m:bbox" and config_from_options({"model": 7}).model == "7"
    with pytest.raises(ConfigError, match="mllm.tempreature: unknown field"):
        config_from_options({"model": "m", "tempreature": 0.5})
    with pytest.raises(ConfigError, match="'box' is not allowed; allowed: bbox, polygon"):
        config_from_options({"model": "m", "format": "box"})
    with pytest.raises(ConfigError, match="model"):
        config_from_options({"base_url": "http://x/v1"})
    with pytest.raises(ConfigError, match="resolution"):
        config_from_options({"model": "m", "resolution": "wide"})
    assert config_from_options({"model": "m", "cache_dir": "none"}).cache_path is None
    with pytest.raises(ValueError, match="bad options|unknown field"):
        make_policy("mllm", model="m", colour="red")
    with pytest.raises(ValueError, match="no checkpoint"):
        make_policy("mllm", checkpoint="x.pt", model="m")


# -- parsing rules (no server) ---------------------------------------------------------------------------------

@pytest.mark.parametrize("text, fmt, status_, n, note", [
    (GOOD_BBOX, "bbox", "ok", 1, None),
    (NO_TARGET, "bbox", "ok", 0, None),
    ("```json\n" + GOOD_BBOX + "\n```", "bbox", "ok", 1, "fenced"),
    ("Sure! Here is the answer: " + GOOD_BBOX + " Hope it helps.", "bbox", "ok", 1, "prose"),
    ("```\n" + GOOD_BBOX, "bbox", "ok", 1, "prose"),                         # unterminated fence
    ("{'has_target': True, 'bbox': [[[100, 60], [200, 120]]]}", "bbox", "ok", 1, "python_literal"),
    ('{"has_target": "true", "bbox": [[[100, 60], [200, 120]]]}', "bbox", "ok", 1, "string"),
    ('{"has_target": true, "bbox": [[100, 60], [200, 120]]}', "bbox", "ok", 1, "unwrapped"),
    ('{"has_target": true, "bbox": [[100, 60, 200, 120], [10, 10, 40, 40]]}', "bbox", "ok", 2, None),
    ("The target is behind the red car.", "bbox", "not_json", 0, None),
    ("", "bbox", "empty_content", 0, None),
    ('{"bbox": [[[100, 60], [200, 120]]]}', "bbox", "bad_schema", 0, "has_target missing"),
    ('{"has_target": 1, "bbox": [[[100, 60], [200, 120]]]}', "bbox", "bad_schema", 0, "not a boolean"),
    ('{"has_target": true, "bbox": "100,60,200,120"}', "bbox", "bad_schema", 0, "not a list"),
    ('{"has_target": true, "boxes": [[[100, 60], [200, 120]]]}', "bbox", "bad_schema", 0, "missing"),
    ('[[[100, 60], [200, 120]]]', "bbox", "bad_schema", 0, "not an object"),
    ('{"has_target": true, "bbox": null}', "bbox", "no_usable_region", 0, "null"),
    ('{"has_target": true, "bbox": []}', "bbox", "no_usable_region", 0, None),
    ('{"has_target": false, "bbox": [[[100, 60], [200, 120]]]}', "bbox", "ok", 0, "ignored"),
    ('{"has_target": true, "bbox": [[[200, 60], [100, 120]]]}', "bbox", "no_usable_region", 0, "x2 < x1"),
    ('{"has_target": true, "bbox": [[[100, 60], [100, 120]]]}', "bbox", "no_usable_region", 0, "zero area"),
    ('{"has_target": true, "bbox": [[[NaN, 60], [200, 120]]]}', "bbox", "no_usable_region", 0, "NaN"),
    ('{"has_target": true, "bbox": [[[100, 60], [Infinity, 120]]]}', "bbox", "no_usable_region", 0, "NaN/inf"),
    ('{"has_target": true, "bbox": [[["a", 60], [200, 120]]]}', "bbox", "no_usable_region", 0, "bad shape"),
    ('{"has_target": true, "bbox": [[[true, 60], [200, 120]]]}', "bbox", "no_usable_region", 0, "bad shape"),
    ('{"has_target": true, "bbox": [[[-50, 60], [200, 400]]]}', "bbox", "ok", 1, "clipped"),
    ('{"has_target": true, "bbox": [[[400, 60], [500, 120]]]}', "bbox", "no_usable_region", 0, "outside"),
    ('{"has_target": true, "bbox": [[[200, 60], [100, 120]], [[10, 10], [40, 40]]]}', "bbox", "ok", 1, "x2 < x1"),
    (GOOD_POLY, "polygon", "ok", 1, None),
    ('{"has_target": true, "polygon": [[10, 10], [60, 10], [60, 50]]}', "polygon", "ok", 1, "unwrapped"),
    ('{"has_target": true, "polygon": [[10, 10, 60, 10, 60, 50]]}', "polygon", "ok", 1, None),
    ('{"has_target": true, "polygon": [[[10, 10], [60, 10]]]}', "polygon", "no_usable_region", 0, "bad shape"),
    ('{"has_target": true, "polygon": [[[10, 10], [20, 20], [30, 30]]]}', "polygon", "no_usable_region", 0, "zero"),
    ('{"has_target": true, "polygon": [[[-100, 10], [60, 10], [60, 500]]]}', "polygon", "ok", 1, "clipped"),
    (GOOD_BBOX, "polygon", "bad_schema", 0, "'polygon' missing"),       # answered in the other format
])
def test_parse_rules(text, fmt, status_, n, note):
    pred, st, raw = parse_answer(text, fmt, W, H)
    assert st == status_ == pred.meta["mllm_status"] and raw == text == pred.meta["raw"]
    assert len(pred.polygons) == n and pred.exists == (n > 0)
    for p in pred.polygons:
        assert np.isfinite(p).all() and (p[:, 0] >= 0).all() and (p[:, 0] <= W).all()
        assert (p[:, 1] >= 0).all() and (p[:, 1] <= H).all()
    if note:
        assert any(note in x for x in pred.meta["mllm_notes"]), pred.meta["mllm_notes"]


def test_box_becomes_clockwise_polygon_from_top_left_and_coords_scale():
    pred, st, _ = parse_answer(GOOD_BBOX, "bbox", W, H)
    assert st == "ok"
    np.testing.assert_allclose(pred.polygons[0], [[100, 60], [200, 60], [200, 120], [100, 120]])
    pred, _, _ = parse_answer('{"has_target": true, "bbox": [[[500, 500], [1000, 1000]]]}', "bbox", W, H,
                              coords="norm1000")
    np.testing.assert_allclose(pred.polygons[0], [[160, 90], [320, 90], [320, 180], [160, 180]])
    clipped = clip_polygon(np.array([[-10.0, -10], [50, -10], [50, 50], [-10, 50]]), W, H)
    assert clipped.min() == 0 and clipped.max() == 50 and len(clipped) == 4


# -- against the fake server -----------------------------------------------------------------------------------

@pytest.mark.parametrize("fmt, answer, expect", [
    ("bbox", GOOD_BBOX, [[100, 60], [200, 60], [200, 120], [100, 120]]),
    ("polygon", GOOD_POLY, [[100, 60], [150, 55], [200, 60], [200, 120], [150, 125], [100, 120]]),
])
def test_good_answers_in_both_formats_and_the_request_sent(server, tmp_path, fmt, answer, expect):
    server.script([reply(answer)])
    pol = make(server, tmp_path, format=fmt, temperature=0.7)
    pred = pol.predict(obs(size=(640, 360)))          # another size: resized here, polygons mapped back
    assert pred.meta["mllm_status"] == "ok" and pred.meta["raw"] == answer and not pred.meta["mllm_cached"]
    assert pred.meta["mllm_attempts"] == 1 and pred.meta["mllm_latency_ms"] > 0
    np.testing.assert_allclose(pred.polygons[0], np.array(expect) * 2)
    req = server.chat_requests[-1]["json"]
    assert req["model"] == "fake" and req["temperature"] == 0.7
    img_part, text_part = req["messages"][0]["content"]
    assert text_part["text"] == (BBOX_PROMPT if fmt == "bbox" else POLYGON_PROMPT) + f"\n\nInstruction: {INSTR}"
    url = img_part["image_url"]["url"]
    assert url.startswith("data:image/jpeg;base64,")
    img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (H, W, 3)


BAD_BODIES = [
    ({"status": 200, "body": {"id": "x", "choices": []}}, "empty_choices"),
    ({"status": 200, "body": {"choices": [{"message": {"role": "assistant", "content": None}}]}}, "empty_content"),
    ({"status": 200, "body": "<html>gateway says hi</html>"}, "bad_response"),
    ({"status": 200, "body": {"object": "error", "message": "oops"}}, "bad_response"),
    (reply("I cannot determine that."), "not_json"),
    (reply("```json\n" + GOOD_BBOX + "\n```"), "ok"),
    (reply('{"has_target": true, "bbox": [[[NaN, 1], [2, 3]]]}'), "no_usable_region"),
    (reply('{"has_target": true, "bbox": [[[300, 10], [200, 90]]]}'), "no_usable_region"),
    (reply('{"has_target": true, "bbox": [[[-5, -5], [9000, 9000]]]}'), "ok"),
    (reply('{"has_target": "maybe"}'), "bad_schema"),
    (status(400), "http_400"),
    (status(401), "http_401"),
]


@pytest.mark.parametrize("action, expect", BAD_BODIES)
def test_malformed_answers_are_recorded_never_raised(server, tmp_path, action, expect):
    server.script([action])
    pred = make(server, tmp_path).predict(obs())
    assert pred.meta["mllm_status"] == expect
    assert isinstance(pred.meta["raw"], str)
    if expect != "ok":
        assert pred.exist_prob == 0.0 and pred.polygons == []
    if expect.startswith("http_4"):    # client errors are not retried
        assert len(server.chat_requests) == 1 and pred.meta["mllm_attempts"] == 1
        assert "fake error" in pred.meta["raw"] and pred.meta["mllm_error"].startswith("HTTP 4")


def test_429_then_success_is_retried_with_backoff(server, tmp_path):
    server.script([status(429, headers={"Retry-After": "0.02"}), status(500), reply(GOOD_BBOX)])
    pred = make(server, tmp_path, retries=3).predict(obs())
    assert pred.meta["mllm_status"] == "ok" and pred.meta["mllm_attempts"] == 3 and len(pred.polygons) == 1
    assert len(server.chat_requests) == 3


def test_500_after_all_retries_is_a_recorded_no_target_answer(server, tmp_path):
    server.script([status(500)] * 5)
    pred = make(server, tmp_path, retries=2).predict(obs())
    assert pred.meta["mllm_status"] == "http_500" and pred.meta["mllm_attempts"] == 3
    assert len(server.chat_requests) == 3 and pred.exist_prob == 0.0
    assert "after 3 attempts" in pred.meta["mllm_error"] and "\n" not in pred.meta["mllm_error"]


def test_backoff_is_exponential_capped_and_honours_retry_after():
    c = ChatClient("http://127.0.0.1:9/v1", backoff_s=0.5, backoff_max_s=3.0)
    assert [c.backoff(k) for k in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert c.backoff(0, retry_after=2.5) == 2.5 and c.backoff(0, retry_after=99) == 3.0


def test_slow_answer_past_the_timeout(server, tmp_path):
    server.script([{"delay": 5.0, **reply(GOOD_BBOX)}] * 2 + [reply(GOOD_BBOX)])
    pol = make(server, tmp_path, timeout_s=0.2, retries=1)
    t = time.perf_counter()
    pred = pol.predict(obs())
    assert time.perf_counter() - t < 2.0
    assert pred.meta["mllm_status"] == "timeout" and pred.meta["mllm_attempts"] == 2 and pred.exist_prob == 0.0
    assert "within 0.2 s" in pred.meta["mllm_error"]
    assert pol.predict(obs()).meta["mllm_status"] == "ok"       # the next call goes through


def test_dropped_connection_is_retried_then_recorded(server, tmp_path):
    server.script([{"drop": True}, reply(GOOD_BBOX)])
    assert make(server, tmp_path).predict(obs()).meta["mllm_status"] == "ok"
    server.script([{"drop": True}] * 3)
    pred = make(server, tmp_path, retries=2).predict(obs(seed=1))
    assert pred.meta["mllm_status"] == "connection_error" and pred.meta["mllm_attempts"] == 3


def test_server_going_away_mid_run_gives_rows_not_a_crash(server, tmp_path):
    server.script([reply(GOOD_BBOX), {"stop": True}])
    samples = [sample(0), sample(1), sample(2, exists=False), sample(3)]
    summary = evaluate(make(server, tmp_path), samples, tmp_path / "run", quiet=True)
    rows = rows_of(tmp_path / "run")
    assert [r["status"] for r in rows] == ["ok"] + ["policy_error"] * 3     # a failed call is not a silent ok
    assert [r["error_class"] for r in rows] == [None] + ["connection"] * 3
    assert [r["mllm_status"] for r in rows] == ["ok", "connection_error", "connection_error", "connection_error"]
    # scoring rule: no usable mask = a no-target answer
    assert [r["outcome"] for r in rows] == ["TP", "FN", "TN", "FN"]
    assert rows[0]["iou"] > 0.95 and rows[1]["raw"] == "" and "cannot reach" in rows[3]["mllm_error"]
    assert summary["status_counts"] == {"ok": 1, "policy_error": 3} and summary["accuracy"] == 50.0
    assert summary["errors"]["failed_calls"] == 3 and summary["errors"]["errors_by_class"] == {"connection": 3}


def test_rows_record_raw_text_and_status_and_are_scored(server, tmp_path):
    server.script([reply(GOOD_BBOX), reply('{"has_target": true, "bbox": null}'), reply("no idea"),
                   reply(NO_TARGET)])
    samples = [sample(0, size=(640, 360)), sample(1), sample(2, exists=False), sample(3, exists=False)]
    evaluate(make(server, tmp_path), samples, tmp_path / "run", quiet=True)
    rows = rows_of(tmp_path / "run")
    assert [r["mllm_status"] for r in rows] == ["ok", "no_usable_region", "not_json", "ok"]
    assert [r["outcome"] for r in rows] == ["TP", "FN", "TN", "TN"]
    assert rows[0]["raw"] == GOOD_BBOX and rows[2]["raw"] == "no idea" and rows[0]["iou"] > 0.95
    assert rows[0]["pred_polygons"][0] == [[200.0, 120.0], [400.0, 120.0], [400.0, 240.0], [200.0, 240.0]]
    assert all(r["mllm_latency_ms"] > 0 and r["mllm_cached"] is False for r in rows)


def test_cache_makes_a_second_run_send_no_request(server, tmp_path):
    server.script([reply(GOOD_BBOX), reply(NO_TARGET), reply("garbage"), status(500), status(500), status(500)])
    samples = [sample(0), sample(1, exists=False), sample(2), sample(3)]
    evaluate(make(server, tmp_path), samples, tmp_path / "a", quiet=True)
    n_first = len(server.chat_requests)
    assert n_first == 6                                   # the last sample's 500s are not cached
    server.default = status(503)
    server.script([reply(GOOD_BBOX)])                     # only the uncached sample asks again
    evaluate(make(server, tmp_path), samples, tmp_path / "b", quiet=True)
    assert len(server.chat_requests) == n_first + 1
    a, b = rows_of(tmp_path / "a"), rows_of(tmp_path / "b")
    assert [r["mllm_cached"] for r in b] == [True, True, True, False]
    for ra, rb in zip(a[:3], b[:3]):
        assert (ra["raw"], ra["mllm_status"], ra["iou"], ra["pred_polygons"]) == \
               (rb["raw"], rb["mllm_status"], rb["iou"], rb["pred_polygons"])
        assert rb["mllm_latency_ms"] == ra["mllm_latency_ms"] and rb["mllm_attempts"] == 0
    # a third run answers everything from the cache: no request at all
    n = len(server.chat_requests)
    evaluate(make(server, tmp_path), samples, tmp_path / "c", quiet=True)
    assert len(server.chat_requests) == n and all(r["mllm_cached"] for r in rows_of(tmp_path / "c"))
    # the key holds the temperature (and model, prompt, image): a new temperature asks again
    server.default = reply(NO_TARGET)
    assert make(server, tmp_path, temperature=0.5).predict(obs()).meta["mllm_cached"] is False
    assert len(server.chat_requests) == n + 1


def test_cache_can_be_disabled_and_survives_corrupt_files(server, tmp_path):
    pol = make(server, tmp_path, cache_dir="none")
    pol.predict(obs())
    pol.predict(obs())
    assert len(server.chat_requests) == 2
    pol = make(server, tmp_path)
    pol.predict(obs())
    files = list((tmp_path / "cache").glob("*/*.json"))
    assert len(files) == 1 and not list((tmp_path / "cache").glob("*/*.tmp"))
    files[0].write_text("{ not json")
    assert make(server, tmp_path).predict(obs()).meta["mllm_cached"] is False
    assert make(server, tmp_path).predict(obs()).meta["mllm_cached"] is True


def test_api_key_is_sent_but_never_written(server, tmp_path, monkeypatch):
    secret = "sk-test-SECRET-0123456789"
    server.require_key = secret
    monkeypatch.setenv("MY_VLM_KEY", secret)
    server.script([reply(GOOD_BBOX)])
    pol = make(server, tmp_path, api_key_env="MY_VLM_KEY")
    pol.health_check()
    evaluate(pol, [sample(0)], tmp_path / "run", quiet=True)
    assert server.chat_requests[0]["headers"]["Authorization"] == f"Bearer {secret}"
    monkeypatch.setenv("MY_VLM_KEY", "wrong-key")
    bad = make(server, tmp_path, api_key_env="MY_VLM_KEY", cache_dir="none")
    pred = bad.predict(obs(seed=5))
    assert pred.meta["mllm_status"] == "http_401" and "$MY_VLM_KEY" in pred.meta["mllm_error"]
    with pytest.raises(ValueError, match=r"\$MY_VLM_KEY"):
        bad.health_check()
    written = "".join(p.read_text() for p in tmp_path.rglob("*") if p.is_file())
    assert "results" in str(list(tmp_path.rglob("*.jsonl"))) and secret not in written
    assert secret not in repr(pol) + repr(pol._client) + json.dumps(pol.describe()) + json.dumps(pred.meta)


def test_concurrency_limit_in_predict_batch(server, tmp_path):
    server.default = {"delay": 0.25, **reply(NO_TARGET)}
    pol = make(server, tmp_path, max_concurrency=3, cache_dir="none")
    t = time.perf_counter()
    preds = pol.predict_batch([obs(seed=i) for i in range(6)])
    dt = time.perf_counter() - t
    assert [p.meta["mllm_status"] for p in preds] == ["ok"] * 6
    # 3 at once (parallel, never more) and so at least two rounds of 0.25 s; no upper bound on dt, which
    # a loaded machine stretches (max_in_flight == 3 already shows the calls overlapped)
    assert server.max_in_flight == 3 and dt > 0.45


# -- health check and the CLI ----------------------------------------------------------------------------------

def test_health_check(server, tmp_path):
    make(server, tmp_path).health_check()
    make(server, tmp_path, model="other-model").health_check()
    with pytest.raises(ValueError) as e:
        make(server, tmp_path, model="gpt-5o").health_check()
    assert "model 'gpt-5o' is not served" in str(e.value) and "fake, other-model" in str(e.value)
    port = free_port()
    with pytest.raises(ValueError, match=f"cannot reach http://127.0.0.1:{port}/v1/models"):
        MLLMPolicy(model="fake", base_url=f"http://127.0.0.1:{port}/v1", cache_dir="none").health_check()
    n = len(server.requests)
    make(server, tmp_path, model="unlisted", health_check=False).health_check()
    assert len(server.requests) == n and not server.chat_requests


def _cli(args, capsys):
    from sim_eval.cli import main
    code = main(args)
    return code, capsys.readouterr()


def test_cli_unreachable_or_wrong_model_fails_in_one_line_before_any_sample(server, tmp_path, capsys):
    port = free_port()
    base = ["eval", "--policy", "mllm", "--split", "test", "--n", "2", "--out", str(tmp_path / "o"), "--quiet",
            "--policy-opt", "cache_dir=none"]
    code, cap = _cli(base + ["--policy-opt", f"base_url=http://127.0.0.1:{port}/v1", "--policy-opt", "model=fake"],
                     capsys)
    err = cap.err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "cannot reach" in err[0] and not (tmp_path / "o").exists()
    code, cap = _cli(base + ["--policy-opt", f"base_url={server.base_url}", "--policy-opt", "model=nope"], capsys)
    err = cap.err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "'nope' is not served" in err[0]
    code, cap = _cli(base + ["--policy-opt", f"base_url={server.base_url}"], capsys)
    assert code == 2 and "model" in cap.err and len(cap.err.strip().splitlines()) == 1
    assert not server.chat_requests


def test_cli_eval_end_to_end_with_mllm_format(server, tmp_path, capsys):
    server.default = reply('{"has_target": true, "polygon": [[[40, 100], [280, 100], [280, 170], [40, 170]]]}')
    out = tmp_path / "o"
    code, cap = _cli(["eval", "--policy", "mllm", "--policy-opt", f"base_url={server.base_url}",
                      "--policy-opt", "model=fake", "--policy-opt", f"resolution={W}x{H}",
                      "--policy-opt", f"cache_dir={tmp_path / 'cache'}", "--mllm-format", "polygon",
                      "--split", "test", "--n", "2", "--resolution", "320x180", "--out", str(out), "--json"], capsys)
    assert code == 0, cap.err
    summary = json.loads(cap.out)
    assert summary["policy"] == "mllm:fake:polygon" and summary["n"] == 2
    rows = rows_of(out)
    assert [r["mllm_status"] for r in rows] == ["ok", "ok"] and all(r["status"] == "ok" for r in rows)
    assert all("6 points polygon" in r["json"]["messages"][0]["content"][1]["text"] for r in server.chat_requests)


# -- closed loop -----------------------------------------------------------------------------------------------

def test_closed_loop_runs_and_survives_the_server_going_away(server, tmp_path):
    import concurrent.futures as futures

    from envs.config import from_dict
    from envs.spec import ScenarioSpec
    from sim_eval.closed_loop import LoopConfig, run_episode
    spec = from_dict(ScenarioSpec, {
        "id": "t", "family": "curbside", "instruction": "Stop behind the blue bus.", "ego": {"speed_mps": 8.0},
        "landmarks": [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 30}],
        "targets": [], "max_steps": 80})
    cfg = LoopConfig(camera_width=W, camera_height=H, policy_timeout_s=5.0)
    pool = futures.ThreadPoolExecutor(max_workers=1)
    try:
        row = run_episode(spec, make(server, tmp_path, cache_dir="none"), cfg, pool)
        assert row["status"] == "ok" and row["outcome"] == "declined", (row["status"], row["error"])
        n = len(server.chat_requests)
        assert n == len(row["frames"]) > 3
        server.script([reply(NO_TARGET), {"stop": True}])
        row = run_episode(spec, make(server, tmp_path, cache_dir="none", retries=1), cfg, pool)
        # the failed calls are answered no-target (the episode still declines) and counted
        assert row["status"] == "policy_error" and row["outcome"] == "declined", (row["status"], row["error"])
        assert row["error_class"] == "connection" and row["failed_calls"] == row["policy_calls"] - 1 > 0
        assert len(row["frames"]) > 3 and len(server.chat_requests) == n + 2
    finally:
        pool.shutdown(wait=False)
