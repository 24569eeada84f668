"""`sim-eval run`: closed-loop suites, rows written per episode, resumable.

The summary (docs/closed-loop.md) is computed from the rows only."""
from __future__ import annotations

from pathlib import Path


from envs.spec import ScenarioSpec
from policies.base import Policy
from sim_eval.closed_loop import LoopConfig, run_episode
from envs.scenario_file import load_episodes  # noqa: F401 (sim_eval.run.load_episodes, the name callers use)
from sim_eval.failures import format_errors
from sim_eval.metrics.intervals import fmt_ci
from sim_eval.runid import closed_identity, describe_policy, open_run, policy_identity, suite_label
from sim_eval.runlog import RowWriter, write_json
from sim_eval.summaries import REACH_BINS, summarize_episodes  # noqa: F401 (also sim_eval.run's names)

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
    from sim_eval.draws import split_label
    from sim_eval.suites import suite_path
    name, draws = split_label(None if suite is None else str(suite))
    return {"checkpoint": pol["checkpoint"], "suite": None if suite is None else str(suite_path(name).resolve()),
            "draws": list(draws) or None, "episodes": len(specs), "episode_ids": [s.id for s in specs],
            "command": "run"}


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
    """The run's table; every rate with its 95% interval, `78.6 [70.1, 85.2]`."""
    c = lambda g, k, d=1: fmt_ci(g.get(k), g.get(f"{k}_ci"), d)  # noqa: E731
    lines = [f"policy {s.get('policy')}{' [reads GT]' if s.get('reads_ground_truth') else ''}: {s['n']} episodes",
             f"{'':16s} {'n':>4s} {'reach%':>19s} {'decline%':>19s} {'collide%':>17s} {'falsestop%':>17s} "
             f"{'dist_m':>18s}"]
    rows = [("all", s)] + [(f"family {k}", v) for k, v in s["by_family"].items()] + \
           [(k, v) for k, v in s["by_type"].items() if v["n"]]
    for name, g in rows:
        lines.append(f"{name:16s} {g['n']:>4d} {c(g, 'goal_reach_rate'):>19s} {c(g, 'decline_rate'):>19s} "
                     f"{c(g, 'collision_rate'):>17s} {c(g, 'false_stop_rate'):>17s} "
                     f"{c(g, 'mean_final_distance_m', 2):>18s}")
    if s.get("n_unsolvable"):
        lines.append(f"unsolvable target episodes: {s['n_unsolvable']} (sim_eval/solvability.py); reach over the "
                     f"solvable ones {c(s, 'goal_reach_rate_solvable')}")
    mean = s.get("mean_over_draws")
    if mean:
        lines.append(f"mean over draws {mean['draws']}: " + ", ".join(
            f"{k} {_f(mean[k])} (range {_f(mean[k + '_range'][0])}-{_f(mean[k + '_range'][1])})"
            for k in ("goal_reach_rate", "decline_rate", "collision_rate") if mean.get(k) is not None))
    lines.append("outcomes: " + ", ".join(f"{k} {v}" for k, v in s["outcomes"].items() if v))
    lines.append(f"frame msIoU {c(s, 'frame_msIoU')}, frame accuracy {c(s, 'frame_accuracy')} over "
                 f"{s['frame_count']} frames; {_f(s['episodes_per_min'])} episodes/min; time split % {s['time_split']}")
    lines.append(format_errors(s))
    t = s.get("temporal") or {}
    if t.get("n"):
        lines.append(f"temporal: stability {_f(t.get('stability'), 3)}, drift {_f(t.get('drift_m_per_m'), 3)} m/m, "
                     f"flips {_f(t.get('exist_flips'), 2)}, commit latency {_f(t.get('commit_latency_s'), 2)} s, "
                     f"retargets {_f(t.get('retargets'), 2)}")
    if s.get("paired"):
        p = s["paired"]
        lines.append("paired (both correct): " + ", ".join(f"{k} {_f(p[k]['both_correct_rate'])}% (n={p[k]['pairs']})"
                                                           for k in ("attribute", "relation"))
                     + f", all three {_f(p['all_correct_rate'])}%")
    gr = s.get("goal_reach_by_distance", {})
    lines.append("goal reach by distance: " + ", ".join(f"{k} m {c(v, 'goal_reach_rate')}% (n={v['n']})"
                                                        for k, v in gr.items() if v["n"]))
    return "\n".join(lines)
