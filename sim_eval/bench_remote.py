"""`sim-eval bench remote`: what the remote protocol costs, measured beside
the same policy in-process in one run (a machine's speed drifts between
runs, so the ratio and the difference are the figures).

- Per call: a probe policy (`ProbePolicy`, nearly free, so the transport is
  what is measured) in-process and through `sim-eval serve` in a separate
  process on 127.0.0.1, at 640x360 RGB + depth and at 1600x900 RGB; median
  ms per call and the overhead (remote - in-process).
- Closed loop: a suite with `loop_policy` in-process and served (torch's
  default threads in both, so the same model is compared), episodes/min
  of each and their ratio. Each episode runs in-process, remote, remote,
  in-process (the next one the other way round), so a load that drifts during
  the benchmark hits both alike; the median of the episodes' ratios is given
  beside the pooled one.

Calls are interleaved too. `shm=False` measures the plain protocol-1 frames
(the client does not use the shared-memory extension).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from envs.spec import CameraSpec
from policies.base import Observation, Policy, Prediction, Requirements
from policies.baselines import lane_region
from policies.registry import PolicyError, make_policy
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.metrics.summary_intervals import bootstrap_ratio
from sim_eval.run import load_episodes
from sim_eval.suites import suite_path

CONFIGS = (("640x360_rgb_depth", 640, 360, True), ("1600x900_rgb", 1600, 900, False))


class ProbePolicy(Policy):
    """Reads its inputs (so they must arrive) and answers a fixed lane region."""

    name = "probe"

    def __init__(self, depth: bool = False, width: int | None = None, height: int | None = None):
        self.requirements = Requirements(rgb=True, depth=bool(depth),
                                         resolution=(int(width), int(height)) if width and height else None)

    def _predict(self, obs: Observation) -> Prediction:
        touched = int(obs.rgb[::97, ::97].sum()) + (0 if obs.depth is None else int(obs.depth[::97, ::97].size))
        return Prediction(1.0, [lane_region(obs.camera)], np.array([0.0, 1.0, 0.0]), meta={"touched": touched})


class ServerProcess:
    """`sim-eval serve` in a child process on a free port (context manager)."""

    def __init__(self, policy: str, options: dict | None = None, checkpoint: str | None = None,
                 max_batch: int = 8, startup_s: float = 120.0, threads: int | None = None,
                 env: dict | None = None):
        cmd = [sys.executable, "-m", "sim_eval.cli", "serve", "--policy", policy, "--port", "0",
               "--max-batch", str(max_batch)]
        if checkpoint:
            cmd += ["--checkpoint", checkpoint]
        if threads:
            cmd += ["--threads", str(threads)]
        for k, v in (options or {}).items():
            cmd += ["--policy-opt", f"{k}={v}"]
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1])]
                                            + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        deadline = time.monotonic() + startup_s
        self.url = None
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            if line.startswith("serving "):
                self.url = line.split(" on ", 1)[1].split()[0]
                break
        if self.url is None:
            err = self.proc.stderr.read() if self.proc.poll() is not None else ""
            self.close()
            raise PolicyError(f"bench remote: the server did not start ({err.strip().splitlines()[-1] if err else 'no output'})")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _median_ms(policies: list[Policy], obs: Observation, calls: int) -> list[float]:
    """Median ms per call of each policy, their calls interleaved (so a change of load hits all alike)."""
    for p in policies:
        p.predict(obs)                                    # warm-up (connection, segment, caches)
    ts: list[list[float]] = [[] for _ in policies]
    for _ in range(calls):
        for p, t_p in zip(policies, ts):
            t = time.perf_counter()
            p.predict(obs)
            t_p.append((time.perf_counter() - t) * 1000)
    return [float(np.median(t_p)) for t_p in ts]


def _interleaved_walls(specs, policies: dict[str, Policy], cfg) -> tuple[dict, list[tuple[float, float]], bool]:
    """Each episode twice per policy, in the order in-process, remote, remote,
    in-process (the next episode remote first): a load that drifts within the
    benchmark hits both alike at the scale of one episode, not of a whole suite.
    Returns the wall seconds per policy, each episode's (in-process, remote)
    wall seconds, and whether every run of an episode ended the same way."""
    wall = dict.fromkeys(policies, 0.0)
    pairs, same = [], True
    first, second = "inprocess", "remote"
    for i, spec in enumerate(specs):
        order = (first, second, second, first) if i % 2 == 0 else (second, first, first, second)
        ep_wall, outcomes = dict.fromkeys(policies, 0.0), set()
        for kind in order:
            t = time.perf_counter()
            row = run_episode(spec, policies[kind], cfg)
            ep_wall[kind] += time.perf_counter() - t
            outcomes.add(row.get("outcome"))
        for kind, w in ep_wall.items():
            wall[kind] += w
        pairs.append((ep_wall["inprocess"], ep_wall["remote"]))
        same = same and len(outcomes) == 1
    return wall, pairs, same


def bench_remote(calls: int = 60, suite: str = "smoke", episodes: int | None = None, loop_policy: str = "gennav",
                 checkpoint: str | None = None, shm: bool = True) -> dict:
    rng = np.random.default_rng(0)
    out: dict = {"calls": calls, "shm": shm}
    for label, w, h, depth in CONFIGS:
        cam = CameraSpec(width=w, height=h)
        obs = Observation("Park behind the red car on the right.", rng.integers(0, 255, (h, w, 3), np.uint8), cam,
                          np.full((h, w), 20.0, np.float32) if depth else None, None, None, "bench-0")
        local = ProbePolicy(depth=depth)
        with ServerProcess("sim_eval.bench_remote:ProbePolicy", {"depth": str(depth).lower()}) as srv:
            remote = make_policy("remote", url=srv.url, shm=shm)
            inproc, rem = _median_ms([local, remote], obs, calls)
            remote.close()
        out[f"ms_per_call_inprocess_{label}"] = round(inproc, 3)
        out[f"ms_per_call_remote_{label}"] = round(rem, 3)
        out[f"overhead_ms_{label}"] = round(rem - inproc, 3)
    specs = load_episodes(suite_path(suite), episodes)
    cfg = LoopConfig()
    with ServerProcess(loop_policy, checkpoint=checkpoint) as srv:
        policies = {"inprocess": make_policy(loop_policy, checkpoint=checkpoint),
                    "remote": make_policy("remote", url=srv.url, shm=shm)}
        for policy in policies.values():
            run_episode(specs[0], policy, cfg)                        # warm-up: JIT, caches, connection
        wall, pairs, same = _interleaved_walls(specs, policies, cfg)
        policies["remote"].close()
    n = 2 * len(specs)
    out.update({"loop_policy": loop_policy, "suite": suite, "episodes": len(specs), "rounds": "ABBA per episode",
                "episodes_per_min_inprocess": round(60 * n / wall["inprocess"], 2),
                "episodes_per_min_remote": round(60 * n / wall["remote"], 2),
                "remote_over_inprocess": round(wall["inprocess"] / wall["remote"], 3),
                # resampling episodes: how far this run's pooled ratio could move with other episodes
                "remote_over_inprocess_ci": [round(v / 100, 3) for v in bootstrap_ratio(*zip(*pairs))],
                "remote_over_inprocess_episode_median": round(float(np.median([a / b for a, b in pairs])), 3),
                "same_outcomes": same})
    return out
