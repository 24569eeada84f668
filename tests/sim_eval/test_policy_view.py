"""Opt-in rendering at the policy's resolution (LoopConfig.render_at_policy_resolution)."""
import numpy as np

from policies.base import Policy, Prediction, Requirements
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.run import load_episodes
from sim_eval.runid import closed_identity


class _Small(Policy):
    name = "small"
    requirements = Requirements(rgb=True, depth=True, road=True, resolution=(160, 90))

    def __init__(self):
        self.shapes = set()

    def _predict(self, obs):
        self.shapes.add((obs.rgb.shape, obs.depth.shape, obs.road.shape, obs.size))
        return Prediction(0.0, [], np.array([1.0, 0.0, 0.0]))


def test_policy_gets_its_resolution_rendered_directly():
    spec = load_episodes("sim_eval/suites/smoke.yaml", episodes=1)[0]
    p = _Small()
    cfg = LoopConfig(camera_width=320, camera_height=180, render_at_policy_resolution=True)
    row = run_episode(spec, p, cfg)
    assert row["status"] == "ok" and row["frames"]
    assert p.shapes == {((90, 160, 3), (90, 160), (90, 160), (160, 90))}
    assert {f["union"] for f in row["frames"]} != {0} or row["type"] == "no-target"   # scored at 320x180


def test_the_option_is_part_of_the_run_identity():
    pol = {"policy": "x", "policy_config": None, "checkpoint_sha256": None}
    a = closed_identity(pol, LoopConfig())
    b = closed_identity(pol, LoopConfig(render_at_policy_resolution=True))
    assert a != b and a == closed_identity(pol, LoopConfig())
