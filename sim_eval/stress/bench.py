"""Cost of the sensor corruptions (`sim-eval bench render` reports it next to the clean render)."""
from __future__ import annotations

import time

import numpy as np

from envs.appearance import Appearance, apply_appearance
from sim_eval.stress.apply import Motion, Stressor
from sim_eval.stress.conditions import SENSOR, Condition, Stress

APPEARANCES = {"dusk": Appearance("dusk"), "night": Appearance("night"), "fog": Appearance(fog=0.6),
               "rain": Appearance(rain=0.6), "sun_glare": Appearance(sun_glare=0.6)}


def bench_corruptions(frames: list[np.ndarray], severity: int = 3, repeats: int = 1) -> dict:
    """Median ms per frame of each sensor corruption at `severity`, on these
    frames (one Stressor per condition, steps 0..n-1, as an episode runs)."""
    out = {}
    for name in SENSOR:
        st = Stressor(Stress((Condition(name, severity),)), "bench")
        st.frame(frames[0], 0, Motion())                 # caches (noise bank, LUTs, dirt layer) filled
        times = []
        for _ in range(repeats):
            for k, f in enumerate(frames):
                t = time.perf_counter()
                st.frame(f, k + 1, Motion(9.0, 0.1))
                times.append((time.perf_counter() - t) * 1000)
        out[name] = round(float(np.median(times)), 3)
    return out


def corrupted_summary(clean_fps: float, ms: dict) -> dict:
    """bench render's corrupted figures: fps of render + corruption (mean and worst), and the slowest."""
    clean_ms = 1000.0 / clean_fps
    mean_ms = float(np.mean(list(ms.values())))
    worst = max(ms, key=ms.get)
    return {"corruption_ms_1600x900": ms, "corruption_ms_mean_1600x900": round(mean_ms, 3),
            "corruption_slowest": worst,
            "corrupted_render_fps_1600x900": round(1000.0 / (clean_ms + mean_ms), 1),
            "corrupted_render_fps_1600x900_slowest": round(1000.0 / (clean_ms + ms[worst]), 1),
            "corruptions_within_2ms": sorted(k for k, v in ms.items() if v <= 2.0)}


def bench_appearance(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> dict:
    """Median ms per frame of each appearance mode on (rgb, depth, road) frames."""
    out = {}
    for name, app in APPEARANCES.items():
        apply_appearance(*frames[0], app)
        times = []
        for k, (rgb, depth, road) in enumerate(frames):
            t = time.perf_counter()
            apply_appearance(rgb, depth, road, app, seed=k, phase_m=float(k))
            times.append((time.perf_counter() - t) * 1000)
        out[name] = round(float(np.median(times)), 3)
    return out
