"""The stress axis through the harness: GT-reading oracle unchanged, conditions
recorded in run.json and rows, reaching the backends' workers; CLI errors."""
import json
from dataclasses import replace

import numpy as np
import pytest

from envs.config import from_dict
from envs.spec import ScenarioSpec
from policies.base import Policy, Prediction
from policies.registry import make_policy
from sim_eval.backends.local import InProcessBackend
from sim_eval.backends.parallel import evaluate_parallel
from sim_eval.cli import main
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.eval_data import eval_samples
from sim_eval.open_loop import evaluate
from sim_eval.run import run_suite

CFG = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0)
EPISODE = {"id": "st", "family": "curbside", "instruction": "Park behind the red car on the right.",
           "ego": {"speed_mps": 8.0}, "max_steps": 90,
           "landmarks": [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 30}],
           "targets": [{"relation": "behind", "landmark": "a"}]}
NONE_EPISODE = {**EPISODE, "id": "st-none", "instruction": "Park behind the blue car on the right.", "targets": []}


class Recorder(Policy):
    """Answers absent; keeps what it was shown."""

    name = "recorder"

    def __init__(self):
        self.seen = []

    def _predict(self, obs):
        self.seen.append((obs.instruction, obs.rgb.copy()))
        return Prediction(0.0, [])


def _essential(row):
    return (row["outcome"], row["steps"], row["trajectory"], [(f["step"], f["iou"], f["pred_exists"])
                                                             for f in row["frames"]])


def test_oracle_closed_loop_unchanged_under_sensor_corruption():
    spec = from_dict(ScenarioSpec, EPISODE)
    clean = run_episode(spec, make_policy("oracle"), CFG)
    for stress in (("gaussian_noise:5", "lens_dirt:5"), ("camera_crash:5",), ("rolling_latency:4",),
                   ("night:4", "fog:3", "rain:2")):
        row = run_episode(spec, make_policy("oracle"), replace(CFG, stress=stress))
        assert row["stress"] == list(stress)
        assert _essential(row) == _essential(clean), stress
    assert clean["outcome"] == "success" and clean["stress"] == []


def test_policy_sees_the_corrupted_frame_and_perturbed_instruction():
    spec = from_dict(ScenarioSpec, NONE_EPISODE)
    clean, noisy = Recorder(), Recorder()
    run_episode(spec, clean, replace(CFG, ground_every=4))
    row = run_episode(spec, noisy, replace(CFG, ground_every=4, stress=("text_only", "homophones:5")))
    assert len(clean.seen) == len(noisy.seen) > 1
    assert all((rgb == 128).all() for _, rgb in noisy.seen)
    assert noisy.seen[0][0] != spec.instruction and row["policy_instruction"] == noisy.seen[0][0]
    assert row["instruction"] == spec.instruction
    assert not any((rgb == 128).all() for _, rgb in clean.seen)


def test_run_records_stress_in_identity_and_rows(tmp_path):
    specs = [from_dict(ScenarioSpec, EPISODE)]
    run_suite(specs, make_policy("oracle"), tmp_path / "a", cfg=replace(CFG, stress=("pixelate:2",)), quiet=True)
    info = json.loads((tmp_path / "a" / "run.json").read_text())
    assert info["identity"]["stress"] == ["pixelate:2"]
    rows = [json.loads(line) for line in (tmp_path / "a" / "results.jsonl").read_text().splitlines()]
    assert rows and all(r["stress"] == ["pixelate:2"] for r in rows)
    with pytest.raises(ValueError, match="stress differs"):    # another condition: not the same run
        run_suite(specs, make_policy("oracle"), tmp_path / "a", cfg=replace(CFG, stress=("pixelate:3",)),
                  resume=True, quiet=True)


def _rows(d):
    return {r["id"]: r for r in map(json.loads, (d / "results.jsonl").read_text().splitlines())}


def test_open_loop_stress_in_rows_and_same_through_a_backend(tmp_path):
    kw = dict(split="val", n=3, seed=1, resolution="320x180")
    samples, total = eval_samples(**kw)
    stress = ("jpeg_compression:5", "shuffled_image", "typos:2")
    s1 = evaluate(make_policy("oracle"), samples, tmp_path / "a", total=total, quiet=True, stress=stress)
    s2 = evaluate_parallel("oracle", tmp_path / "b", backend=InProcessBackend(), quiet=True, stress=stress, **kw)
    a, b = _rows(tmp_path / "a"), _rows(tmp_path / "b")
    strip = lambda r: {k: v for k, v in r.items() if k != "ms"}  # noqa: E731
    assert {k: strip(v) for k, v in a.items()} == {k: strip(v) for k, v in b.items()}
    assert all(r["stress"] == list(stress) for r in a.values())
    assert all(r["policy_instruction"] != r["instruction"] for r in a.values())
    assert s1["msIoU"] == s2["msIoU"] == 100.0            # the oracle reads GT: unchanged
    ident = json.loads((tmp_path / "b" / "run.json").read_text())["identity"]
    assert ident["stress"] == list(stress)


def test_shuffled_image_shows_the_neighbour_frame():
    samples = list(eval_samples(split="val", n=3, seed=1, resolution="320x180")[0])
    from sim_eval.stress.shuffle import with_others
    pairs = list(with_others(iter(samples), True))
    assert np.array_equal(pairs[0][1](), samples[1].rgb)
    assert np.array_equal(pairs[2][1](), samples[1].rgb)


@pytest.mark.parametrize("flag, message", [
    ("nope", "unknown stress condition; allowed: dusk, night, fog"),
    ("gaussian_noise:0", "severity must be an integer 1-5"),
    ("gaussian_noise:6", "severity must be an integer 1-5"),
    ("blur:x", "unknown stress condition"),
    ("contrast:two", "severity must be an integer 1-5"),
    ("text_only:3", "takes no severity"),
    ("typos:2+typos:3", "given twice"),
    ("day", "day is the clean condition"),
    ("night+sun_glare:2", "sun_glare at night makes no sense"),
    ("fog:9", "severity must be an integer 1-5"),
])
def test_cli_bad_stress_is_one_line_exit_2(flag, message, tmp_path, capsys):
    rc = main(["run", "--suite", "smoke", "--policy", "oracle", "--out", str(tmp_path / "o"), "--stress", flag,
               "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--stress" in err and message in err, err
    assert not (tmp_path / "o" / "results.jsonl").exists()


def test_cli_temporal_stress_refused_in_open_loop(tmp_path, capsys):
    rc = main(["eval", "--policy", "oracle", "--split", "val", "--n", "2", "--out", str(tmp_path / "o"),
               "--stress", "frame_lost:2", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "closed loop only" in err and len(err.splitlines()) == 1
