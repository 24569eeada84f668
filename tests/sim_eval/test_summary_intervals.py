from sim_eval.open_loop import summarize_rows
from sim_eval.metrics.intervals import wilson_pct
from sim_eval.report.demo import format_comparison
from sim_eval.report.html import closed_loop_tables
from sim_eval.report.runs import RunData
from sim_eval.run import format_summary, summarize_episodes


def _row(i, typ, outcome, solvable=True, dist=1.0):
    return {"id": f"ep-{i}", "type": typ, "family": "curbside", "status": "ok", "outcome": outcome,
            "final_distance_m": dist, "time_to_goal_s": 5.0 + i if outcome == "success" else None,
            "target_distance_m": 20.0 + i, "solvable": None if typ == "no-target" else solvable,
            "frames": [{"gt_type": "single-target", "pred_exists": i % 2 == 0, "iou": 0.5, "intersection": 1,
                        "union": 2}], "policy": "p"}


ROWS = ([_row(i, "single-target", "success", dist=0.1 * i) for i in range(7)]
        + [_row(7, "single-target", "missed", solvable=False), _row(8, "single-target", "wrong_stop"),
           _row(9, "multi-target", "collision")]
        + [_row(10 + i, "no-target", "declined" if i < 4 else "false_stop") for i in range(5)])


def test_closed_loop_summary_carries_wilson_and_bootstrap_intervals():
    s = summarize_episodes(ROWS)
    assert s["goal_reach_rate"] == 70.0 and s["goal_reach_rate_ci"] == wilson_pct(7, 10)
    assert s["decline_rate_ci"] == wilson_pct(4, 5) and s["false_stop_rate_ci"] == wilson_pct(1, 5)
    assert s["collision_rate_ci"] == wilson_pct(1, 15)
    lo, hi = s["mean_final_distance_m_ci"]
    assert lo < s["mean_final_distance_m"] < hi
    assert s["n_unsolvable"] == 1 and s["goal_reach_rate_solvable"] == 100.0 * 7 / 9
    assert s["goal_reach_rate_solvable_ci"] == wilson_pct(7, 9)
    assert s["by_type"]["single-target"]["goal_reach_rate_ci"] == wilson_pct(7, 9)
    assert s["goal_reach_by_distance"]["15-30"]["goal_reach_rate_ci"] == wilson_pct(7, 10)
    lo, hi = s["frame_accuracy_ci"]
    assert lo <= s["frame_accuracy"] <= hi and hi - lo > 10
    assert summarize_episodes(ROWS) == s                                   # seeded: deterministic
    text = format_summary(s)
    assert f"70.0 [{wilson_pct(7, 10)[0]:.1f}, {wilson_pct(7, 10)[1]:.1f}]" in text and "unsolvable" in text
    assert f"70.0 [{wilson_pct(7, 10)[0]:.1f}," in format_comparison([("p", s)])    # the demo's table
    page = closed_loop_tables([RunData(path=None, name="r", kind="closed-loop", rows=ROWS, summary=s)])
    assert f'70.0 <small class="ci" title="95% interval">[{wilson_pct(7, 10)[0]:.1f}' in page
    assert "not solvable" in page


def test_open_loop_summary_carries_intervals():
    rows = [{"gt_exists": i < 6, "pred_exists": i < 4 or i == 9, "iou": 0.6 if i < 4 else 0.0,
             "intersection": 3 if i < 4 else 0, "union": 5, "type": "single-target" if i < 6 else "no-target",
             "distance_m": 10.0 if i < 6 else None, "status": "ok"} for i in range(10)]
    s = summarize_rows(rows)
    assert s["accuracy"] == 70.0 and s["accuracy_ci"] == wilson_pct(7, 10)
    assert s["T-acc_ci"] == wilson_pct(4, 6) and s["N-acc_ci"] == wilson_pct(3, 4)
    assert s["P@0.2_ci"] == wilson_pct(7, 10) and s["by_type"]["no-target"]["accuracy_ci"] == wilson_pct(3, 4)
    lo, hi = s["msIoU_ci"]
    assert lo < s["msIoU"] < hi and s["by_distance"]["0-25"]["msIoU_ci"] is not None
