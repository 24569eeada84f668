"""The export's COCO annotations as the field's tools read them (pycocotools):
exact masks, areas and boxes; `sim-eval dataset check`; the export's self-check."""
import contextlib
import io
import json
import shutil
import sys

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from envs import samples as S
from envs import coco_masks as M
from sim_eval import dataset as D
from sim_eval.cli import main

RES = "320x180"


def coco_of(path) -> COCO:
    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(path))


def pycoco_decode(segm, h: int, w: int) -> np.ndarray:
    """What pycocotools' annToMask does with one annotation's segmentation."""
    if isinstance(segm, list):
        rle = mask_utils.merge(mask_utils.frPyObjects(segm, h, w))
    elif isinstance(segm["counts"], list):
        rle = mask_utils.frPyObjects(segm, h, w)
    else:
        rle = {"size": segm["size"], "counts": segm["counts"].encode("ascii")}
    return mask_utils.decode(rle).astype(bool)


# ---------------------------------------------------------------------------
# hand-built pixel sets
# ---------------------------------------------------------------------------

def _shape(name: str) -> np.ndarray:
    m = np.zeros((12, 16), dtype=bool)
    if name == "hole":
        m[2:9, 3:10] = True
        m[4:6, 5:7] = False
    elif name == "two_pieces":
        m[1:4, 1:5] = True
        m[7:11, 9:14] = True
    elif name == "one_pixel":
        m[5, 7] = True
    elif name == "one_pixel_sliver":
        m[3, 2:14] = True
        m[4:10, 8] = True                       # an L of 1-px-wide strokes
    elif name == "touching_every_border":
        m[0, :] = True
        m[:, 0] = True
        m[-1, :] = True
        m[6:, -1] = True                        # the background inside reaches the right border
    elif name == "full_image":
        m[:] = True
    elif name == "diagonal_pinch":
        m[2:5, 2:5] = True
        m[5:8, 5:8] = True                      # touches the first square at one corner only
    elif name == "ring_with_diagonal_gap":
        m[2:9, 2:9] = True
        m[3:8, 3:8] = False
        m[2, 2] = False                         # inside meets outside only across a corner
        m[3, 3] = True
        m[2, 3] = m[3, 2] = False
    elif name == "staircase":
        for r in range(12):
            m[r, : 1 + r] = True
    return m


SHAPES = {  # name: (RLE?, polygon pieces)
    "hole": (True, None), "two_pieces": (False, 2), "one_pixel": (False, 1), "one_pixel_sliver": (False, 1),
    "touching_every_border": (False, 1), "full_image": (False, 1), "diagonal_pinch": (False, 2),
    "ring_with_diagonal_gap": (False, 2), "staircase": (False, 1),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_hand_built_pixel_sets_reload_exactly_in_pycocotools(name):
    m = _shape(name)
    h, w = m.shape
    segm = M.encode_segmentation(m)
    is_rle, pieces = SHAPES[name]
    assert isinstance(segm, dict) == is_rle
    if not is_rle:
        assert len(segm) == pieces
        assert all(float(v).is_integer() for p in segm for v in p)           # pixel corners
        assert all(M.signed_area(np.reshape(p, (-1, 2))) > 0 for p in segm)  # clockwise on screen
    # what users' loaders get, through a real COCO object
    ann = {"id": 1, "image_id": 1, "category_id": 1, "iscrowd": 0, "segmentation": segm,
           "area": int(m.sum()), "bbox": M.mask_box(m)}
    ds = {"images": [{"id": 1, "width": w, "height": h}], "annotations": [ann],
          "categories": [{"id": 1, "name": "x"}]}
    coco = COCO()
    coco.dataset = ds
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    got = coco.annToMask(coco.loadAnns(1)[0]).astype(bool)
    assert np.array_equal(got, m)
    rle = coco.annToRLE(coco.loadAnns(1)[0])
    assert int(mask_utils.area(rle)) == ann["area"] == int(m.sum())
    assert [int(v) for v in mask_utils.toBbox(rle)] == ann["bbox"]
    assert np.array_equal(M.decode_segmentation(segm, h, w), m)     # sim-eval's own decoder agrees


def test_hole_as_polygons_would_not_be_exact():
    """Why holes go to RLE: COCO unions an annotation's polygons, so outer and
    hole outlines together fill the hole."""
    m = _shape("hole")
    loops = M.boundary_loops(m)
    assert sorted(M.signed_area(p) > 0 for p in loops) == [False, True]
    filled = pycoco_decode([[int(v) for v in p.ravel()] for p in loops], *m.shape)
    assert filled.sum() > m.sum() and np.array_equal(filled & m, m)


def test_pixel_centre_polygons_are_eroded_by_pycocotools():
    """The old encoding (outline through boundary pixel centres) loses about half
    a pixel all round: a 10 x 4 block comes back as 9 x 3."""
    m = np.zeros((10, 20), dtype=bool)
    m[3:7, 5:15] = True
    centre = [5.5, 3.5, 14.5, 3.5, 14.5, 6.5, 5.5, 6.5]
    assert pycoco_decode([centre], 10, 20).sum() == 27
    assert np.array_equal(pycoco_decode(M.encode_segmentation(m), 10, 20), m)


def test_random_pixel_sets_round_trip_and_rle_strings_match_pycocotools():
    rng = np.random.default_rng(24)
    kinds = set()
    for _ in range(300):
        h, w = (int(v) for v in rng.integers(1, 30, 2))
        m = rng.random((h, w)) < rng.uniform(0.05, 0.95)
        if rng.random() < 0.5:   # smoother blobs as well as noise
            m = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.5) > 0.5
        segm = M.encode_segmentation(m)
        kinds.add(type(segm).__name__)
        if m.any() or isinstance(segm, dict):
            assert np.array_equal(pycoco_decode(segm, h, w), m)
        assert np.array_equal(M.decode_segmentation(segm, h, w), m)
        ref = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        assert M.encode_rle(m) == {"size": [h, w], "counts": ref["counts"].decode("ascii")}
        assert np.array_equal(M.decode_rle({"size": [h, w], "counts": M.rle_counts(m)}), m)
    assert kinds == {"list", "dict"}


