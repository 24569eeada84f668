"""A suite file's episodes: its scripted scenarios, then its `generate:` blocks
expanded (deterministic in their seeds)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from envs.scenario_file import load_scenario_file
from envs.spec import GenerateSpec, ScenarioSpec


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
