"""The `shuffled_image` control in closed loop: the frame of another episode
(a scene drawn from the episode's id, the same family and camera), rendered
once per episode at its ego start."""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from envs.families import get_family
from envs.render import Renderer
from envs.spec import ScenarioSpec
from sim_eval.stress.corruptions import seed_of
from envs.generate import draw_spec, target_episode


def decoy_spec(spec: ScenarioSpec) -> ScenarioSpec:
    """Another episode of the same family, deterministic in `spec.id`."""
    seed = seed_of(spec.id, "shuffled_image")
    rng = np.random.default_rng(seed)
    other = draw_spec(lambda: target_episode(spec.family, rng, False, f"{spec.id}-decoy", int(seed % 100_000)))
    return replace(other, camera=spec.camera)


def decoy_frame_fn(spec: ScenarioSpec) -> Callable[[], np.ndarray]:
    """A callable giving the other episode's frame (rendered on first use, then cached)."""
    cache: list = []

    def frame() -> np.ndarray:
        if not cache:
            other = decoy_spec(spec)
            scene = get_family(other.family).build_scene(other)
            cache.append(Renderer(other.camera).render(scene, tuple(scene.ego_start), []).rgb.copy())
        return cache[0]
    return frame
