import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from envs.instructions import Descriptor, matching_landmarks, parse_instruction
from envs.samples import SampleGenerator
from envs.spec import CameraSpec
from sim_eval import dataset as D
from sim_eval.cli import main

RES = "320x180"


def run(argv) -> int:
    """main()'s exit status, also for argparse errors (which exit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "test"
    assert main(["dataset", "--split", "test", "--n", "30", "--seed", "7", "--out", str(out),
                 "--resolution", RES, "--quiet"]) == 0
    return out


def test_export_layout_and_coco_format(exported):
    coco = json.loads((exported / "annotations.json").read_text())
    assert set(coco) == {"info", "licenses", "categories", "images", "annotations"}
    info = coco["info"]
    assert (info["format"], info["split"], info["n"], info["width"], info["height"]) == ("grin-sim", "test", 30,
                                                                                         320, 180)
    assert len(coco["images"]) == 30 and [im["id"] for im in coco["images"]] == list(range(30))
    ids = {im["id"] for im in coco["images"]}
    for a in coco["annotations"]:
        assert a["image_id"] in ids and a["category_id"] == 1 and len(a["polygon"]) >= 3
        assert len(a["segmentation"]) >= 1 and len(a["bbox"]) == 4
    for im in coco["images"]:
        for key in ("file_name", "depth_file", "road_file", "gt_file"):
            assert (exported / im[key]).is_file()
        assert np.asarray(im["intrinsics"]).shape == (3, 3) and np.asarray(im["camera_pose"]["R"]).shape == (3, 3)
        assert im["landmarks"] and "scenario" in im
    assert (exported / "README.md").read_text().startswith("# GRiN-Sim test split")
    assert not list(exported.parent.glob(".test.tmp-*"))


def test_resolver_round_trip_on_the_exported_file(exported):
    ds = D.load_dataset(exported, fields=())
    types = set()
    for i in range(len(ds)):
        rec = ds.record(i)
        rel, d = parse_instruction(rec["instruction"])
        assert d == Descriptor.from_dict(rec["descriptor"]) and rel == rec["relation"]
        assert sorted(matching_landmarks(d, rec["landmarks"])) == sorted(t["landmark_id"] for t in rec["targets"])
        n = len(rec["targets"])
        assert {"no-target": n == 0, "single-target": n == 1, "multi-target": n >= 2}[rec["type"]]
        types.add(rec["type"])
    assert types == {"no-target", "single-target", "multi-target"}


def test_loader_items_match_the_generator(exported):
    ds = D.load_dataset(exported)
    gen = SampleGenerator(CameraSpec(width=320, height=180))
    for i in (0, 1, 5, 17):
        item = ds[i]
        s = gen.sample("test", i, seed=7)
        assert item["id"] == s.id and item["instruction"] == s.instruction and item["type"] == s.type
        assert item["image"].dtype == np.uint8 and item["image"].shape == (180, 320, 3)
        assert np.array_equal(item["image"], s.rgb)
        assert np.array_equal(item["road"], s.road) and np.array_equal(item["gt_mask"], s.gt_mask)
        finite = np.isfinite(s.depth)
        assert np.array_equal(np.isfinite(item["depth"]), finite)
        near = finite & (s.depth < D.DEPTH_MAX_M)
        assert np.abs(item["depth"][near] - s.depth[near]).max() <= 0.0051
        assert (item["depth"][finite & ~near] == np.float32(D.DEPTH_MAX_M)).all()
        assert len(item["polygons"]) == len(s.polygons)
        assert all(p.dtype == np.float32 and p.shape[1] == 2 for p in item["polygons"])
    batch = D.collate([ds[0], ds[1]])
    assert batch["image"].shape == (2, 180, 320, 3) and isinstance(batch["polygons"], list)
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_in_memory_split_has_the_same_interface_and_records(exported):
    mem = D.InMemorySplit("test", 30, seed=7, resolution=RES)
    ds = D.load_dataset(exported)
    assert len(mem) == len(ds) == 30
    a, b = mem[3], ds[3]
    assert set(a) == set(b)
    assert np.array_equal(a["image"], b["image"]) and a["annotation"] == b["annotation"]
    assert D.dataset_stats(mem) == D.dataset_stats(exported)


def test_byte_identical_annotations_for_the_same_arguments(tmp_path, exported):
    out1, out2 = tmp_path / "a", tmp_path / "b"
    D.export_dataset(out1, "test", 30, seed=7, resolution=RES, workers=2)
    assert sha(out1 / "annotations.json") == sha(exported / "annotations.json")
    assert sha(out1 / "images" / "test-000004.png") == sha(exported / "images" / "test-000004.png")
    D.export_dataset(out2, "test", 30, seed=8, resolution=RES)
    assert sha(out2 / "annotations.json") != sha(exported / "annotations.json")


def test_splits_are_disjoint(tmp_path):
    key = lambda r: (r["instruction"], json.dumps(r["landmarks"], sort_keys=True))
    recs = {split: D.InMemorySplit(split, 8, seed=0, resolution=RES).records() for split in
            ("train", "val", "test", "test-paraphrase")}
    for a in recs:
        for b in recs:
            if a < b:
                assert not {key(r) for r in recs[a]} & {key(r) for r in recs[b]}


def test_stats_cli(exported, capsys):
    assert main(["dataset", "stats", str(exported), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    recs = D.load_dataset(exported, fields=()).records()
    words = [w for r in recs for w in D.words(r["instruction"])]
    assert st["n_samples"] == 30 and st["total_words"] == len(words)
    assert st["vocabulary_size"] == len(set(words))
    assert st["avg_instruction_length"] == round(len(words) / 30, 2)
    assert sum(st["types"].values()) == 30 and sum(st["relations"].values()) == 30
    assert sum(st["target_landmark_distance_m"].values()) == st["n_target_regions"]
    assert main(["dataset", "stats", str(exported)]) == 0
    assert "vocabulary size" in capsys.readouterr().out


@pytest.mark.parametrize("args, text", [
    (["--split", "holdout"], "invalid choice: 'holdout'"),
    (["--split", "test", "--n", "0"], "--n 0: must be a positive integer"),
    (["--split", "test", "--n", "-3"], "--n -3"),
    (["--split", "test", "--mix", "no-target=0.5,single-target=0.4"], "sum to 0.9"),
    (["--split", "test", "--mix", "bogus=1"], "unknown sample type"),
    (["--split", "test", "--resolution", "640by360"], "--resolution"),
    (["--split", "test", "--workers", "0"], "--workers 0"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, args, text):
    out = tmp_path / "out"
    argv = ["dataset", *args] + ([] if "--n" in args else ["--n", "2"]) + ["--out", str(out), "--quiet"]
    assert run(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0], err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_output_directory_errors(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["dataset", "--split", "val", "--n", "2", "--out", str(blocker / "ds"), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    assert main(["dataset", "--split", "val", "--n", "2", "--out", str(full), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--overwrite" in err[0]
    # --overwrite never deletes a directory that is not a dataset
    assert main(["dataset", "--split", "val", "--n", "2", "--out", str(full), "--overwrite", "--quiet"]) == 2
    assert (full / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "full"]


def test_overwrite_replaces_a_dataset(tmp_path):
    out = tmp_path / "ds"
    D.export_dataset(out, "val", 2, resolution=RES)
    with pytest.raises(D.DatasetError, match="--overwrite"):
        D.export_dataset(out, "val", 3, resolution=RES)
    D.export_dataset(out, "val", 3, resolution=RES, overwrite=True)
    assert len(D.load_dataset(out, fields=())) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_nothing_half_written_on_failure(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = D._write_sample

    def flaky(root, s):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(root, s)

    monkeypatch.setattr(D, "_write_sample", flaky)
    with pytest.raises(KeyboardInterrupt):
        D.export_dataset(tmp_path / "ds", "train", 6, resolution=RES)
    assert list(tmp_path.iterdir()) == []


def test_unknown_stats_dir_and_action(tmp_path, capsys):
    assert main(["dataset", "stats", str(tmp_path)]) == 2
    assert "annotations.json" in capsys.readouterr().err
    assert main(["dataset", "frobnicate", str(tmp_path)]) == 2


def test_bench_dataset_reports_samples_per_s(capsys):
    assert main(["bench", "dataset", "--n", "4", "--resolution", RES, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["samples_per_s"] > 0 and res["n"] == 4 and res["workers"] == 1


def test_depth_codec_round_trip():
    d = np.array([[0.5, 12.345, np.inf], [399.99, 1e-3, 900.0]], np.float32)
    back = D.decode_depth_cm(D.encode_depth_cm(d))
    assert np.isinf(back[0, 2]) and abs(back[0, 1] - 12.35) < 1e-4 and abs(back[1, 0] - 399.99) < 1e-3
    assert back[1, 1] == np.float32(0.01)    # tiny depths clamp to 1 cm, never to the sky code
    assert back[1, 2] == np.float32(655.35)  # far terrain saturates, stays finite
    ok, buf = cv2.imencode(".png", D.encode_depth_cm(d))
    assert np.array_equal(cv2.imdecode(buf, cv2.IMREAD_UNCHANGED), D.encode_depth_cm(d))


def test_exported_scenarios_drive_the_same_scene_in_the_gym_env(exported):
    from envs.config import from_dict
    from envs.gym_env import GroundingDriveEnv
    from envs.spec import ScenarioSpec
    coco = json.loads((exported / "annotations.json").read_text())
    for im in coco["images"][:3]:
        spec = from_dict(ScenarioSpec, im["scenario"], "scenario")
        env = GroundingDriveEnv(family=spec.family, camera=spec.camera)
        try:
            obs, info = env.reset(options={"scenario": spec})
        finally:
            env.close()
        assert obs["instruction"] == im["instruction"] and info["frame_type"] == im["type"]


def test_two_worker_export_survives_a_parent_that_used_opencv_threads(tmp_path):
    """A fork after a parallel OpenCV call used to deadlock the workers' first cv2 call."""
    import subprocess
    import sys
    code = ("import cv2, numpy as np, sim_eval.dataset as D\n"
            "cv2.setNumThreads(2); cv2.cvtColor(np.zeros((720, 1280, 3), np.uint8), cv2.COLOR_BGR2RGB)\n"
            f"D.export_dataset({str(tmp_path / 'x')!r}, 'test', 8, seed=1, resolution=(160, 90), workers=2)\n")
    res = subprocess.run([sys.executable, "-c", code], timeout=120, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-500:]
    assert (tmp_path / "x" / "annotations.json").is_file()
