"""Benchmarks (`sim-eval bench ...`): speed figures measured, not asserted."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from envs import kernel_threads
from envs.config import from_dict
from envs.families import make_world
from envs.gym_env import movers_of
from envs.render import Renderer
from envs.spec import CameraSpec, ScenarioSpec
from sim_eval.stress.bench import (appearance_summary, bench_appearance, bench_clean_render, bench_corruptions,
                                   corrupted_summary)
from sim_eval.phase_timing import phase_split

STANDARD_CURBSIDE = {
    "id": "bench-curbside", "family": "curbside", "seed": 1,
    "traffic": {"count": 3, "speed_mps": 9.0},
    "landmarks": [
        {"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 35},
        {"id": "b", "category": "pedestrian", "color": "blue", "side": "left", "s_m": 28},
        {"id": "c", "category": "truck", "color": "white", "side": "right", "s_m": 60},
        {"id": "d", "category": "bus", "color": "yellow", "side": "left", "s_m": 50},
        {"id": "e", "category": "van", "color": "green", "side": "right", "s_m": 15},
        {"id": "f", "category": "cyclist", "color": "black", "side": "right", "s_m": 80},
        {"id": "g", "category": "cone", "side": "left", "s_m": 20},
        {"id": "h", "category": "car", "color": "silver", "side": "left", "s_m": 75},
    ],
    "instruction": "Park behind the red car on the right.",
    "targets": [{"relation": "behind", "landmark": "a"}, {"relation": "right_of", "landmark": "b"}],
}


def _single_thread() -> None:
    import cv2
    cv2.setNumThreads(1)


def bench_render(frames: int = 200) -> dict:
    """Frames/s of our renderer (every GT buffer; `render_threads` threads, and
    at 1600x900 also one) at 640x360 and 1600x900 and of highway-env's own
    top-down rgb_array render, on one scene in one run; and CPU ms per
    1600x900 frame of each sensor corruption (severities 1, 3, 5) and
    appearance mode, beside the clean render's CPU ms (before and after), all
    on one thread."""
    _single_thread()
    out: dict = {"frames": frames, "render_threads": kernel_threads.threads()}
    spec = from_dict(ScenarioSpec, STANDARD_CURBSIDE)
    world = make_world(spec, render_mode="rgb_array")
    scene = world.scene
    states = []
    step_ms = []
    for _ in range(frames):
        t = time.perf_counter()
        world.step(np.array([0.05, 0.0]))
        step_ms.append((time.perf_counter() - t) * 1000)
        v = world.vehicle
        states.append(((float(v.position[0]), float(v.position[1]), float(v.heading)), movers_of(world)))
    out["env_step_ms"] = float(np.median(step_ms))
    for (w, h) in ((640, 360), (1600, 900)):
        cam = from_dict(CameraSpec, {"width": w, "height": h})
        for reuse in (True, False):
            r = Renderer(cam, reuse_buffers=reuse)
            r.render(scene, *states[0])  # compile / warm up
            t = time.perf_counter()
            for ego, movers in states:
                frame = r.render(scene, ego, movers)
                frame.gt_mask  # the union mask too
            fps = frames / (time.perf_counter() - t)
            key = f"render_fps_{w}x{h}" + ("" if reuse else "_fresh_buffers")
            out[key] = round(fps, 1)
        if w == 1600:   # one thread: the frame on one core, and the stress costs beside it (CPU ms, one run)
            with kernel_threads.limited(1):
                _stress_costs(out, scene, states, cam, frames)
    n_td = min(frames, 100)
    for (w, h) in ((640, 360), (1600, 900)):
        world.close()
        world.config.update({"screen_width": w, "screen_height": h})
        world.render()
        t = time.perf_counter()
        for _ in range(n_td):
            world.render()
        out[f"topdown_fps_{w}x{h}"] = round(n_td / (time.perf_counter() - t), 1)
    world.close()
    out["topdown_fps"] = out["topdown_fps_1600x900"]
    out["faster_than_topdown"] = (out["render_fps_1600x900"] > out["topdown_fps_1600x900"]
                                  and out["render_fps_640x360"] > out["topdown_fps_640x360"])
    return out


def _stress_costs(out: dict, scene, states, cam, frames: int) -> None:
    """The 1600x900 frame's wall fps on one thread, then each corruption's and
    appearance's CPU ms beside the clean render's (all on this thread)."""
    r = Renderer(cam, reuse_buffers=True)
    t = time.perf_counter()
    for ego, movers in states:
        r.render(scene, ego, movers).gt_mask
    out["render_fps_1600x900_1_thread"] = round(len(states) / (time.perf_counter() - t), 1)
    clean_ms = bench_clean_render(r, scene, states[:min(frames, 40)])
    fs = [(f.rgb.copy(), f.depth.copy(), f.road.copy()) for f in [Renderer(cam).render(scene, ego, movers)
                                                                  for ego, movers in states[:min(frames, 20)]]]
    by_sev = bench_corruptions([f[0] for f in fs], severities=(1, 3, 5))
    out["stress_cost_clock"] = "thread CPU time, the renderer and OpenCV on one thread"
    out["render_cpu_ms_1600x900"] = clean_ms
    out.update(corrupted_summary(clean_ms, {k: v[1] for k, v in by_sev.items()}))
    out["corruption_ms_by_severity_1600x900"] = {k: dict(zip(("1", "3", "5"), v)) for k, v in by_sev.items()}
    out.update(appearance_summary(clean_ms, bench_appearance(fs[:10])))
    out["render_cpu_ms_1600x900_after"] = bench_clean_render(r, scene, states[:min(frames, 40)])


def bench_loop(policies=("oracle", "gennav"), suite: str = "smoke", episodes: int | None = None,
               checkpoint: str | None = None, warmup: bool = True, native_view: bool = True) -> dict:
    """Closed-loop throughput of each policy on a suite, in one run, and where
    the time goes: per-phase milliseconds and shares of the episode wall time
    (sim, render, policy, control, scoring, io). A warm-up episode per policy
    (JIT and first calls) is not counted. `native_view`: the policy's frame
    rendered at its resolution (`--policy-view native`)."""
    import tempfile

    from policies.registry import make_policy
    from sim_eval.closed_loop import LoopConfig, run_episode
    from sim_eval.run import load_episodes, run_suite
    from sim_eval.runlog import read_rows
    from sim_eval.suites import suite_path
    if isinstance(policies, str):
        policies = (policies,)
    specs = load_episodes(suite_path(suite), episodes)
    cfg = LoopConfig(render_at_policy_resolution=native_view)
    out: dict = {"suite": suite, "episodes": len(specs), "policy_view": "native" if native_view else "resized",
                 "policies": {}}
    for name in policies:
        policy = make_policy(name, checkpoint=checkpoint if name not in ("oracle",) else None)
        if warmup and specs:
            run_episode(specs[0], policy, cfg)
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            s = run_suite(specs, policy, d, cfg=cfg, quiet=True)
            wall = time.perf_counter() - t
            rows, _ = read_rows(Path(d) / "results.jsonl")
        out["policies"][name] = {
            "episodes_per_min": round(60.0 * len(specs) / wall, 2),
            "episodes_per_min_in_episodes": None if s["episodes_per_min"] is None else round(s["episodes_per_min"], 2),
            **phase_split(rows, s.get("io_ms") or 0.0),
            "policy_ms_per_frame": s["policy_ms_per_frame"], "frames": s["frame_count"],
            "goal_reach_rate": s["goal_reach_rate"], "decline_rate": s["decline_rate"],
            "collision_rate": s["collision_rate"], "wall_s": round(wall, 2)}
    return out


def bench_loop_scaling(policy_name: str = "gennav", suite: str = "smoke", episodes: int | None = None,
                       checkpoint: str | None = None, workers=(1, 2), backend: str = "both",
                       address: str | None = None, native_view: bool = True) -> dict:
    """Closed-loop episodes/min per worker count, on local processes and/or Ray.

    Start-up is reported apart and not counted in episodes_per_min: for local,
    the worker processes importing and building the policy (`worker_startup_s`);
    for Ray, starting or joining Ray (`startup_s`) and its actors building the
    policy (`worker_startup_s`). `speedup` is the last count over the first;
    `same_outcomes` whether every count gave the same outcome counts.
    `episode_s_mean` (wall time of one episode inside its worker) growing with
    the count means the workers compete for CPU (other load, or more workers
    than free cores); `worker_busy_fraction` is the scheduling efficiency."""
    import os
    import tempfile

    from sim_eval.backends import BackendError, EpisodeJob, PolicySpec, run_parallel
    from sim_eval.backends.local import ProcessBackend
    from sim_eval.closed_loop import LoopConfig
    from sim_eval.run import load_episodes
    from sim_eval.suites import suite_path
    if backend not in ("local", "ray", "both"):
        raise BackendError(f"--backend {backend!r}: allowed: local, ray, both")
    counts = [int(n) for n in workers]
    specs = load_episodes(suite_path(suite), episodes)
    pspec = PolicySpec(policy_name, checkpoint)
    pspec.check()
    cfg = LoopConfig(render_at_policy_resolution=native_view)
    out: dict = {"policy": policy_name, "suite": suite, "episodes": len(specs), "workers": counts,
                 "policy_view": "native" if native_view else "resized",
                 "cpus": os.cpu_count(), "load_avg_1min_before": round(os.getloadavg()[0], 2)}
    for name in (["local", "ray"] if backend == "both" else [backend]):
        res: dict = {}
        owns = False
        if name == "ray":
            from sim_eval.backends.ray_backend import NOT_INSTALLED, RayBackend, import_ray, init_ray
            try:
                import_ray()
            except BackendError:
                if backend == "both":
                    out["ray"] = {"error": NOT_INSTALLED}
                    continue
                raise
            owns, init_s = init_ray(address)
            res["startup_s"] = round(init_s, 2)
        outcomes = []
        try:
            for n in counts:
                be = ProcessBackend(n) if name == "local" else RayBackend(n, address)
                try:
                    started = be.start(EpisodeJob(pspec, cfg))
                    with tempfile.TemporaryDirectory() as d:
                        t = time.perf_counter()
                        s = run_parallel(specs, pspec, d, backend=be, cfg=cfg, quiet=True)
                        wall = time.perf_counter() - t
                finally:
                    be.close()
                res[str(n)] = round(60.0 * len(specs) / wall, 2)
                res.setdefault("wall_s", {})[str(n)] = round(wall, 2)
                res.setdefault("worker_startup_s", {})[str(n)] = round(started, 2)
                busy = 60.0 * len(specs) / s["episodes_per_min"] if s.get("episodes_per_min") else 0.0
                # time the workers spent inside episodes over the time they had: < 1 from the dispatch gaps and
                # the tail (the last episodes run while other workers idle), not from other load on the machine
                res.setdefault("worker_busy_fraction", {})[str(n)] = round(busy / (n * wall), 3)
                res.setdefault("episode_s_mean", {})[str(n)] = round(busy / max(1, len(specs)), 3)
                outcomes.append(s["outcomes"])
        finally:
            if owns:
                import_ray().shutdown()
        if len(counts) > 1:
            res["speedup"] = round(res[str(counts[-1])] / res[str(counts[0])], 2)
        res["same_outcomes"] = all(o == outcomes[0] for o in outcomes)
        out[name] = res
    out["load_avg_1min_after"] = round(os.getloadavg()[0], 2)
    return out
