import json
import time
from dataclasses import replace

import numpy as np
import pytest

from envs.camera import Camera
from envs.config import from_dict
from envs.spec import ScenarioSpec
from policies.base import Policy, Prediction, Requirements
from policies.controller import ControllerConfig
from policies.registry import make_policy
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.run import load_episodes, run_suite, summarize_episodes

CFG = LoopConfig(camera_width=640, camera_height=360, policy_timeout_s=5.0)
RED_CAR = {"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 40}


def spec(targets, landmarks=(RED_CAR,), **kw):
    base = {"id": "t", "family": "curbside", "instruction": "Park behind the red car on the right.",
            "ego": {"speed_mps": 6.0}, "landmarks": list(landmarks), "targets": targets, "max_steps": 120}
    base.update(kw)
    return from_dict(ScenarioSpec, base)


class OffsetOracle(Policy):
    """GT polygons moved on the ground by (dx, dy) metres in the ego frame."""

    name = "offset-oracle"
    requirements = Requirements(ground_truth=True)

    def __init__(self, dx=0.0, dy=0.0):
        self.dx, self.dy = dx, dy

    def _predict(self, obs):
        gt = obs.ground_truth
        if not gt.exists:
            return Prediction(0.0, [])
        cam = Camera(obs.camera)
        pose = cam.pose(0.0, 0.0, 0.0)
        polys = []
        for p in gt.polygons:
            g = cam.backproject_ground(pose, p)
            if not np.isfinite(g).all():
                continue
            uv, _ = cam.project_ground(pose, g + np.array([self.dx, self.dy]))
            if np.isfinite(uv).all():
                polys.append(uv)
        return Prediction(1.0 if polys else 0.0, polys)


class Raises(Policy):
    name = "raises"

    def _predict(self, obs):
        raise RuntimeError("boom")


class Hangs(Policy):
    name = "hangs"

    def _predict(self, obs):
        time.sleep(3.0)
        return Prediction(0.0, [])


class Garbage(Policy):
    name = "garbage"

    def _predict(self, obs):
        return "yes, behind the car"


BEHIND = [{"relation": "behind", "landmark": "a"}]


@pytest.mark.parametrize("policy, scenario, outcome", [
    (make_policy("oracle"), spec(BEHIND), "success"),
    (OffsetOracle(dy=-3.2), spec(BEHIND), "wrong_stop"),
    (make_policy("no-target"), spec(BEHIND), "missed"),
    (make_policy("no-target"), spec([], instruction="Stop behind the blue bus."), "declined"),
    (OffsetOracle(dx=9.0), spec(BEHIND), "collision"),     # on the parked car, depth clearance off
    (OffsetOracle(dy=3.4), spec(BEHIND), "offroad"),
    (make_policy("oracle"), spec(BEHIND, max_steps=6), "timeout"),
])
def test_each_outcome_is_produced_and_classified(policy, scenario, outcome):
    cfg = CFG if outcome != "collision" else replace(CFG, controller=ControllerConfig(depth_clearance=False))
    row = run_episode(scenario, policy, cfg)
    assert row["status"] == "ok", row["error"]
    assert row["outcome"] == outcome, (row["outcome"], row["final_distance_m"])
    if outcome == "success":
        assert row["final_distance_m"] < 3.0 and abs(row["final_speed_mps"]) < 0.5
        assert any(f["gt_type"] == "single-target" and f["iou"] > 0.9 for f in row["frames"])


def test_depth_clearance_keeps_the_car_off_a_parked_car_it_is_sent_into():
    """The collision scenario above with the controller's depth clearance on: no collision."""
    row = run_episode(spec(BEHIND), OffsetOracle(dx=9.0), CFG)
    assert row["status"] == "ok" and row["outcome"] != "collision" and not row["crashed"]


class WorldRegionPolicy(Policy):
    """Sees a fixed world region that is not a target (reads the ego pose from the world)."""

    name = "world-region"

    def __init__(self, region):
        self.region = np.asarray(region, dtype=float)
        self.world = None

    def _predict(self, obs):
        v = self.world.vehicle
        cam = Camera(obs.camera)
        uv, z = cam.project_ground(cam.pose(float(v.position[0]), float(v.position[1]), float(v.heading)),
                                   self.region)
        if not np.isfinite(uv).all() or (z < 2.0).any():
            return Prediction(0.0, [])
        return Prediction(1.0, [uv])


def test_stopping_on_a_no_target_episode_is_a_false_stop(monkeypatch):
    from envs import gym_env
    policy = WorldRegionPolicy([[30.0, 3.5], [36.0, 3.5], [36.0, 6.3], [30.0, 6.3]])
    real = gym_env.make_world

    def make(*args, **kw):
        policy.world = real(*args, **kw)
        return policy.world
    monkeypatch.setattr(gym_env, "make_world", make)
    row = run_episode(spec([], landmarks=(), instruction="Stop behind the blue bus."), policy, CFG)
    assert row["type"] == "no-target" and row["outcome"] == "false_stop"
    assert row["final_distance_m"] is None and abs(row["final_speed_mps"]) < 0.5


@pytest.mark.parametrize("policy, text", [(Raises(), "boom"), (Hangs(), "did not answer"),
                                          (Garbage(), "not a Prediction")])
def test_policy_faults_give_policy_error_rows(policy, text):
    import concurrent.futures as futures
    pool = futures.ThreadPoolExecutor(max_workers=1)
    row = run_episode(spec(BEHIND), policy, LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=0.5),
                      pool)
    pool.shutdown(wait=False)
    assert row["status"] == "policy_error" and text in row["error"] and row["outcome"] is None


