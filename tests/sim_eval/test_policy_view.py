"""Opt-in rendering at the policy's resolution (LoopConfig.render_at_policy_resolution)."""
import json
from dataclasses import replace

import numpy as np
import pytest

import sim_eval.frame_needs as fv
from envs.appearance import Appearance
from policies.base import Policy, Prediction, Requirements
from sim_eval.cli import main
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.run import load_episodes
from sim_eval.runid import closed_identity
from sim_eval.stress.camera import camera_values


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
    a = closed_identity(pol, LoopConfig(render_at_policy_resolution=False))
    b = closed_identity(pol, LoopConfig())                  # native, the default
    assert a != b and b == closed_identity(pol, LoopConfig(render_at_policy_resolution=True))
    assert "render_at_policy_resolution" not in a.loop      # resized: the identity of runs made before the default changed
    assert b.loop["render_at_policy_resolution"] is True


class _Seen(Policy):
    """Declares RGB only at 160x90; keeps the RGB it was given at each call, answers no-target."""
    name = "seen"
    requirements = Requirements(rgb=True, resolution=(160, 90))

    def __init__(self):
        self.rgbs = []

    def _predict(self, obs):
        self.rgbs.append(obs.rgb.copy())      # the same answer whatever it sees: scores read the GT only
        return Prediction(0.0, [], np.array([1.0, 0.0, 0.0]))


SMALL = dict(camera_width=320, camera_height=180)


def _episode(native: bool, stress=(), spec=None):
    spec = spec or load_episodes("sim_eval/suites/smoke.yaml", episodes=1)[0]
    p = _Seen()
    row = run_episode(spec, p, LoopConfig(**SMALL, render_at_policy_resolution=native, stress=stress))
    assert row["status"] == "ok" and p.rgbs
    return row, p.rgbs


def _scores(row):
    return [{k: v for k, v in f.items() if k != "ms"} for f in row["frames"]]


def test_native_view_differs_from_resized_but_gt_and_scores_do_not():
    r_row, r_rgb = _episode(False)
    n_row, n_rgb = _episode(True)
    assert r_rgb[0].shape == n_rgb[0].shape == (90, 160, 3)
    assert not np.array_equal(r_rgb[0], n_rgb[0])
    assert np.abs(r_rgb[0].astype(int) - n_rgb[0].astype(int)).mean() < 10   # the same scene
    assert _scores(r_row) == _scores(n_row)        # GT at the scenario's resolution, scored the same way
    assert any(f["union"] > 0 for f in r_row["frames"])       # frames with GT (the answer is empty)
    assert r_row["trajectory"] == n_row["trajectory"]


def test_native_view_at_night_is_dark_from_the_stress_condition_and_the_scene_appearance():
    clean = np.mean(_episode(True)[1][0])
    stressed = np.mean(_episode(True, stress=("night:5",))[1][0])
    spec = load_episodes("sim_eval/suites/smoke.yaml", episodes=1)[0]
    scene_night = np.mean(_episode(True, spec=replace(spec, appearance=Appearance("night", darkness=1.0)))[1][0])
    resized_night = np.mean(_episode(False, spec=replace(spec, appearance=Appearance("night", darkness=1.0)))[1][0])
    assert stressed < 0.5 * clean and scene_night < 0.5 * clean
    assert abs(scene_night - resized_night) < 0.25 * resized_night      # the same shading at either view


def test_native_view_fog_reads_the_native_depth():
    clean = _episode(True)[1][0].astype(int)
    fog = _episode(True, stress=("fog:5",))[1][0].astype(int)
    resized_fog = _episode(False, stress=("fog:5",))[1][0].astype(int)
    assert np.abs(fog - resized_fog).mean() < 0.5 * np.abs(fog - clean).mean()


def test_native_view_gets_the_sensor_corruptions():
    clean = _episode(True)[1][0].astype(int)
    noisy = _episode(True, stress=("gaussian_noise:5",))[1][0].astype(int)
    assert clean.shape == noisy.shape and np.abs(noisy - clean).mean() > 5


