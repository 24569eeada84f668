import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs.registration import register_envs

SMALL = {"width": 320, "height": 180}


ENV_IDS = register_envs()


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_check_env_on_every_registered_id(env_id):
    env = gym.make(env_id, camera=SMALL)
    check_env(env.unwrapped)


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_reset_is_deterministic_per_seed(env_id):
    env = gym.make(env_id, camera=SMALL)
    o1, i1 = env.reset(seed=11)
    a = env.action_space.sample()
    s1 = env.step(np.array([0.3, 0.05]))
    o2, i2 = env.reset(seed=11)
    s2 = env.step(np.array([0.3, 0.05]))
    assert o1["instruction"] == o2["instruction"]
    assert np.array_equal(o1["image"], o2["image"]) and np.array_equal(i1["gt_mask"], i2["gt_mask"])
    assert np.array_equal(s1[0]["image"], s2[0]["image"])
    assert s1[4]["ego"] == s2[4]["ego"]
    o3, _ = env.reset(seed=12)
    assert not np.array_equal(o1["image"], o3["image"]) or o1["instruction"] != o3["instruction"]
    assert a.shape == (2,)


def test_scenario_option_and_ground_truth_in_info():
    env = gym.make("sim_eval/Curbside-v0", camera=SMALL)
    scenario = {"id": "x", "family": "curbside", "instruction": "Park behind the red car on the right.",
                "landmarks": [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 20}],
                "targets": [{"relation": "behind", "landmark": "a"}], "max_steps": 3}
    obs, info = env.reset(seed=0, options={"scenario": scenario})
    assert obs["instruction"] == scenario["instruction"]
    assert info["frame_type"] == "single-target"
    assert info["regions"][0]["present"] and info["gt_mask"].any()
    assert info["landmarks"][0]["category"] == "car" and info["depth"].shape == (180, 320)
    assert np.array_equal(env.render(), obs["image"])
    done = False
    steps = 0
    while not done:
        obs, r, term, trunc, info = env.step(np.zeros(2))
        steps += 1
        done = term or trunc
    assert steps == 3


def test_bad_reset_options_are_rejected():
    env = gym.make("sim_eval/Curbside-v0", camera=SMALL)
    with pytest.raises(ValueError, match="allowed: scenario"):
        env.reset(seed=0, options={"scenery": {}})
    with pytest.raises(ValueError, match="family"):
        env.reset(seed=0, options={"scenario": {"id": "p", "family": "parking", "instruction": "x"}})


def test_env_is_picklable_and_keeps_its_state():
    env = gym.make("sim_eval/Parking-v0", camera=SMALL).unwrapped
    env.reset(seed=5)
    env.step(np.array([0.5, 0.0]))
    clone = pickle.loads(pickle.dumps(env))
    a = env.step(np.array([0.2, 0.1]))
    b = clone.step(np.array([0.2, 0.1]))
    assert np.array_equal(a[0]["image"], b[0]["image"]) and a[4]["ego"] == b[4]["ego"]


def test_crash_into_a_parked_car_terminates():
    env = gym.make("sim_eval/Curbside-v0", camera=SMALL)
    scenario = {"id": "x", "family": "curbside", "instruction": "Stop.", "ego": {"speed_mps": 10.0},
                "landmarks": [{"id": "a", "category": "truck", "color": "red", "side": "right", "s_m": 25}],
                "targets": [], "max_steps": 60}
    env.reset(seed=0, options={"scenario": scenario})
    term = False
    y, h = 1.75, 0.0
    for _ in range(60):
        # steer into the parking lane, straight at the parked truck
        steer = float(np.clip(0.15 * (4.9 - y) - 1.0 * h, -1, 1))
        _, _, term, trunc, info = env.step(np.array([0.0, steer]))
        y, h = info["ego"]["y"], info["ego"]["heading"]
        if term or trunc:
            break
    assert term and info["crashed"]


def test_observe_false_moves_the_same_world_and_renders_nothing_unasked(monkeypatch):
    from envs.render import Renderer
    scenario = {"id": "x", "family": "curbside", "instruction": "Park behind the red car on the right.",
                "traffic": {"count": 2, "speed_mps": 8.0},
                "landmarks": [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 20}],
                "targets": [{"relation": "behind", "landmark": "a"}], "max_steps": 20}
    full = gym.make("sim_eval/Curbside-v0", camera=SMALL)
    lean = gym.make("sim_eval/Curbside-v0", camera=SMALL, observe=False, reuse_frame_buffers=True)
    check_env(gym.make("sim_eval/Curbside-v0", camera=SMALL, observe=False).unwrapped)
    full.reset(seed=0, options={"scenario": scenario})
    renders = []
    real = Renderer.render
    monkeypatch.setattr(Renderer, "render", lambda self, *a, **k: renders.append(1) or real(self, *a, **k))
    obs, info = lean.reset(seed=0, options={"scenario": scenario})
    assert obs == {"instruction": scenario["instruction"]} and "gt_mask" not in info
    for k in range(10):
        action = np.array([0.4, 0.05 * (k % 3 - 1)])
        a, b = full.step(action), lean.step(action)
        assert a[4]["ego"] == b[4]["ego"] and a[2:4] == b[2:4]
        assert set(b[0]) == {"instruction"}
    assert len(renders) == 10                   # the full env's ten steps; the lean env rendered none
    frame = lean.unwrapped.render_frame()
    assert len(renders) == 11 and frame.rgb.shape == (180, 320, 3)
