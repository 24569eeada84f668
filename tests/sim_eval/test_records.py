"""Typed rows (sim_eval/records.py): what the loops write reads back into the
same record and the same JSON; rows no summary or report could use are
rejected with one line naming the field."""
import json
import pickle

import pytest

from policies.registry import make_policy
from sim_eval.closed_loop import LoopConfig, run_episode, scenario_type
from sim_eval.eval_data import eval_samples
from sim_eval.open_loop import evaluate_sample
from sim_eval.records import ABSENT, ROW_SCHEMA_VERSION, EpisodeRow, FrameRecord, RowError, SampleRow, frame_samples
from sim_eval.rows import CLOSED, OPEN, row_problem
from sim_eval.run import load_episodes
from sim_eval.suites import suite_path

CFG = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0)


@pytest.fixture(scope="module")
def episode_row():
    spec = load_episodes(suite_path("smoke"), 1)[0]
    return run_episode(spec, make_policy("oracle"), CFG)


@pytest.fixture(scope="module")
def sample_rows():
    samples, _ = eval_samples(split="test", n=3, seed=0, resolution="320x180")
    return [evaluate_sample(make_policy(p), s) for s, p in zip(samples, ("oracle", "no-target", "oracle"))]


def _written(row: dict) -> dict:
    return json.loads(json.dumps(row, sort_keys=True))


def test_an_episode_row_round_trips(episode_row):
    obj = _written(episode_row)
    rec = EpisodeRow.from_json(obj)
    assert rec.frames and all(isinstance(f, FrameRecord) for f in rec.frames)
    assert rec.to_json() == obj                              # the JSON written is the JSON read
    assert EpisodeRow.from_json(rec.to_json()) == rec        # and the record read is the record written
    assert rec.extra == {} and rec.get("outcome") == obj["outcome"] == "success"
    assert pickle.loads(pickle.dumps(rec)) == rec            # rows travel from worker processes


def test_a_sample_row_round_trips(sample_rows):
    for row in sample_rows:
        obj = _written(row)
        rec = SampleRow.from_json(obj)
        assert rec.to_json() == obj and SampleRow.from_json(rec.to_json()) == rec


def test_unknown_keys_are_kept_and_absent_fields_stay_absent():
    obj = {"id": "x", "type": "no-target", "outcome": "TN", "iou": 0.0, "future_field": [1, 2]}
    rec = SampleRow.from_json(obj)
    assert rec.extra == {"future_field": [1, 2]} and rec.status is ABSENT and rec.to_json() == obj


def test_failed_rows_have_no_outcome_and_zero_timing():
    spec = load_episodes(suite_path("smoke"), 1)[0]
    row = EpisodeRow.failed(spec, scenario_type(spec), "sim_error", "worker died", "oracle", stress=("blur:2",))
    obj = row.to_json()
    assert obj["status"] == "sim_error" and obj["outcome"] is None and obj["frames"] == []
    assert obj["wall_s"] == obj["sim_ms"] == 0.0 and obj["stress"] == ["blur:2"] and "error_class" not in obj
    assert row_problem(obj, CLOSED) is None and EpisodeRow.from_json(obj) == row
    with pytest.raises(ValueError, match="status 'ok' is not one of policy_error, sim_error"):
        EpisodeRow.failed(spec, scenario_type(spec), "ok", "no")


def test_the_schema_version_is_the_one_rows_carry(tmp_path):
    from sim_eval.run import run_suite
    spec = load_episodes(suite_path("smoke"), 1)
    run_suite(spec, make_policy("oracle"), tmp_path, cfg=CFG, quiet=True)
    row = json.loads((tmp_path / "results.jsonl").read_text())
    assert row["schema"] == ROW_SCHEMA_VERSION == json.loads((tmp_path / "run.json").read_text())["identity"][
        "row_schema"]


@pytest.mark.parametrize("change, why", [
    ({"status": "fine"}, "status 'fine' is not one of ok, policy_error, sim_error"),
    ({"outcome": "flew"}, "outcome 'flew' is not one of success, wrong_stop"),
    ({"type": "two-target"}, "type 'two-target' is not one of no-target"),
    ({"frames": "lots"}, "'frames' is not a list"),
    ({"frames": [3]}, "frames[0] is not an object"),
    ({"frames": [{"step": 0, "iou": "high", "intersection": 0, "union": 1}]}, "frames[0].iou is missing or not a number"),
    ({"frames": [{"step": 0, "iou": 0.5, "intersection": 0, "union": 1, "gt_type": "x"}]},
     "frames[0].gt_type 'x' is not one of"),
    ({"frames": [{"step": 0, "iou": 0.5, "intersection": 0, "union": 1, "gt_type": "no-target",
                  "pred_exists": "yes"}]}, "frames[0].pred_exists is missing or not true/false"),
    ({"trajectory": [[0, "y", 0]]}, "trajectory[0] is not [x, y, heading, speed]"),
    ({"goal_trace": [[1, 2]]}, "goal_trace[0] is not [step, x, y]"),
    ({"final_distance_m": "far"}, "'final_distance_m' is not a number"),
    ({"wall_s": float("nan")}, "'wall_s' is not a number"),
    ({"id": ""}, "no id"),
])
def test_bad_episode_rows_are_rejected_in_one_line(episode_row, change, why):
    obj = {**_written(episode_row), **change}
    with pytest.raises(RowError, match=None) as exc:
        EpisodeRow.from_json(obj)
    assert why in str(exc.value) and "\n" not in str(exc.value)
    assert why in row_problem(obj, CLOSED)


@pytest.mark.parametrize("change, why", [
    ({"status": 5}, "status 5 is not one of ok, policy_error, sim_error"),
    ({"type": None}, "type None is not one of"),
    ({"outcome": "success"}, "outcome 'success' is not one of TP, TN, FP, FN"),
    ({"iou": None}, "'iou' is missing or not a number"),
    ({"pred_polygons": {}}, "'pred_polygons' is not a list"),
])
def test_bad_sample_rows_are_rejected_in_one_line(sample_rows, change, why):
    obj = {**_written(sample_rows[0]), **change}
    with pytest.raises(RowError) as exc:
        SampleRow.from_json(obj)
    assert why in str(exc.value)
    assert why in row_problem(obj, OPEN)
    assert row_problem([obj], OPEN) == "not a JSON object"


def test_frames_are_re_keyed_for_the_metrics_in_one_place(episode_row):
    rec = EpisodeRow.from_json(_written(episode_row))
    from_json = frame_samples([episode_row])
    assert frame_samples([rec]) == from_json and len(from_json) == len(episode_row["frames"])
    f = from_json[0]
    assert f["gt_exists"] == (episode_row["frames"][0]["gt_type"] != "no-target") and f["type"] == \
        episode_row["frames"][0]["gt_type"]
