"""Per-episode timeline: the policy's existence probability and IoU per
grounding, the controller's goal error, its state (searching, approaching,
committed, arrived) and its commit, against time."""
from __future__ import annotations

import numpy as np

from sim_eval.metrics.temporal import point_polygon_distance
from sim_eval.report.charts import _figure, _png


def timeline_series(row: dict) -> dict:
    """Times (s) and values of a closed-loop row's timeline (pure; what the chart draws)."""
    steps, dt = row.get("steps") or 0, None
    if steps and row.get("sim_time_s"):
        dt = float(row["sim_time_s"]) / steps
    dt = dt or 0.2
    frames = row.get("frames") or []
    regions = [np.asarray(r, dtype=float) for r in row.get("regions") or []]
    goal = [(g[0] * dt, min(point_polygon_distance(np.array(g[1:3], float), p) for p in regions))
            for g in row.get("goal_trace") or [] if regions]
    return {"t": [f["step"] * dt for f in frames], "exist_prob": [f.get("exist_prob") for f in frames],
            "iou": [f.get("iou") for f in frames], "gt_present": [f.get("gt_type") != "no-target" for f in frames],
            "goal_t": [t for t, _ in goal], "goal_error_m": [e for _, e in goal],
            "commit_s": None if row.get("commit_step") is None else row["commit_step"] * dt,
            "ctrl": [f.get("ctrl") for f in frames]}


PHASE_COLORS = {"searching": "#d9d9d9", "approaching": "#9ecae1", "committed": "#3182bd", "arrived": "#31a354"}


def timeline_png(row: dict, title: str | None = None) -> bytes:
    s = timeline_series(row)
    fig = _figure(6.4, 2.7)
    ax, strip = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": (6, 1)})
    t = s["t"]
    for i, phase in enumerate(s["ctrl"]):            # the controller's state, one band per grounding
        if phase in PHASE_COLORS:
            end = t[i + 1] if i + 1 < len(t) else t[i] + (t[1] - t[0] if len(t) > 1 else 0.4)
            strip.axvspan(t[i], end, color=PHASE_COLORS[phase], lw=0)
    strip.set_yticks([])
    strip.set_ylabel("ctrl", fontsize=7)
    for phase, colour in PHASE_COLORS.items():
        strip.plot([], [], color=colour, lw=4, label=phase)
    if any(s["ctrl"]):
        strip.legend(fontsize=5, frameon=False, ncol=4, loc="upper right")
    strip.tick_params(labelsize=7)
    for i, present in enumerate(s["gt_present"]):    # shade (light red) the groundings with the target in view
        if present and i + 1 < len(t):
            ax.axvspan(t[i], t[i + 1], color="#fde0dd", lw=0)
    ax.plot(t, [v if v is not None else np.nan for v in s["exist_prob"]], "-o", ms=2, lw=1, label="exist_prob")
    ax.plot(t, s["iou"], "-s", ms=2, lw=1, label="IoU")
    ax.set_ylim(-0.05, 1.05)
    strip.set_xlabel("time, s", fontsize=8)
    if s["commit_s"] is not None:
        ax.axvline(s["commit_s"], color="k", ls="--", lw=0.8, label="commit")
    handles, labels = ax.get_legend_handles_labels()
    if s["goal_t"]:
        ax2 = ax.twinx()
        (line,) = ax2.plot(s["goal_t"], s["goal_error_m"], color="#d62728", lw=1)
        handles, labels = handles + [line], labels + ["goal error, m"]
        ax2.set_ylabel("goal error, m", fontsize=8)
        ax2.tick_params(labelsize=7)
        ax2.set_ylim(bottom=0)
    ax.legend(handles, labels, fontsize=6, frameon=False, loc="upper left")
    ax.tick_params(labelsize=7)
    oc = row.get("outcome") or row.get("status")
    ax.set_title(title or f"{row.get('id')}: {oc}", fontsize=8)
    return _png(fig)