def _strip(row):
    return {k: v for k, v in row.items() if k not in ("wall_s", "sim_ms", "render_ms", "policy_ms", "control_ms", "scoring_ms")
            and k != "frames"} | {"frames": [{k: v for k, v in f.items() if k != "ms"} for f in row["frames"]]}


def test_same_seed_gives_identical_rows():
    a = run_episode(spec(BEHIND, traffic={"count": 2}), make_policy("oracle"), CFG)
    b = run_episode(spec(BEHIND, traffic={"count": 2}), make_policy("oracle"), CFG)
    assert _strip(a) == _strip(b)


def test_resumed_run_gives_the_same_summary(tmp_path):
    specs = load_episodes("sim_eval/suites/smoke.yaml", episodes=4)
    cfg = LoopConfig(camera_width=640, camera_height=360)
    full = run_suite(specs, make_policy("oracle"), tmp_path / "full", cfg=cfg, quiet=True)
    run_suite(specs[:2], make_policy("oracle"), tmp_path / "part", cfg=cfg, quiet=True)
    with open(tmp_path / "part" / "results.jsonl", "a") as fh:
        fh.write('{"id": "smoke-00')           # killed mid-write
    resumed = run_suite(specs, make_policy("oracle"), tmp_path / "part", resume=True, cfg=cfg, quiet=True)
    drop = ("episodes_per_min", "time_split", "policy_ms_per_frame", "io_ms")
    assert {k: v for k, v in full.items() if k not in drop} == {k: v for k, v in resumed.items() if k not in drop}
    rows = [json.loads(line) for line in (tmp_path / "part" / "results.jsonl").read_text().splitlines()]
    assert sorted(r["id"] for r in rows) == sorted(s.id for s in specs)
    assert summarize_episodes(rows)["goal_reach_rate"] == full["goal_reach_rate"]


def test_bad_suite_file_is_rejected_before_any_episode(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("scenarios:\n  - {id: a, family: curbside, instruction: x, landmarks: [{id: a, category: tank, "
                   "side: right, s_m: 20}]}\n")
    with pytest.raises(ValueError, match="category"):
        load_episodes(bad)


def test_a_hung_policy_is_timed_out_in_the_main_thread_too():
    row = run_episode(spec(BEHIND), Hangs(), LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=0.5))
    assert row["status"] == "policy_error" and "did not answer within 0.5 s" in row["error"]


def test_the_loop_steps_the_shipped_gymnasium_env(monkeypatch):
    from envs.gym_env import GroundingDriveEnv
    made, steps = [], []
    real_init, real_step = GroundingDriveEnv.__init__, GroundingDriveEnv.step

    def init(self, *a, **k):
        made.append(k)
        real_init(self, *a, **k)
    monkeypatch.setattr(GroundingDriveEnv, "__init__", init)
    monkeypatch.setattr(GroundingDriveEnv, "step", lambda self, action: steps.append(1) or real_step(self, action))
    row = run_episode(spec(BEHIND), make_policy("oracle"), CFG)
    assert made and made[0]["family"] == "curbside" and made[0]["observe"] is False
    assert row["status"] == "ok" and len(steps) == row["steps"]


class LateAnswer(Policy):
    """Lane-ahead at 160x90, answered in two halves (as a remote policy does): it logs when it is asked and when
    its answer is collected, and what the loop has rendered by then (by frame width)."""

    name = "late-answer"
    requirements = Requirements(resolution=(160, 90))

    def __init__(self, log):
        self.log, self.inner = log, make_policy("lane-ahead")

    def _predict(self, obs):
        return self.inner.predict(obs)

    def submit(self, obs):
        self.log.append("submit")
        pred = self.predict(obs)
        return lambda: self.log.append("answer") or pred


def test_a_policy_fed_from_its_view_is_asked_before_the_frame_is_rendered(monkeypatch):
    """The call goes out before the scenario's frame (its ground truth) is rendered, so a remote policy's
    forward pass overlaps it; the answer is collected before the car moves, with the same rows."""
    from envs.render import Renderer
    log, real = [], Renderer.render
    monkeypatch.setattr(Renderer, "render", lambda self, *a, **k: log.append(self.camera.width) or real(self, *a, **k))
    row = run_episode(spec(BEHIND), LateAnswer(log), CFG)
    per_call = log[log.index(160):][:4]          # after the episode's set-up renders
    assert row["status"] == "ok" and per_call == [160, "submit", 640, "answer"]
    assert log.count("submit") == log.count("answer") == row["policy_calls"] > 3
    monkeypatch.setattr(Renderer, "render", real)
    at_once = run_episode(spec(BEHIND), AtOnce([]), CFG)      # the default submit: answered in the call
    for key in ("outcome", "trajectory", "goal_trace"):
        assert at_once[key] == row[key]
    assert [f["pred_exists"] for f in at_once["frames"]] == [f["pred_exists"] for f in row["frames"]]


class AtOnce(LateAnswer):
    submit = Policy.submit
