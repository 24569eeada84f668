import json

import numpy as np
import pytest

from envs.spec import CameraSpec
from policies.base import Policy, Prediction, Requirements
from policies.registry import default_registry, make_policy
from sim_eval.eval_data import eval_samples
from sim_eval.open_loop import EvalSample, evaluate, summarize_rows
from sim_eval.runlog import read_rows


@pytest.fixture(scope="module")
def samples():
    it, n = eval_samples(split="test", n=24, seed=3, resolution="320x180")
    return list(it)


def test_oracle_scores_100(samples, tmp_path):
    s = evaluate(make_policy("oracle"), samples, tmp_path, quiet=True)
    assert s["msIoU"] == 100.0 and s["accuracy"] == 100.0 and s["reads_ground_truth"] is True


def test_no_target_scores_msiou_equal_to_the_no_target_share(samples, tmp_path):
    s = evaluate(make_policy("no-target"), samples, tmp_path, quiet=True)
    share = 100.0 * sum(x.type == "no-target" for x in samples) / len(samples)
    assert s["msIoU"] == pytest.approx(share, abs=1e-9) and s["accuracy"] == pytest.approx(share, abs=1e-9)
    assert s["reads_ground_truth"] is False


@pytest.mark.parametrize("name", ["lane-ahead", "random", "gt-existence+lane"])
def test_baselines_run_and_are_deterministic(name, samples, tmp_path):
    a = evaluate(make_policy(name), samples, tmp_path / "a", quiet=True)
    b = evaluate(make_policy(name), list(reversed(samples)), tmp_path / "b", quiet=True)
    for k in ("msIoU", "P@0.1", "P@0.2", "accuracy", "gIoU", "cIoU", "confusion"):
        assert a[k] == b[k]
    assert 0.0 <= a["msIoU"] < 100.0


def test_gt_existence_lane_has_perfect_accuracy(samples, tmp_path):
    s = evaluate(make_policy("gt-existence+lane"), samples, tmp_path, quiet=True)
    assert s["accuracy"] == 100.0


def test_unknown_policy_lists_known():
    with pytest.raises(ValueError, match="known: oracle, no-target"):
        make_policy("gpt-7")
    assert "oracle" in default_registry().names()


class _Bad(Policy):
    name = "bad"

    def __init__(self, mode):
        self.mode = mode

    def _predict(self, obs):
        w, h = obs.size
        if self.mode == "nan":
            return Prediction(1.0, [np.array([[np.nan, 1], [2, 3], [4, 5]])])
        if self.mode == "two":
            return Prediction(1.0, [np.array([[1.0, 1], [2, 3]])])
        if self.mode == "bowtie":
            return Prediction(1.0, [np.array([[0.0, 0], [w, h], [w, 0], [0, h]])])
        if self.mode == "far":
            return Prediction(1.0, [np.array([[-1e7, 0], [1e7, 0], [0, 1e7]])])
        if self.mode == "prob":
            return Prediction(1.7, [np.array([[0.0, h / 2], [w, h / 2], [w, h], [0, h]])])
        raise RuntimeError("model exploded")


@pytest.mark.parametrize("mode, invalid, status", [
    ("nan", 1, "ok"), ("two", 1, "ok"), ("far", 1, "ok"), ("prob", 1, "ok"), ("raise", 1, "policy_error"),
    ("bowtie", 0, "ok"),
])
def test_bad_predictions_are_scored_by_rule_and_counted(mode, invalid, status, samples, tmp_path):
    s = evaluate(_Bad(mode), samples[:6], tmp_path, quiet=True)
    rows, _ = read_rows(tmp_path / "results.jsonl")
    assert len(rows) == 6 and all(r["status"] == status for r in rows)
    assert s["invalid_predictions"] == invalid * 6
    if mode in ("nan", "two", "far", "prob", "raise"):
        # no usable mask / invalid probability: answered as absent
        assert all(not r["pred_exists"] for r in rows)
    if mode == "raise":
        assert "model exploded" in rows[0]["error"]


def test_results_written_as_they_go_and_resume(samples, tmp_path):
    evaluate(make_policy("random"), samples[:10], tmp_path, quiet=True)
    with pytest.raises(ValueError, match="--resume"):
        evaluate(make_policy("random"), samples, tmp_path, quiet=True)
    # simulate a kill mid-write: a partial last line
    with open(tmp_path / "results.jsonl", "a") as fh:
        fh.write('{"id": "broken')
    s = evaluate(make_policy("random"), samples, tmp_path, resume=True, quiet=True)
    rows, problems = read_rows(tmp_path / "results.jsonl")
    assert len(rows) == len(samples) and not problems
    full = evaluate(make_policy("random"), samples, tmp_path / "full", quiet=True)
    for k in ("msIoU", "accuracy", "confusion", "by_type"):
        assert s[k] == full[k]
    assert json.loads((tmp_path / "summary.json").read_text())["n"] == len(samples)
    assert summarize_rows(rows)["msIoU"] == s["msIoU"]


def test_policy_resolution_is_honoured_and_polygons_mapped_back(tmp_path):
    seen = {}

    class Low(Policy):
        name = "low"
        requirements = Requirements(resolution=(160, 90), ground_truth=True)

        def _predict(self, obs):
            seen["shape"] = obs.rgb.shape
            sx = 160 / 320
            return Prediction(1.0, [p * sx for p in obs.ground_truth.polygons])

    mask = np.zeros((180, 320), bool)
    mask[100:140, 100:200] = True
    poly = np.array([[100.0, 100], [200, 100], [200, 140], [100, 140]])
    smp = EvalSample("s", "single-target", "curbside", "x", np.zeros((180, 320, 3), np.uint8), None, None, mask,
                     [poly], CameraSpec(width=320, height=180))
    s = evaluate(Low(), [smp], tmp_path, quiet=True)
    assert seen["shape"] == (90, 160, 3) and s["msIoU"] > 99.0