def test_decoders_reject_malformed_rle():
    with pytest.raises(ValueError, match="sum to"):
        M.decode_rle({"size": [4, 4], "counts": [3, 2]})
    with pytest.raises(ValueError, match="outside"):
        M.string_to_counts("0~")
    with pytest.raises(ValueError, match="not the image"):
        M.decode_segmentation({"size": [5, 4], "counts": "0"}, 4, 4)


# ---------------------------------------------------------------------------
# small exports of every split and family
# ---------------------------------------------------------------------------

EXPORTS = [("train", None), ("val", None), ("test", None), ("test-paraphrase", None),
           ("val", "curbside"), ("val", "parking")]


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    root = tmp_path_factory.mktemp("coco")
    out = {}
    for split, family in EXPORTS:
        d = root / f"{split}-{family or 'mix'}"
        summary = D.export_dataset(d, split, 6, seed=3, resolution=RES,
                                   family_mix={family: 1.0} if family else None)
        assert summary["check"]["problems"] == 0
        out[(split, family)] = d
    return out


@pytest.mark.parametrize("split, family", EXPORTS)
def test_pycocotools_reproduces_every_annotation_of_an_export(exports, split, family):
    root = exports[(split, family)]
    coco = coco_of(root / "annotations.json")
    ds = D.load_dataset(root, fields=("gt_mask",))
    n_ann = 0
    for i, img in enumerate(coco.loadImgs(coco.getImgIds())):
        if family:
            assert img["family"] == family
        gt = cv2.imread(str(root / img["gt_file"]), cv2.IMREAD_UNCHANGED) > 0
        union = np.zeros_like(gt)
        anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
        for a in anns:
            m = coco.annToMask(a).astype(bool)
            assert a["area"] == int(m.sum()) > 0
            assert a["bbox"] == [int(v) for v in mask_utils.toBbox(coco.annToRLE(a))] == M.mask_box(m)
            assert not (m & ~gt).any()
            if len(anns) == 1:
                assert (m & gt).sum() / (m | gt).sum() == 1.0
            union |= m
        assert np.array_equal(union, gt)
        assert np.array_equal(ds[i]["gt_mask"], union)      # sim-eval's loader (PNG) agrees with COCO
        n_ann += len(anns)
    assert n_ann >= 3


