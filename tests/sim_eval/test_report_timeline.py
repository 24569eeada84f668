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


def test_the_timeline_carries_the_controller_state_of_each_grounding():
    row = dict(ROW, frames=[dict(f, ctrl=c) for f, c in zip(ROW["frames"], ("searching", "committed"))])
    assert timeline_series(row)["ctrl"] == ["searching", "committed"]
    assert timeline_png(row) != timeline_png(ROW)           # the state strip is drawn


def test_closed_loop_frames_record_the_controller_phase():
    from policies.registry import make_policy
    from sim_eval.closed_loop import LoopConfig, run_episode
    from sim_eval.run import load_episodes
    from sim_eval.suites import suite_path
    spec = load_episodes(suite_path("smoke"), 1)[0]
    row = run_episode(spec, make_policy("oracle"), LoopConfig(camera_width=320, camera_height=180))
    phases = [f["ctrl"] for f in row["frames"]]
    assert phases[0] in ("searching", "approaching") and set(phases) <= {"searching", "approaching", "committed",
                                                                          "arrived"}
    assert row["outcome"] == "success" and "approaching" in phases
