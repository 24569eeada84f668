"""Temporal metrics on hand-built frame sequences with known answers."""
import math

import numpy as np
import pytest

from envs.camera import Camera
from envs.spec import CameraSpec
from sim_eval.metrics.temporal import (
    centre_drift, commit_latency, confident_fp_share, episode_temporal, existence_flips, goal_error_by_distance,
    ground_iou, ground_regions, longest_wrong_run, retargets, summarize_temporal, time_to_correct,
    time_to_false_positive, world_stability,
)

CAM = CameraSpec(width=320, height=180)
REGION = np.array([[30.0, 2.0], [36.0, 2.0], [36.0, 4.5], [30.0, 4.5]])   # world metres, ahead on the right
DT = 0.2


def trajectory(n, speed=5.0):
    """Ego driving straight along x at `speed` m/s: [x, y, heading, speed] per control step."""
    return [[i * speed * DT, 0.0, 0.0, speed] for i in range(n)]


def project(region, pose_xyh):
    cam = Camera(CAM)
    uv, _ = cam.project_ground(cam.pose(*pose_xyh), region)
    return uv.tolist()


def frame(step, gt="single-target", exists=True, poly=None, iou=0.8, p=None):
    return {"step": step, "gt_type": gt, "pred_exists": exists, "exist_prob": (p if p is not None else float(exists)),
            "iou": iou if exists else 0.0, "pred_polygons": [poly] if poly is not None and exists else []}


def stable_frames(traj, region=REGION, every=2, shift_per_frame=0.0):
    out = []
    for k, s in enumerate(range(0, len(traj), every)):
        r = region + np.array([shift_per_frame * k, 0.0])
        out.append(frame(s, poly=project(r, traj[s][:3])))
    return out


def test_a_world_fixed_prediction_is_perfectly_stable_with_no_drift():
    traj = trajectory(20)
    frames = stable_frames(traj)
    ground = ground_regions(frames, traj, CAM)
    assert all(len(g) == 1 for g in ground)
    assert world_stability(ground) == pytest.approx(1.0)
    assert centre_drift(frames, ground, traj) == pytest.approx(0.0, abs=1e-6)


def test_a_region_sliding_along_the_road_is_unstable_and_drifts_by_its_speed():
    traj = trajectory(20)
    frames = stable_frames(traj, shift_per_frame=3.0)      # 3 m per grounding, the ego drives 2 m
    ground = ground_regions(frames, traj, CAM)
    # a 6 m long region shifted by 3 m overlaps by half: IoU 3/9
    assert world_stability(ground) == pytest.approx(1 / 3, abs=0.02)
    assert centre_drift(frames, ground, traj) == pytest.approx(1.5, abs=0.01)


def test_ground_iou_of_disjoint_and_empty_regions():
    a = [REGION]
    assert ground_iou(a, [REGION + [20.0, 0.0]]) == 0.0
    assert ground_iou(a, []) is None


def test_a_flip_every_frame_counts_every_flip():
    frames = [frame(2 * i, exists=bool(i % 2), poly=[[0, 0], [10, 0], [10, 10]]) for i in range(9)]
    assert existence_flips(frames) == (8, 8)
    steady = [frame(2 * i, exists=True) for i in range(9)]
    assert existence_flips(steady) == (0, 8)


def test_flips_across_a_gt_change_do_not_count():
    frames = [frame(0, gt="no-target", exists=False), frame(2, exists=True), frame(4, exists=True)]
    assert existence_flips(frames) == (0, 1)


def test_longest_run_of_wrong_answers():
    ok, bad, low = frame(0), frame(0, exists=False), frame(0, iou=0.1)
    frames = [ok, bad, bad, ok, bad, low, bad, bad, ok]
    assert longest_wrong_run(frames) == 4
    assert longest_wrong_run([ok, ok]) == 0


def test_time_to_first_correct_grounding_from_the_first_target_frame():
    frames = [frame(0, gt="no-target", exists=False), frame(2, exists=False), frame(4, iou=0.2),
              frame(6, iou=0.7), frame(8)]
    assert time_to_correct(frames, DT) == pytest.approx(4 * DT)      # steps 2 -> 6
    assert time_to_correct([frame(0, exists=False)], DT) is None


def test_a_commit_two_groundings_after_first_presence_has_that_latency():
    frames = [frame(0, gt="no-target", exists=False), frame(2), frame(4), frame(6)]
    n, s = commit_latency(frames, commit_step=6, dt=DT)
    assert n == 2 and s == pytest.approx(4 * DT)
    assert commit_latency(frames, commit_step=None, dt=DT) == (None, None)
    # a commit between groundings (in the control step after a grounding) counts the groundings before it
    assert commit_latency(frames, commit_step=5, dt=DT)[0] == 1


