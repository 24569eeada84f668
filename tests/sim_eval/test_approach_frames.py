"""Closed-loop approach frames (sim_eval.approach_frames) and `sim-eval train --approach-n`."""
import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from envs.config import ConfigError, from_dict
from policies.gennav.config import ApproachConfig, preset
from policies.gennav.data import targets_of
from sim_eval.approach_frames import approach_key, episode_samples, kept, prepare_approach_stores
from sim_eval.errors import UserError
from sim_eval.cli import main
from sim_eval.suites import build_suite


@pytest.fixture(scope="module")
def episodes():
    """core draw 5000: episode 0 is a no-target episode, 1 a multi-target one, 3 a single-target one."""
    specs = build_suite("core", 5000, limit=4)
    assert [s.type for s in specs] == ["no-target", "multi-target", "multi-target", "single-target"]
    return specs


def test_no_target_episode_gives_only_empty_target_samples(episodes):
    samples = episode_samples((episodes[0], 1.0, 0))
    assert len(samples) > 5                      # declined: seen over many consecutive frames
    for s in samples:
        a = s["annotation"]
        assert a["type"] == "no-target" and a["targets"] == [] and not s["gt_mask"].any()
        assert s["rgb"].shape == (360, 640, 3) and s["depth"].shape == (360, 640)
        assert a["episode_outcome"] == "declined"


def test_target_frames_carry_that_frame_s_ground_truth(episodes):
    samples = episode_samples((episodes[3], 1.0, 0))
    types = [s["annotation"]["type"] for s in samples]
    assert "no-target" in types and "single-target" in types   # far away it is not in view yet
    for s in samples:
        a = s["annotation"]
        ty, verts, k, _ = targets_of(a, 4, 4)
        assert k == {"no-target": 0, "single-target": 1}[a["type"]] == len(a["targets"])
        if k:   # the visible GT lies inside the target's amodal polygon, which lies in the image
            poly = np.asarray(a["targets"][0]["amodal_polygon"])
            assert poly[:, 0].min() >= 0 and poly[:, 0].max() <= 640 and poly[:, 1].max() <= 360
            m = np.zeros((360, 640), np.uint8)
            cv2.fillPoly(m, [np.round(poly).astype(np.int32)], 1)
            g = s["gt_mask"]
            assert g.any() and (g & m.astype(bool)).sum() >= 0.9 * g.sum()
            assert 0 < a["targets"][0]["distance_m"] < 150
    steps = [int(s["annotation"]["sample_id"].split("@")[1]) for s in samples]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)


def test_multi_target_frames_have_two_or_more_targets(episodes):
    samples = episode_samples((episodes[1], 1.0, 0))
    multi = [s for s in samples if s["annotation"]["type"] == "multi-target"]
    assert multi and all(len(s["annotation"]["targets"]) >= 2 for s in multi)


def test_kept_frames_are_deterministic_per_seed(episodes):
    a = episode_samples((episodes[3], 0.5, 0))
    b = episode_samples((episodes[3], 0.5, 0))
    c = episode_samples((episodes[3], 0.5, 7))
    ids = [s["annotation"]["sample_id"] for s in a]
    assert ids == [s["annotation"]["sample_id"] for s in b]
    assert all(np.array_equal(x["rgb"], y["rgb"]) for x, y in zip(a, b))
    assert ids != [s["annotation"]["sample_id"] for s in c]
    share = np.mean([kept(f"core-d5000-000@{i}", 0.3, 0) for i in range(2000)])
    assert 0.25 < share < 0.35


def test_frames_come_from_the_native_view(episodes):
    """The recorder declares GENNAV's 640x360: its frames are rendered at that size (the loop's default view),
    not the scenario's frame area-resized, so they match what gennav is fed in `sim-eval run`."""
    from sim_eval.approach_frames import ApproachRecorder
    from sim_eval.closed_loop import LoopConfig, run_episode
    frames = {}
    for native in (True, False):
        rec = ApproachRecorder(episodes[3], 1.0, 0)
        run_episode(episodes[3], rec, LoopConfig(render_at_policy_resolution=native))
        frames[native] = {s["annotation"]["sample_id"]: s for s in rec.samples}
    first = sorted(set(frames[True]) & set(frames[False]))[0]
    a, b = frames[True][first], frames[False][first]
    assert a["rgb"].shape == b["rgb"].shape == (360, 640, 3) and not np.array_equal(a["rgb"], b["rgb"])
    assert np.abs(a["rgb"].astype(int) - b["rgb"].astype(int)).mean() < 12     # the same scene, resampled
    assert [s["annotation"]["sample_id"] for s in episode_samples((episodes[3], 1.0, 0))] == list(frames[True])


