"""summary.json from rows only: closed-loop runs (summarize_episodes) and
open-loop runs (summarize_rows). Below the loops and the run directory, so
that resuming a run can check its rows without importing the loops."""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from policies.base import Policy
from sim_eval.draws import draw_breakdown
from sim_eval.failures import error_summary
from sim_eval.metrics import summarize
from sim_eval.metrics.intervals import wilson_pct
from sim_eval.metrics.paired import paired_summary
from sim_eval.metrics.summary_intervals import closed_group_intervals, frame_intervals, merge_intervals, open_intervals
from sim_eval.metrics.temporal import summarize_temporal
from sim_eval.phase_timing import PHASES
from sim_eval.records import OUTCOMES, frame_samples

REACH_BINS = (("15-30", 0.0, 30.0), ("30-45", 30.0, 45.0), ("45+", 45.0, float("inf")))


def _rate(num: int, den: int) -> float | None:
    return None if den == 0 else 100.0 * num / den


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return None if not values else float(np.mean(values))


def _group(rows: list[dict]) -> dict:
    target = [r for r in rows if r.get("type") != "no-target"]
    none = [r for r in rows if r.get("type") == "no-target"]
    oc = lambda rs, o: sum(1 for r in rs if r.get("outcome") == o)  # noqa: E731
    return {**closed_group_intervals(rows),
        "n": len(rows),
        "goal_reach_rate": _rate(oc(target, "success"), len(target)),
        "decline_rate": _rate(oc(none, "declined"), len(none)),
        "collision_rate": _rate(oc(rows, "collision"), len(rows)),
        "false_stop_rate": _rate(oc(none, "false_stop"), len(none)),
        "mean_final_distance_m": _mean([r.get("final_distance_m") for r in target if r.get("status") == "ok"]),
        "mean_time_to_goal_s": _mean([r.get("time_to_goal_s") for r in target if r.get("outcome") == "success"]),
    }


def summarize_episodes(rows: list[dict], io_ms: float | None = None) -> dict:
    """summary.json of a closed-loop run, from its rows only."""
    s = _group(rows)
    s["outcomes"] = {o: sum(1 for r in rows if r.get("outcome") == o) for o in OUTCOMES}
    s["status_counts"] = {}
    for r in rows:
        s["status_counts"][r.get("status", "ok")] = s["status_counts"].get(r.get("status", "ok"), 0) + 1
    s["errors"] = error_summary(rows, closed_loop=True)
    frames = frame_samples(rows)
    fs = summarize(frames) if frames else {}
    s["frame_msIoU"] = fs.get("msIoU")
    s["frame_accuracy"] = fs.get("accuracy")
    s["frame_count"] = len(frames)
    s.update(frame_intervals(rows))
    s["policy_ms_per_frame"] = fs.get("ms_per_sample")
    wall = sum(r.get("wall_s", 0.0) for r in rows)
    s["episodes_per_min"] = None if wall <= 0 else 60.0 * len(rows) / wall
    tot = {f"{p}_ms": sum(r.get(f"{p}_ms", 0.0) for r in rows) for p in PHASES}
    if io_ms is not None:                      # the time this invocation spent writing rows: the I/O phase
        tot["io_ms"] = s["io_ms"] = io_ms
    all_ms = sum(tot.values())
    s["time_split"] = {k.replace("_ms", ""): (None if all_ms == 0 else round(100.0 * v / all_ms, 2))
                       for k, v in tot.items()}
    s["by_family"] = {fam: _group([r for r in rows if r.get("family") == fam])
                      for fam in sorted({r.get("family") for r in rows})}
    s["by_type"] = {t: _group([r for r in rows if r.get("type") == t])
                    for t in ("no-target", "single-target", "multi-target")}
    s["goal_reach_by_distance"] = {}
    for name, lo, hi in REACH_BINS:
        sel = [r for r in rows if r.get("type") != "no-target" and r.get("target_distance_m") is not None
               and lo <= r["target_distance_m"] < hi]
        k = sum(1 for r in sel if r.get("outcome") == "success")
        s["goal_reach_by_distance"][name] = {"n": len(sel), "goal_reach_rate": _rate(k, len(sel)),
                                             "goal_reach_rate_ci": wilson_pct(k, len(sel))}
    s.update(draw_breakdown(rows, _group))     # several draws: by_draw and mean_over_draws
    s["temporal"] = summarize_temporal(rows)
    if any(r.get("pair") for r in rows):
        s["paired"] = paired_summary(rows)
    if rows:
        s["policy"] = rows[0].get("policy")
        s["reads_ground_truth"] = bool(rows[0].get("reads_ground_truth"))
    return s


def summarize_rows(rows: list[dict], policy: Policy | Mapping | None = None) -> dict:
    """summary.json of an open-loop run, from its rows only; `policy` (a Policy, or a backend's
    info with "policy" and "reads_ground_truth") names the policy, else the rows do."""
    summary = merge_intervals(summarize(rows), open_intervals(rows))   # *_ci: 95% intervals
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.get("status", "ok")] = counts.get(r.get("status", "ok"), 0) + 1
    summary["status_counts"] = counts
    summary["errors"] = error_summary(rows, closed_loop=False)
    if isinstance(policy, Mapping) and policy.get("policy") is not None:
        summary["policy"] = policy["policy"]
        summary["reads_ground_truth"] = bool(policy.get("reads_ground_truth"))
    elif policy is not None:
        summary["policy"] = policy.name
        summary["reads_ground_truth"] = bool(policy.requirements.ground_truth)
    elif rows:
        summary["policy"] = rows[0].get("policy")
        summary["reads_ground_truth"] = bool(rows[0].get("reads_ground_truth"))
    return summary
