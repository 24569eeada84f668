"""`sim-eval run`: closed-loop suites, rows written per episode, resumable.

The summary (design section 8) is computed from the rows only."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from envs.scenario_file import load_scenario_file
from envs.spec import GenerateSpec, ScenarioSpec
from policies.base import Policy
from sim_eval.closed_loop import OUTCOMES, LoopConfig, run_episode
from sim_eval.failures import error_summary, format_errors
from sim_eval.metrics import summarize
from sim_eval.phase_timing import PHASES
from sim_eval.runid import closed_identity, describe_policy, open_run, policy_identity, suite_label
from sim_eval.runlog import RowWriter, write_json

REACH_BINS = (("15-30", 0.0, 30.0), ("30-45", 30.0, 45.0), ("45+", 45.0, float("inf")))


def expand_generate(block: GenerateSpec, index: int, limit: int | None = None) -> list[ScenarioSpec]:
    """Scenarios of a `generate:` block, deterministic in its seed; only the
    first `limit` are drawn (the same as the first `limit` of all of them)."""
    from sim_eval.suites import _draw, no_target_episode, target_episode
    rng_types = np.random.default_rng([block.seed, 99])
    types = list(block.mix)
    p = np.array([block.mix[t] for t in types], dtype=float)
    out = []
    for i in range(block.count if limit is None else min(limit, block.count)):
        typ = types[int(rng_types.choice(len(types), p=p / p.sum()))]
        rng = np.random.default_rng([block.seed, index, i])
        sid = f"gen{index}-{i:04d}"
        seed = int(block.seed * 100_000 + i)
        if typ == "no-target":
            kind = ("absent_color", "absent_category", "wrong_side")[i % 3]
            spec = _draw(lambda: no_target_episode(block.family, rng, kind, sid, seed), rng)
        else:
            spec = _draw(lambda: target_episode(block.family, rng, typ == "multi-target", sid, seed), rng)
        out.append(replace(spec, camera=block.camera, traffic=block.traffic, max_steps=block.max_steps))
    return out


def load_episodes(path: str | Path, episodes: int | None = None) -> list[ScenarioSpec]:
    """Every episode of a suite file (scripted, then generated); rejected whole if invalid."""
    sf = load_scenario_file(str(path))
    specs = list(sf.scenarios)[:episodes]
    for i, block in enumerate(sf.generate):
        if episodes is not None and len(specs) >= episodes:
            break
        specs += expand_generate(block, i, None if episodes is None else episodes - len(specs))
    return specs


def _rate(num: int, den: int) -> float | None:
    return None if den == 0 else 100.0 * num / den


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return None if not values else float(np.mean(values))


def _group(rows: list[dict]) -> dict:
    target = [r for r in rows if r.get("type") != "no-target"]
    none = [r for r in rows if r.get("type") == "no-target"]
    oc = lambda rs, o: sum(1 for r in rs if r.get("outcome") == o)  # noqa: E731
    return {
        "n": len(rows),
        "goal_reach_rate": _rate(oc(target, "success"), len(target)),
        "decline_rate": _rate(oc(none, "declined"), len(none)),
        "collision_rate": _rate(oc(rows, "collision"), len(rows)),
        "false_stop_rate": _rate(oc(none, "false_stop"), len(none)),
        "mean_final_distance_m": _mean([r.get("final_distance_m") for r in target if r.get("status") == "ok"]),
        "mean_time_to_goal_s": _mean([r.get("time_to_goal_s") for r in target if r.get("outcome") == "success"]),
    }


def summarize_episodes(rows: list[dict], io_ms: float | None = None) -> dict:
    """summary.json of a closed-loop run, from its rows only (and `io_ms`, the
    time this invocation spent writing them, if given: the I/O phase)."""
    s = _group(rows)
    s["outcomes"] = {o: sum(1 for r in rows if r.get("outcome") == o) for o in OUTCOMES}
    s["status_counts"] = {}
    for r in rows:
        s["status_counts"][r.get("status", "ok")] = s["status_counts"].get(r.get("status", "ok"), 0) + 1
    s["errors"] = error_summary(rows, closed_loop=True)
    frames = [{"gt_exists": f["gt_type"] != "no-target", "pred_exists": f["pred_exists"], "iou": f["iou"],
               "intersection": f["intersection"], "union": f["union"], "type": f["gt_type"],
               "distance_m": f.get("distance_m"), "ms": f.get("ms"), "invalid": f.get("invalid", 0)}
              for r in rows for f in r.get("frames", [])]
    fs = summarize(frames) if frames else {}
    s["frame_msIoU"] = fs.get("msIoU")
    s["frame_accuracy"] = fs.get("accuracy")
    s["frame_count"] = len(frames)
    s["policy_ms_per_frame"] = fs.get("ms_per_sample")
    wall = sum(r.get("wall_s", 0.0) for r in rows)
    s["episodes_per_min"] = None if wall <= 0 else 60.0 * len(rows) / wall
    tot = {f"{p}_ms": sum(r.get(f"{p}_ms", 0.0) for r in rows) for p in PHASES}
    if io_ms is not None:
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
        s["goal_reach_by_distance"][name] = {"n": len(sel), "goal_reach_rate": _rate(
            sum(1 for r in sel if r.get("outcome") == "success"), len(sel))}
    if rows:
        s["policy"] = rows[0].get("policy")
        s["reads_ground_truth"] = bool(rows[0].get("reads_ground_truth"))
    return s


def run_suite(specs: list[ScenarioSpec], policy: Policy, out_dir: str | Path, resume: bool = False,
              cfg: LoopConfig = LoopConfig(), quiet: bool = False, suite: str | Path | None = None) -> dict:
    """Run `specs` with `policy` into `out_dir` (rows, summary.json, run.json,
    scenarios.yaml). `suite` (a shipped suite's name or a file) is recorded in
    the run identity; the summary covers exactly `specs`."""
    pol = policy_identity(describe_policy(policy))
    run = open_run(out_dir, closed_identity(pol, cfg, suite_label(suite)), resume,
                   closed_run_info(pol, specs, suite))
    out = run.out
    done = set(run.done)
    from sim_eval.report.runs import save_scenarios; save_scenarios(out, specs, cfg)  # noqa: E702 (for reports/replay)
    from tqdm import tqdm
    import concurrent.futures as futures
    pool = None   # the episode runner times policy calls out itself (interval timer)
    io_ms = 0.0
    bar = tqdm(total=len(specs), disable=quiet, desc=f"run {policy.name}", unit="ep", dynamic_ncols=True,
               initial=sum(1 for s in {sp.id for sp in specs} if s in done))
    try:
        with RowWriter(run.results) as writer:
            for spec in specs:
                if spec.id in done:
                    continue
                row = run_episode(spec, policy, cfg, pool)
                writer.write(run.stamp(row))
                io_ms = writer.write_ms
                done.add(spec.id)
                bar.update(1)                  # counts finished episodes
                if row.get("status") == "policy_error" and pool is not None and "did not answer" in str(row.get("error")):
                    pool.shutdown(wait=False)          # a hung call keeps its thread; start afresh
                    pool = futures.ThreadPoolExecutor(max_workers=1)
                bar.set_postfix_str(f"{row.get('outcome') or row.get('status')}")
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(wait=False)
    return finish_closed(run, [s.id for s in specs], io_ms)


def closed_run_info(pol: dict, specs: list, suite) -> dict:
    """run.json fields the report reads, and the run's selection (its episode ids)."""
    from sim_eval.suites import suite_path
    return {"checkpoint": pol["checkpoint"], "suite": None if suite is None else str(suite_path(str(suite)).resolve()),
            "episodes": len(specs), "episode_ids": [s.id for s in specs], "command": "run"}


def finish_closed(run, ids: list, io_ms: float | None = None) -> dict:
    """summary.json of exactly the run's episodes `ids`."""
    summary = summarize_episodes(run.rows_for(ids), io_ms)
    if run.rejected:
        summary["rejected_rows"] = run.rejected
    write_json(run.out / "summary.json", summary)
    return summary


def _f(v, d=1):
    return "-" if v is None else f"{v:.{d}f}"


def format_summary(s: dict) -> str:
    lines = [f"policy {s.get('policy')}{' [reads GT]' if s.get('reads_ground_truth') else ''}: {s['n']} episodes",
             f"{'':16s} {'n':>4s} {'reach%':>7s} {'decline%':>9s} {'collide%':>9s} {'falsestop%':>10s} {'dist_m':>7s}"]
    rows = [("all", s)] + [(f"family {k}", v) for k, v in s["by_family"].items()] + \
           [(k, v) for k, v in s["by_type"].items() if v["n"]]
    for name, g in rows:
        lines.append(f"{name:16s} {g['n']:>4d} {_f(g['goal_reach_rate']):>7s} {_f(g['decline_rate']):>9s} "
                     f"{_f(g['collision_rate']):>9s} {_f(g['false_stop_rate']):>10s} {_f(g['mean_final_distance_m'], 2):>7s}")
    lines.append("outcomes: " + ", ".join(f"{k} {v}" for k, v in s["outcomes"].items() if v))
    lines.append(f"frame msIoU {_f(s['frame_msIoU'])}, frame accuracy {_f(s['frame_accuracy'])} over "
                 f"{s['frame_count']} frames; {_f(s['episodes_per_min'])} episodes/min; time split % {s['time_split']}")
    lines.append(format_errors(s))
    gr = s.get("goal_reach_by_distance", {})
    lines.append("goal reach by distance: " + ", ".join(f"{k} m {_f(v['goal_reach_rate'])}% (n={v['n']})"
                                                        for k, v in gr.items() if v["n"]))
    return "\n".join(lines)
