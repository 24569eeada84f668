"""Camera mount variation (issue 22 item 3): camera_mount:S and a scenario's
camera_jitter drawn per episode from its seed; the episode runs with the true,
drawn camera (GT, controller, metrics), so the oracle still reaches its goals;
the report re-renders with the drawn camera (open loop: test_stress_camera_open.py)."""
from dataclasses import replace

import numpy as np
import pytest

from envs.config import from_dict
from envs.spec import CameraJitter, CameraSpec, ScenarioSpec
from policies.registry import make_policy
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.errors import UserError
from sim_eval.stress.camera import MOUNT_STEP, episode_camera, mount_jitter, row_camera
from sim_eval.stress.conditions import parse_stress

CFG = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0)
EPISODE = {"id": "cam", "family": "curbside", "seed": 5, "instruction": "Park behind the red car on the right.",
           "ego": {"speed_mps": 8.0}, "max_steps": 90,
           "landmarks": [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 30}],
           "targets": [{"relation": "behind", "landmark": "a"}]}
KEYS = {"height_m": "mount_height_m", "pitch_deg": "pitch_deg", "roll_deg": "roll_deg", "yaw_deg": "yaw_deg",
        "fov_deg": "fov_deg"}


def test_camera_mount_ranges_scale_with_severity_around_the_camera():
    base = CameraSpec()
    for sev in (1, 3, 5):
        j = mount_jitter(sev, base)
        for key, name in KEYS.items():
            lo, hi = getattr(j, key)
            assert lo == pytest.approx(getattr(base, name) - sev * MOUNT_STEP[key])
            assert hi == pytest.approx(getattr(base, name) + sev * MOUNT_STEP[key])
    # near a limit the range is clipped to it (a camera 0.5 m high cannot go below 0.3 m)
    assert mount_jitter(5, CameraSpec(mount_height_m=0.5)).height_m == (0.3, 1.0)


def test_same_seed_same_camera_and_offsets_grow_with_severity():
    spec = from_dict(ScenarioSpec, EPISODE)
    a = episode_camera(spec, parse_stress(["camera_mount:3"])).camera
    assert a == episode_camera(spec, ["camera_mount:3"]).camera                     # same seed, same camera
    assert a != episode_camera(replace(spec, seed=6), ["camera_mount:3"]).camera     # another seed, another
    b = episode_camera(spec, ["camera_mount:5"]).camera
    base = spec.camera
    for name in KEYS.values():                      # one draw per key: severity 5's offset is 5/3 of 3's
        assert getattr(b, name) - getattr(base, name) == pytest.approx(
            (getattr(a, name) - getattr(base, name)) * 5 / 3, abs=2e-4)


def test_camera_mount_replaces_the_scenario_block_and_nothing_draws_nothing():
    spec = from_dict(ScenarioSpec, EPISODE)
    assert episode_camera(spec, ()) is spec
    jit = replace(spec, camera_jitter=CameraJitter(roll_deg=(-2.0, 2.0)))
    own = episode_camera(jit, ()).camera
    assert -2 <= own.roll_deg <= 2 and own.roll_deg != 0 and own.yaw_deg == 0 and own.pitch_deg == 2.0
    stressed = episode_camera(jit, ["camera_mount:1"]).camera
    assert stressed.yaw_deg != 0 and abs(stressed.roll_deg) <= 1.0


def test_oracle_reaches_its_goal_under_camera_mount_and_records_the_camera():
    spec = from_dict(ScenarioSpec, EPISODE)
    rows = [run_episode(spec, make_policy("oracle"), replace(CFG, stress=("camera_mount:5",))) for _ in range(2)]
    row = rows[0]
    assert row["outcome"] == "success" and row["stress"] == ["camera_mount:5"]
    drawn = episode_camera(spec, ["camera_mount:5"]).camera
    assert row["camera"] == {k: getattr(drawn, k) for k in KEYS.values()}
    assert row["camera"] != {k: getattr(CameraSpec(), k) for k in KEYS.values()}
    assert rows[1]["trajectory"] == row["trajectory"] and rows[1]["camera"] == row["camera"]    # deterministic
    # the report re-renders the frames with the camera the episode ran with
    cam = row_camera(spec, row)
    assert (cam.roll_deg, cam.yaw_deg, cam.fov_deg) == (drawn.roll_deg, drawn.yaw_deg, drawn.fov_deg)
    assert row_camera(spec, {"outcome": "success"}) is spec.camera
    clean = run_episode(spec, make_policy("oracle"), CFG)
    assert "camera" not in clean and clean["outcome"] == "success"


def test_scenario_camera_jitter_drives_the_episode_camera():
    spec = from_dict(ScenarioSpec, {**EPISODE, "camera_jitter": {"yaw_deg": [-4, 4], "roll_deg": [-3, 3]}})
    row = run_episode(spec, make_policy("oracle"), CFG)
    assert row["outcome"] == "success" and row["stress"] == []
    assert -4 <= row["camera"]["yaw_deg"] <= 4 and row["camera"]["yaw_deg"] != 0
    assert np.isclose(row["camera"]["pitch_deg"], 2.0)


def test_camera_mount_checks_its_severity():
    with pytest.raises(UserError, match="severity must be an integer 1-5"):
        parse_stress(["camera_mount:6"])


def test_stress_gallery_shows_camera_mount_through_the_drawn_camera():
    from sim_eval.report.robustness import gallery
    from sim_eval.stress.conditions import Stress
    from sim_eval.stress.robustness import gallery_frame
    spec = from_dict(ScenarioSpec, EPISODE)
    rgb, depth, road, ins, key, other, remount = gallery_frame([spec], CFG, None, 0, None)
    clean, mounted = gallery(rgb, depth, road, ins, key, [Stress(), parse_stress(["camera_mount:5"])], other,
                             remount=remount)
    assert mounted[0] == "camera_mount:5" and mounted[1] != clean[1]
    again = remount(parse_stress(["camera_mount:5"]))[0]
    assert again.shape == rgb.shape and not np.array_equal(again, rgb)