def test_native_view_camera_is_the_drawn_camera_at_the_policy_resolution(monkeypatch):
    import sim_eval.closed_loop as cl
    made = []

    def spy(*a, **kw):
        made.append(fv.policy_view(*a, **kw))
        return made[-1]
    monkeypatch.setattr(cl, "policy_view", spy)
    spec = load_episodes("sim_eval/suites/smoke.yaml", episodes=1)[0]
    row, _ = _episode(True, stress=("camera_mount:5",), spec=spec)
    drawn = row["camera"]
    assert drawn != camera_values(spec.camera)
    assert made[0].renderer.camera.spec == replace(spec.camera, width=160, height=90, **drawn)


def _loop_identity(d) -> dict:
    return json.loads((d / "run.json").read_text())["identity"]["loop"]


def test_policy_view_flag_reaches_the_loop_and_resume_refuses_the_other_view(tmp_path, capsys):
    out = str(tmp_path / "r")
    args = ["run", "--suite", "smoke", "--policy", "gennav", "--out", out, "--episodes", "1", "--no-report", "--quiet"]
    assert main(args) == 0                                  # the default view: native
    assert _loop_identity(tmp_path / "r")["render_at_policy_resolution"] is True
    assert main(args + ["--resume", "--policy-view", "resized"]) == 2
    assert "another run: loop differs" in capsys.readouterr().err
    assert main(args + ["--resume", "--policy-view", "native"]) == 0
    old = str(tmp_path / "old")
    old_args = ["run", "--suite", "smoke", "--policy", "gennav", "--out", old, "--episodes", "1", "--no-report",
                "--quiet"]
    assert main(old_args + ["--policy-view", "resized"]) == 0
    assert "render_at_policy_resolution" not in _loop_identity(tmp_path / "old")   # as every run made before
    assert main(old_args + ["--resume"]) == 2                # a resized run needs the flag to resume
    with pytest.raises(SystemExit) as e:
        main(args + ["--policy-view", "sharp"])
    assert e.value.code == 2


def test_a_policy_that_gets_no_view_has_the_same_identity_with_either(tmp_path):
    """The oracle reads ground truth at the scenario's resolution: the view
    does not reach it, so its runs resume across the default's change."""
    base = ["run", "--suite", "smoke", "--policy", "oracle", "--episodes", "1", "--no-report", "--quiet"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    assert main(base + ["--out", str(tmp_path / "b"), "--policy-view", "resized"]) == 0
    assert _loop_identity(tmp_path / "a") == _loop_identity(tmp_path / "b")
    assert "render_at_policy_resolution" not in _loop_identity(tmp_path / "a")
    assert main(base + ["--out", str(tmp_path / "b"), "--resume"]) == 0


def test_stress_open_loop_refuses_the_native_view(tmp_path, capsys):
    assert main(["stress", "--policy", "oracle", "--split", "test", "--n", "1", "--out", str(tmp_path / "s"),
                 "--policy-view", "native"]) == 2
    assert "--policy-view native: closed loop only" in capsys.readouterr().err


def test_bench_loop_runs_the_view_asked_for(monkeypatch):
    import sim_eval.run as run_mod
    from sim_eval.bench import bench_loop
    seen = []
    real = run_mod.run_suite

    def spy(*a, cfg=None, **kw):
        seen.append(cfg.render_at_policy_resolution)
        return real(*a, cfg=cfg, **kw)
    monkeypatch.setattr(run_mod, "run_suite", spy)
    assert bench_loop(("oracle",), "smoke", episodes=1, warmup=False, native_view=False)["policy_view"] == "resized"
    assert bench_loop(("oracle",), "smoke", episodes=1, warmup=False)["policy_view"] == "native"
    assert seen == [False, True]


def test_stress_closed_loop_runs_with_the_native_view(tmp_path):
    out = tmp_path / "s"
    assert main(["stress", "--policy", "gennav", "--suite", "smoke", "--episodes", "1", "--conditions", "night:1",
                 "--out", str(out), "--policy-view", "native", "--quiet"]) == 0
    ids = [json.loads(p.read_text())["identity"]["loop"] for p in sorted((out / "runs").glob("*/run.json"))]
    assert len(ids) == 2 and all(i.get("render_at_policy_resolution") is True for i in ids)