def test_cocoeval_of_the_ground_truth_against_itself_gives_ap_1(exports):
    """Detections: each single-target image's gt PNG (encoded by pycocotools), and
    the ground truth's own segmentation elsewhere; every IoU must be 1."""
    root = exports[("val", None)]
    gt = coco_of(root / "annotations.json")
    dets = []
    for img in gt.loadImgs(gt.getImgIds()):
        anns = gt.loadAnns(gt.getAnnIds(imgIds=img["id"]))
        for a in anns:
            segm = gt.annToRLE(a)         # loadRes takes compressed RLE only
            if len(anns) == 1:
                png = cv2.imread(str(root / img["gt_file"]), cv2.IMREAD_UNCHANGED) > 0
                segm = mask_utils.encode(np.asfortranarray(png.astype(np.uint8)))
            dets.append({"image_id": img["id"], "category_id": 1, "segmentation": segm, "score": 1.0})
    assert len(dets) >= 3
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(dets)
        ev = COCOeval(gt, dt, "segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    assert ev.stats[0] == pytest.approx(1.0) and ev.stats[1] == pytest.approx(1.0)


def test_in_memory_records_carry_the_same_exact_segmentation(exports):
    mem = D.InMemorySplit("val", 6, seed=3, resolution=RES)
    ds = D.load_dataset(exports[("val", None)], fields=("gt_mask",))
    for i in range(6):
        item = mem[i]
        assert item["annotation"] == ds.record(i)
        union = np.zeros_like(item["gt_mask"])
        for t in item["annotation"]["targets"]:
            union |= pycoco_decode(t["segmentation"], *item["gt_mask"].shape)
        assert np.array_equal(union, item["gt_mask"])


# ---------------------------------------------------------------------------
# sim-eval dataset check
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("decoder", ["auto", "pycocotools", "sim-eval"])
def test_check_cli_passes_a_clean_export(exports, capsys, decoder):
    assert main(["dataset", "check", str(exports[("test", None)]), "--decoder", decoder]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("ok: 6 images")
    assert ("decoded by sim-eval" in out[0]) == (decoder == "sim-eval")


def _corrupt(src, dst, edit) -> None:
    shutil.copytree(src, dst)
    coco = json.loads((dst / "annotations.json").read_text())
    edit(coco, dst)
    (dst / "annotations.json").write_text(json.dumps(coco))


def _pixel_centre_outline(a):
    """The pre-v2 encoding: the outline through the boundary pixels' centres."""
    x, y, w, h = a["bbox"]
    return [[x + 0.5, y + 0.5, x + w - 0.5, y + 0.5, x + w - 0.5, y + h - 0.5, x + 0.5, y + h - 0.5]]


CORRUPTIONS = {
    "area": (lambda c, d: c["annotations"][0].update(area=c["annotations"][0]["area"] + 1),
             "area {} but its segmentation covers"),
    "bbox": (lambda c, d: c["annotations"][0]["bbox"].__setitem__(0, c["annotations"][0]["bbox"][0] + 2),
             "bbox ["),
    "eroded": (lambda c, d: c["annotations"][0].update(segmentation=_pixel_centre_outline(c["annotations"][0])),
               "IoU 0."),
    "rle_size": (lambda c, d: c["annotations"][0].update(segmentation={"size": [3, 3], "counts": "9"}),
                 "segmentation does not decode"),
    "missing_png": (lambda c, d: (d / c["images"][0]["gt_file"]).unlink(), "missing or unreadable"),
}


@pytest.mark.parametrize("decoder", ["pycocotools", "sim-eval"])
@pytest.mark.parametrize("what", sorted(CORRUPTIONS))
def test_check_cli_reports_each_problem_and_exits_2(exports, tmp_path, capsys, decoder, what):
    edit, text = CORRUPTIONS[what]
    src = exports[("val", None)]
    first = json.loads((src / "annotations.json").read_text())["annotations"][0]
    dst = tmp_path / "bad"
    _corrupt(src, dst, edit)
    assert main(["dataset", "check", str(dst), "--decoder", decoder]) == 2
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("FAILED: ") and len(lines) >= 2
    assert any(text.format(first["area"] + 1) in line for line in lines[:-1]), lines


def test_check_without_pycocotools_falls_back_or_says_how_to_install(exports, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pycocotools", None)
    monkeypatch.setitem(sys.modules, "pycocotools.coco", None)
    root = str(exports[("val", None)])
    assert main(["dataset", "check", root]) == 0
    assert "decoded by sim-eval" in capsys.readouterr().out
    assert main(["dataset", "check", root, "--decoder", "pycocotools"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install pycocotools" in err[0]


def test_check_of_a_non_dataset_is_a_one_line_error(tmp_path, capsys):
    assert main(["dataset", "check", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no annotations.json" in err[0]


def test_export_refuses_to_publish_when_its_self_check_fails(tmp_path, monkeypatch):
    def eroded(mask):
        segm = M.encode_segmentation(mask)
        return _pixel_centre_outline({"bbox": M.mask_box(mask)}) if isinstance(segm, list) else segm
    monkeypatch.setattr(S, "encode_segmentation", eroded)
    out = tmp_path / "out"
    with pytest.raises(D.DatasetError, match="self-check failed"):
        D.export_dataset(out, "val", 6, seed=3, resolution=RES)
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_export_self_check_is_fast(exports):
    from sim_eval.coco_check import check_export
    res = check_export(exports[("val", None)], decoder="sim-eval")
    assert res.ok and res.annotations >= 3 and res.min_iou == 1.0 and res.max_bbox_diff_px == 0.0
    assert res.ms_per_image < 50     # a few ms on a slow machine; generation costs far more


def test_export_readme_says_which_field_is_a_pixel_set(exports):
    text = (exports[("val", None)] / "README.md").read_text()
    assert "(format grin-sim v2)" in text
    assert "traced along pixel boundaries" in text and "compressed COCO RLE" in text
    assert "amodal_polygon         geometry, not a pixel set" in text and "not the pixel set" in text
    assert "sim-eval dataset check DIR" in text


def test_loader_reads_v1_and_v2_exports_and_refuses_others(exports, tmp_path):
    for version, ok in ((1, True), (2, True), (3, False)):
        dst = tmp_path / f"v{version}"
        _corrupt(exports[("val", None)], dst, lambda c, d: c["info"].update(format_version=version))
        if ok:
            assert len(D.load_dataset(dst, fields=("gt_mask",))) == 6
        else:
            with pytest.raises(D.DatasetError, match="v3"):
                D.load_dataset(dst)
