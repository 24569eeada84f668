"""The report's per-episode timeline."""
import pytest

from sim_eval.report.timeline import timeline_png, timeline_series

REGION = [[30.0, 2.0], [36.0, 2.0], [36.0, 4.5], [30.0, 4.5]]
ROW = {"id": "e", "outcome": "success", "steps": 10, "sim_time_s": 2.0, "commit_step": 4, "regions": [REGION],
       "frames": [{"step": 0, "gt_type": "no-target", "exist_prob": 0.1, "iou": 0.0},
                  {"step": 2, "gt_type": "single-target", "exist_prob": 0.9, "iou": 0.6}],
       "goal_trace": [[2, 33.0, 7.5], [4, 33.0, 3.0]]}


def test_timeline_series_times_goal_error_and_commit():
    s = timeline_series(ROW)
    assert s["t"] == pytest.approx([0.0, 0.4]) and s["exist_prob"] == [0.1, 0.9]
    assert s["goal_t"] == pytest.approx([0.4, 0.8]) and s["goal_error_m"] == pytest.approx([3.0, 0.0])
    assert s["commit_s"] == pytest.approx(0.8) and s["gt_present"] == [False, True]


def test_timeline_png():
    assert timeline_png(ROW)[:8] == b"\x89PNG\r\n\x1a\n"
    assert timeline_png({"id": "empty", "frames": [], "outcome": None})[:4] == b"\x89PNG"