def test_retargets_count_goal_jumps_between_regions():
    trace = [[0, 30.0, 3.0], [2, 30.5, 3.1], [4, 50.0, 3.0], [6, 50.2, 3.0], [8, 30.0, 3.0]]
    assert retargets(trace) == 2
    assert retargets(trace[:2]) == 0


def test_goal_error_is_zero_inside_the_region_and_binned_by_distance():
    traj = trajectory(40)
    inside, off = [33.0, 3.0], [33.0, 7.5]                 # 3 m beyond the region's far edge
    trace = [[0, *off], [2, *off], [36, *inside]]          # ego at 0 m / 2 m (far), then at 36 m (near)
    curve = goal_error_by_distance(trace, traj, [REGION.tolist()])
    assert curve == {"20-40": pytest.approx(3.0), "0-10": 0.0}


def test_no_target_false_positives():
    frames = [frame(0, gt="no-target", exists=False, p=0.2), frame(2, gt="no-target", exists=True, p=0.6),
              frame(4, gt="no-target", exists=True, p=0.95), frame(6, gt="no-target", exists=False, p=0.0)]
    assert time_to_false_positive(frames, DT) == pytest.approx(2 * DT)
    assert confident_fp_share(frames) == pytest.approx(0.25)
    clean = [frame(0, gt="no-target", exists=False, p=0.0)]
    assert time_to_false_positive(clean, DT) is None and confident_fp_share(clean) == 0.0


def test_episode_record_and_summary():
    traj = trajectory(20)
    frames = stable_frames(traj)
    m = episode_temporal(frames, traj, [[0, 33.0, 3.0], [2, 33.0, 3.0]], [REGION.tolist()], CAM, 4, DT, False)
    assert m.stability == pytest.approx(1.0) and m.drift_m_per_m == 0.0 and m.exist_flips == 0
    assert m.commit_latency_groundings == 2 and m.time_to_false_positive_s is None
    nt = episode_temporal([frame(0, gt="no-target", exists=True, p=0.95)], traj, [], [], CAM, None, DT, True)
    assert nt.time_to_false_positive_s == 0.0 and nt.confident_fp_share == 1.0 and nt.commit_latency_s is None
    s = summarize_temporal([{"type": "single-target", "temporal": m.to_dict()},
                            {"type": "no-target", "temporal": nt.to_dict()}])
    assert s["n"] == 2 and s["stability"] == pytest.approx(1.0) and s["commit_latency_groundings"] == 2
    assert s["false_positive_episode_share"] == 1.0 and s["committed_share"] == 1.0
    assert math.isclose(s["confident_fp_share"], 1.0)


def test_every_closed_loop_row_carries_its_temporal_metrics():
    from policies.registry import make_policy
    from sim_eval.closed_loop import LoopConfig, run_episode
    from sim_eval.run import load_episodes, summarize_episodes
    from sim_eval.suites import suite_path
    spec = load_episodes(suite_path("smoke"), 1)[0]
    row = run_episode(spec, make_policy("oracle"), LoopConfig(camera_width=320, camera_height=180))
    t = row["temporal"]
    assert row["outcome"] == "success" and isinstance(row["commit_step"], int)
    assert t["stability"] > 0.7 and t["exist_flips"] == 0 and t["time_to_correct_s"] == 0.0
    assert t["commit_latency_groundings"] >= 1
    assert summarize_episodes([row])["temporal"]["stability"] == t["stability"]


def test_temporal_metrics_tell_the_oracle_from_a_noisy_one():
    from policies.registry import make_policy
    from sim_eval.closed_loop import LoopConfig, run_episode
    from sim_eval.run import load_episodes
    from sim_eval.suites import suite_path
    spec = load_episodes(suite_path("smoke"), 1)[0]
    cfg = LoopConfig(camera_width=320, camera_height=180)
    clean = run_episode(spec, make_policy("oracle"), cfg)["temporal"]
    noisy = run_episode(spec, make_policy("noisy-oracle", jitter_px=6.0, flip_p=0.3), cfg)["temporal"]
    assert noisy["exist_flips"] > clean["exist_flips"] == 0
    assert noisy["stability"] < clean["stability"]
    assert noisy["longest_wrong_run"] > clean["longest_wrong_run"]
