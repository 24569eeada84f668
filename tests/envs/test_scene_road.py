"""Scene.is_road (compiled) answers as the per-patch Python test did."""
import numpy as np

from envs.families import get_family
from envs.scenario_file import load_episodes
from envs.scene import _inside_convex


def test_is_road_matches_the_python_test():
    rng = np.random.default_rng(0)
    for spec in load_episodes("sim_eval/suites/smoke.yaml", episodes=4):
        sc = get_family(spec.family).build_scene(spec)
        pts = np.column_stack([rng.uniform(-20, 120, 800), rng.uniform(-15, 15, 800)])
        for p in pts:
            assert sc.is_road(p) == any(g.road and _inside_convex(g.polygon, p) for g in sc.ground)
