"""`sim-eval run`: closed-loop suites, rows written per episode, resumable.

`run_suite` runs in-process; `run_episodes` runs a suite's episodes on any
backend (sim_eval.backends) through the one row loop (sim_eval.rundir), so
rows and summary are the same wherever episodes execute. The summary
(docs/closed-loop.md) is computed from the rows only."""
from __future__ import annotations

import concurrent.futures as futures
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from envs.config import from_dict
from envs.families import get_family
from envs.spec import ScenarioSpec
from envs.scenario_file import load_episodes  # noqa: F401 (sim_eval.run.load_episodes, the name callers use)
from policies.base import Policy
from policies.registry import make_policy
from sim_eval.backends.base import Job, PolicySpec, Worker
from sim_eval.backends.local import InProcessBackend
from sim_eval.closed_loop import LoopConfig, run_episode, scenario_type
from sim_eval.draws import split_label
from sim_eval.failures import format_errors
from sim_eval.metrics.intervals import fmt_ci
from sim_eval.records import EpisodeRow
from sim_eval.rundir import RunDir
from sim_eval.runid import closed_identity, policy_identity, suite_label
from sim_eval.suites import suite_path
from sim_eval.summaries import REACH_BINS, summarize_episodes  # noqa: F401 (also sim_eval.run's names)


@dataclass
class EpisodeJob(Job):
    """Closed-loop episodes: payload = ScenarioSpec, row = run_episode's.

    `pool`: time policy calls out in a helper thread (workers); without it
    the episode runner's interval timer does, in the main thread (in-process:
    torch's CPU kernels run at full speed there). `warmup`: load the
    JIT-compiled simulator/renderer code at start-up, not in episode 1."""

    policy: PolicySpec | None
    cfg: Any = None           # LoopConfig
    warmup: bool = True
    pool: bool = True
    kind = "episode"
    prefetch = 0              # episodes take seconds and vary: no queue behind a long one

    def setup(self, worker: Worker) -> None:
        self.cfg = self.cfg or LoopConfig()
        worker.pool = self._pool()
        if self.warmup:
            warm_up(self.cfg)

    def _pool(self):
        return futures.ThreadPoolExecutor(max_workers=1) if self.pool and self.cfg.policy_timeout_s else None

    def run(self, worker: Worker, spec) -> dict:
        row = run_episode(spec, worker.policy, self.cfg, worker.pool)
        if row.get("status") == "policy_error" and worker.pool is not None and "did not answer" in str(row.get("error")):
            worker.pool.shutdown(wait=False)       # a hung call keeps its thread; start afresh
            worker.pool = self._pool()
        return row

    def failure_row(self, key, spec, error: str, info: dict) -> dict:
        return EpisodeRow.failed(spec, scenario_type(spec), "sim_error", error, info.get("policy"),
                                 bool(info.get("reads_ground_truth")), getattr(self.cfg, "stress", ())).to_json()


WARMUP_SCENARIO = {
    "id": "warmup", "family": "curbside", "seed": 1, "max_steps": 6,
    "landmarks": [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 25}],
    "instruction": "Park behind the red car on the right.",
    "targets": [{"relation": "behind", "landmark": "a"}],
}


def warm_up(cfg) -> None:
    """A few steps of a tiny episode with a trivial policy (never the run's:
    an API-backed one would be called): numba loads its compiled kernels and
    the caches fill, so episode timings do not depend on which worker ran first."""
    try:
        run_episode(from_dict(ScenarioSpec, WARMUP_SCENARIO), make_policy("oracle"), cfg)
    except Exception:  # noqa: BLE001 - warming up is an optimisation only
        pass


def run_suite(specs: list[ScenarioSpec], policy: Policy, out_dir: str | Path, resume: bool = False,
              cfg: LoopConfig = LoopConfig(), quiet: bool = False, suite: str | Path | None = None) -> dict:
    """Run `specs` with `policy` into `out_dir` (rows, summary.json, run.json,
    scenarios.yaml), in this process. `suite` (a shipped suite's name or a
    file) is recorded in the run identity; the summary covers exactly `specs`."""
    with InProcessBackend(policy) as backend:
        return run_episodes(backend, EpisodeJob(None, cfg, warmup=False, pool=False), specs, out_dir, resume,
                            quiet=quiet, suite=suite)


def run_episodes(backend, job: EpisodeJob, specs: list[ScenarioSpec], out_dir, resume: bool = False,
                 quiet: bool = False, suite=None, checkpoint: str | None = None) -> dict:
    """`specs` run as `job` on `backend` into `out_dir`; the summary of exactly `specs`.
    Several workers take the longest episodes first (the classic LPT rule: the run does not end
    on one long episode while the others idle); rows are summarised in suite order."""
    backend.start(job)
    info = backend.info
    pol = policy_identity(info.get("describe"), info.get("policy"), checkpoint)
    view_matters = info.get("declares_resolution", True)
    run = RunDir.open(out_dir, closed_identity(pol, job.cfg, suite_label(suite), view_matters), resume,
                      closed_run_info(pol, specs, suite))
    run.write_scenarios(specs, job.cfg)
    todo = specs if backend.workers == 1 else sorted(specs, key=expected_episode_length, reverse=True)
    where = "" if backend.name == "in-process" else f" [{backend.name} x{backend.workers}]"
    run.run(backend, job, ((s.id, s) for s in todo), desc=f"run {info.get('policy')}{where}", unit="ep",
            total=len(specs), quiet=quiet)
    return run.finish([s.id for s in specs])


def expected_episode_length(spec) -> float:
    """A guess (metres driven) at how long an episode runs, for scheduling only:
    a decline drives past every landmark, an arrival stops at its target."""
    x = get_family(spec.family).landmark_x
    by_id = {lm.id: lm for lm in spec.landmarks}
    targets = [x(by_id[t.landmark]) for t in spec.targets if t.landmark in by_id]
    if targets:
        return min(targets) - float(spec.ego.s_m)
    return max((x(lm) for lm in spec.landmarks), default=0.0) + 15.0 - float(spec.ego.s_m)


def closed_run_info(pol: dict, specs: list, suite) -> dict:
    """run.json fields the report reads, and the run's selection (its episode ids)."""
    name, draws = split_label(None if suite is None else str(suite))
    return {"checkpoint": pol["checkpoint"], "suite": None if suite is None else str(suite_path(name).resolve()),
            "draws": list(draws) or None, "episodes": len(specs), "episode_ids": [s.id for s in specs],
            "command": "run"}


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
