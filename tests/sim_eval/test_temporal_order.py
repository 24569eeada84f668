"""The temporal metrics put policies of known quality in the expected order
on small real runs: the oracle, then a lightly and a heavily degraded oracle,
and the shipped GENNAV ahead of the paper-faithful one."""
from __future__ import annotations

import pytest

import sim_eval
from sim_eval.closed_loop import LoopConfig

LOOP = LoopConfig(camera_width=640, camera_height=360)


def temporal(tmp_path, name, episodes, **options):
    out = tmp_path / f"{name}-{len(options)}"
    return sim_eval.run_suite("core", name, out=out, episodes=episodes, options=options or None, loop=LOOP)["temporal"]


def test_noisier_oracles_are_less_stable_and_flip_more(tmp_path):
    clean = temporal(tmp_path, "oracle", 4)
    light = temporal(tmp_path, "noisy-oracle", 4, jitter_px=4.0, flip_p=0.1)
    heavy = temporal(tmp_path, "noisy-oracle", 4, jitter_px=16.0, flip_p=0.3, drop_p=0.2)
    assert clean["stability"] > light["stability"] > heavy["stability"]
    assert clean["drift_m_per_m"] < light["drift_m_per_m"] < heavy["drift_m_per_m"]
    assert clean["exist_flips"] <= light["exist_flips"] < heavy["exist_flips"]


@pytest.mark.expensive      # two GENNAV models in the loop: about 1-2 minutes
@pytest.mark.parametrize("episodes", [4])
def test_gennav_is_steadier_than_gennav_paper(tmp_path, episodes):
    ours = temporal(tmp_path, "gennav", episodes)
    paper = temporal(tmp_path, "gennav-paper", episodes)
    assert ours["stability"] > paper["stability"]
    assert ours["longest_wrong_run"] <= paper["longest_wrong_run"]