def test_a_miner_keeps_the_frames_it_gets_wrong(episodes):
    """`mine_with`: every frame the mining model gets wrong is kept (a false target on a no-target episode,
    a miss where a target is present), the others only with probability `keep`."""
    from policies.base import Observation
    from policies.registry import make_policy
    ckpt = "policies/checkpoints/gennav.pt"
    gennav = make_policy("gennav", checkpoint=ckpt)
    spec = episodes[3]
    plain = episode_samples((spec, 1.0, 0))
    wrong = set()
    for s in plain:      # the same frames, judged here by the same model
        a = s["annotation"]
        obs = Observation(a["instruction"], s["rgb"], replace(spec.camera, width=640, height=360), s["depth"],
                          s["road"], None, a["sample_id"])
        if gennav.predict(obs).exists != (a["type"] != "no-target"):
            wrong.add(a["sample_id"])
    mined = episode_samples((spec, 0.01, 0, ckpt))
    got = {s["annotation"]["sample_id"] for s in mined if s["annotation"]["mined"]}
    assert got == wrong and wrong                 # this episode has frames the model gets wrong
    assert all(s["annotation"]["mined"] or kept(s["annotation"]["sample_id"], 0.01, 0) for s in mined)
    assert from_dict(ApproachConfig, {"mine_with": ckpt}).mine_with == ckpt
    with pytest.raises(ConfigError, match="mine_with"):
        from_dict(ApproachConfig, {"mine_with": 3})
    with pytest.raises(UserError, match="mine_with.*not a file"):      # checked where the frames are made
        approach_key(ApproachConfig(mine_with="no/such.pt"))


def test_mixed_store_holds_open_loop_then_approach_frames(tmp_path):
    cfg = preset("gennav")
    cfg = type(cfg)(cfg.model, cfg.train, type(cfg.data)(approach=ApproachConfig(n=6, suites=("parking-reach",))))
    tr, va = prepare_approach_stores(cfg, 4, val_n=3, workers=1, cache=tmp_path, progress=False)
    assert tr.n == 10 and va.n == 3
    assert all(i.startswith("train-") for i in tr.ids[:4])
    assert all(i.startswith("parking-reach-d5000-") for i in tr.ids[4:])
    mix = json.loads((tr.root / "mix.json").read_text())
    assert mix["open_loop"] == 4 and mix["approach_frames"] == 6 and mix["approach_share"] == 0.6


@pytest.mark.parametrize("extra, text", [
    (["--approach-n", "0", "--split", "train", "--n", "5"], "--approach-n 0: must be a positive integer"),
    (["--approach-n", "many", "--split", "train", "--n", "5"], "--approach-n 'many': expected a positive integer"),
    (["--approach-n", "5", "--data", "somewhere"], "--approach-n (data.approach) needs --split train --n N"),
    (["--approach-n", "5", "--split", "train", "--n", "5", "--augment-stress", "0.5"], "give one of them"),
])
def test_train_approach_switch_bad_values_are_one_line_exit_2(extra, text, tmp_path, capsys):
    try:
        code = main(["train", "--out", str(tmp_path / "x.pt"), *extra])
    except SystemExit as exc:     # argparse's own checks exit directly
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0]
    assert not (tmp_path / "x.pt").exists()


def test_train_approach_config_file_errors_name_the_field(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"data": {"approach": {"n": 5, "draw_start": 101}}}))
    assert main(["train", "--split", "train", "--n", "5", "--config", str(cfg), "--out", str(tmp_path / "x.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "data.approach.draw_start" in err[0] and "1000" in err[0]
