"""camera_mount in open loop (issue 22 item 3): each generated sample is
rendered, GT included, through a camera drawn from its seed; rows record it;
the oracle stays exact; an exported dataset (fixed images) is refused."""
import json

import numpy as np
import pytest

from policies.registry import make_policy
from sim_eval.cli import main
from sim_eval.eval_data import eval_samples
from sim_eval.errors import UserError
from sim_eval.open_loop import evaluate
from sim_eval.stress.camera import camera_values, mount_jitter

N = 6


def _rows(d):
    return [json.loads(x) for x in (d / "results.jsonl").read_text().splitlines()]


def _run(tmp_path, name, stress, policy="oracle"):
    samples, total = eval_samples(split="val", n=N, seed=0, resolution="320x180", stress=stress)
    summary = evaluate(make_policy(policy), samples, tmp_path / name, total=total, quiet=True, stress=stress)
    return summary, _rows(tmp_path / name)


def test_samples_are_rendered_through_a_camera_drawn_per_sample():
    clean = list(eval_samples(split="val", n=N, seed=0, resolution="320x180")[0])
    drawn = list(eval_samples(split="val", n=N, seed=0, resolution="320x180", stress=["camera_mount:5"])[0])
    again = list(eval_samples(split="val", n=N, seed=0, resolution="320x180", stress=["camera_mount:5"])[0])
    ranges = mount_jitter(5, clean[0].camera).ranges()
    cams = [camera_values(s.camera) for s in drawn]
    assert len({tuple(c.values()) for c in cams}) == N               # a camera per sample
    assert cams == [camera_values(s.camera) for s in again]           # the same seed draws the same cameras
    for c, a, b in zip(drawn, clean, again):
        assert c.instruction == a.instruction and c.id == a.id        # the same scene and instruction
        assert np.array_equal(c.rgb, b.rgb) and np.array_equal(c.gt_mask, b.gt_mask)
        assert not np.array_equal(c.rgb, a.rgb) and not np.array_equal(c.depth, a.depth)   # seen from elsewhere
        for name, (lo, hi) in ranges.items():
            assert lo <= getattr(c.camera, name) <= hi
        assert c.gt_exists == bool(c.gt_mask.any()) and len(c.gt_polygons) <= len(a.gt_polygons)   # GT of this view


def test_oracle_is_exact_under_camera_mount_and_rows_record_the_camera(tmp_path):
    s, rows = _run(tmp_path, "m5", ["camera_mount:5"])
    assert s["msIoU"] == pytest.approx(100.0) and s["accuracy"] == pytest.approx(100.0)
    assert all(r["stress"] == ["camera_mount:5"] for r in rows)
    cams = [r["camera"] for r in rows]
    assert len({json.dumps(c, sort_keys=True) for c in cams}) == N and all(c["fov_deg"] != 64.0 for c in cams)
    _, again = _run(tmp_path, "m5b", ["camera_mount:5"])
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ("ms", "run")} for r in rs]   # noqa: E731
    assert strip(again) == strip(rows)                                # same seed: identical rows
    run = json.loads((tmp_path / "m5" / "run.json").read_text())
    assert "camera_mount:5" in json.dumps(run["identity"]["stress"])
    _, clean = _run(tmp_path, "clean", [])
    assert all("camera" not in r for r in clean)


def test_samples_not_drawn_for_the_condition_are_refused(tmp_path):
    samples, total = eval_samples(split="val", n=2, seed=0, resolution="320x180")
    with pytest.raises(UserError, match="rendered through the drawn cameras"):
        evaluate(make_policy("oracle"), samples, tmp_path / "x", total=total, quiet=True, stress=["camera_mount:3"])


def test_exported_dataset_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(UserError, match="--split NAME --n N"):
        eval_samples(data=str(tmp_path), stress=["camera_mount:2"])
    rc = main(["eval", "--policy", "oracle", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
               "--stress", "camera_mount:2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--data" in err and "--split" in err, err
    assert not (tmp_path / "o" / "results.jsonl").exists()


def test_cli_eval_runs_camera_mount_on_a_generated_split(tmp_path, capsys):
    rc = main(["eval", "--policy", "oracle", "--split", "val", "--n", "3", "--resolution", "320x180",
               "--out", str(tmp_path / "o"), "--stress", "camera_mount:3", "--quiet", "--no-report"])
    assert rc == 0, capsys.readouterr().err
    rows = _rows(tmp_path / "o")
    assert len(rows) == 3 and all(set(r["camera"]) == {"mount_height_m", "pitch_deg", "roll_deg", "yaw_deg",
                                                         "fov_deg"} for r in rows)


def test_backend_rows_equal_in_process_rows(tmp_path):
    from sim_eval.backends import evaluate_parallel
    from sim_eval.backends.local import InProcessBackend
    stress = ["camera_mount:4", "gaussian_noise:2"]
    _, a = _run(tmp_path, "a", stress)
    evaluate_parallel("oracle", tmp_path / "b", split="val", n=N, seed=0, resolution="320x180",
                      backend=InProcessBackend(), quiet=True, stress=stress)   # samples made from (split, index) refs
    strip = lambda rs: sorted(({k: v for k, v in r.items() if k not in ("ms", "run")} for r in rs),  # noqa: E731
                              key=lambda r: r["id"])
    assert strip(_rows(tmp_path / "b")) == strip(a) and all("camera" in r for r in a)


def test_report_regenerates_a_sample_through_its_rows_camera():
    from sim_eval.report.gallery import SampleSource
    drawn = list(eval_samples(split="val", n=3, seed=0, resolution="320x180", stress=["camera_mount:5"])[0])
    src = SampleSource({"split": "val", "n": 3, "seed": 0, "resolution": "320x180"})
    for s in drawn:
        item = src.item(s.id, camera_values(s.camera))
        assert np.array_equal(item["image"], s.rgb) and np.array_equal(item["gt_mask"], s.gt_mask)
    assert not np.array_equal(src.item(drawn[0].id)["image"], drawn[0].rgb)   # without it: the split's camera


def test_the_front_door_evaluate_takes_stress_and_draws_the_cameras(tmp_path):
    import sim_eval
    samples = sim_eval.benchmark_samples("val", n=3, resolution="320x180")
    s = sim_eval.evaluate("oracle", samples, tmp_path / "fd", stress=["camera_mount:5"])
    rows = _rows(tmp_path / "fd")
    assert len(rows) == 3 and all("camera" in r for r in rows)
    assert len({json.dumps(r["camera"], sort_keys=True) for r in rows}) == 3
    assert s["msIoU"] == 100.0
    assert json.loads((tmp_path / "fd" / "run.json").read_text())["identity"]["stress"] == ["camera_mount:5"]
