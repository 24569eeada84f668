"""Cost of the sensor corruptions and appearance modes (`sim-eval bench
render` reports them next to the clean render, measured in the same run).

Costs are the thread's CPU time (`time.thread_time`), with OpenCV on one
thread: on a shared machine wall time also counts the other processes'
turns, CPU time is what one core spends on the frame."""
from __future__ import annotations

import time

import numpy as np

from envs.appearance import Appearance, apply_appearance
from sim_eval.stress.apply import Motion, Stressor
from sim_eval.stress.conditions import SENSOR, Condition, Stress

APPEARANCES = {"dusk": Appearance("dusk"), "night": Appearance("night"), "fog": Appearance(fog=0.6),
               "rain": Appearance(rain=0.6), "sun_glare": Appearance(sun_glare=0.6)}
CORRUPTION_GOAL_MS = 2.0          # per 1600x900 frame on one core
APPEARANCE_GOAL_RATIO = 1.5       # rendered with the appearance / clean render


def cpu_ms(fn, *args) -> float:
    """CPU ms of this thread spent in fn(*args)."""
    t = time.thread_time()
    fn(*args)
    return (time.thread_time() - t) * 1000


def bench_clean_render(renderer, scene, states) -> float:
    """Median CPU ms of a clean render (every GT buffer) over (ego, movers) states."""
    return round(float(np.median([cpu_ms(renderer.render, scene, ego, movers) for ego, movers in states])), 3)


def bench_corruptions(frames: list[np.ndarray], severities=(3,), repeats: int = 1) -> dict:
    """Median CPU ms per frame of each sensor corruption at each severity, on
    these frames (one Stressor per condition, steps 0..n-1, as an episode
    runs): {name: ms} for one severity, {name: [ms per severity]} for several."""
    out = {}
    for name in SENSOR:
        per = []
        for severity in severities:
            st = Stressor(Stress((Condition(name, severity),)), "bench")
            st.frame(frames[0], 0, Motion())                 # caches (noise bank, tables, dirt layer) filled
            times = [cpu_ms(st.frame, f, k + 1, Motion(9.0, 0.1)) for _ in range(repeats)
                     for k, f in enumerate(frames)]
            per.append(round(float(np.median(times)), 3))
        out[name] = per[0] if len(per) == 1 else per
    return out


def corrupted_summary(clean_ms: float, ms: dict) -> dict:
    """bench render's corrupted figures from the clean render's CPU ms and each
    corruption's (severity 3): fps of render + corruption (mean and worst), the slowest."""
    mean_ms = float(np.mean(list(ms.values())))
    worst = max(ms, key=ms.get)
    return {"corruption_ms_1600x900": ms, "corruption_ms_mean_1600x900": round(mean_ms, 3),
            "corruption_slowest": worst,
            "corrupted_render_fps_1600x900": round(1000.0 / (clean_ms + mean_ms), 1),
            "corrupted_render_fps_1600x900_slowest": round(1000.0 / (clean_ms + ms[worst]), 1),
            "corruptions_within_2ms": sorted(k for k, v in ms.items() if v <= CORRUPTION_GOAL_MS),
            "corruptions_over_2ms": sorted(k for k, v in ms.items() if v > CORRUPTION_GOAL_MS)}


def bench_appearance(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> dict:
    """Median CPU ms per frame of each appearance mode on (rgb, depth, road) frames."""
    out = {}
    for name, app in APPEARANCES.items():
        apply_appearance(*frames[0], app)
        times = [cpu_ms(lambda r, d, m, k: apply_appearance(r, d, m, app, seed=k, phase_m=float(k)), rgb, depth,
                        road, k) for k, (rgb, depth, road) in enumerate(frames)]
        out[name] = round(float(np.median(times)), 3)
    return out


def appearance_summary(clean_ms: float, ms: dict) -> dict:
    """Each appearance mode's render time as a multiple of the clean render's (goal <= 1.5)."""
    ratio = {k: round((clean_ms + v) / clean_ms, 3) for k, v in ms.items()}
    return {"appearance_ms_1600x900": ms, "appearance_render_ratio_1600x900": ratio,
            "appearance_within_1_5x": sorted(k for k, v in ratio.items() if v <= APPEARANCE_GOAL_RATIO)}
