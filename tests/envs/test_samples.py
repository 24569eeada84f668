import hashlib
import json
from collections import Counter

import numpy as np
import pytest

from envs import samples as S
from envs.families import get_family
from envs.instructions import (TEMPLATES, Descriptor, attribute_differences, landmark_facts, matching_landmarks,
                               parse_instruction, phrasing_vocabulary, template_pattern)
from envs.render import Renderer
from envs.sample_plans import NO_TARGET_KINDS
from envs.spec import CameraSpec

CAM = CameraSpec(width=320, height=180)


@pytest.fixture(scope="module")
def gen():
    return S.SampleGenerator(CAM)


@pytest.fixture(scope="module")
def train_samples(gen):
    return [gen.sample("train", i, seed=5) for i in range(90)]


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


@pytest.mark.parametrize("n", [100, 758, 1413, 5000])
@pytest.mark.parametrize("mix", [None, {"no-target": 0.5, "single-target": 0.5},
                                 {"no-target": 0.2, "single-target": 0.3, "multi-target": 0.5}])
def test_type_proportions_match_the_mix(n, mix):
    want = S.check_mix(mix)
    counts = Counter(S.sample_type(i, want) for i in range(n))
    for t, share in want.items():
        assert abs(counts.get(t, 0) - share * n) <= 3, (t, counts, n)


def test_generated_types_follow_the_mix(train_samples):
    got = Counter(s.type for s in train_samples)
    for t, share in S.DEFAULT_MIX.items():
        assert abs(got[t] - share * len(train_samples)) <= 3, got
    assert all(s.type == S.sample_type(s.index) for s in train_samples)


def test_bad_mix_and_split_are_rejected(gen):
    with pytest.raises(ValueError, match="sum to"):
        S.check_mix({"no-target": 0.5, "single-target": 0.4})
    with pytest.raises(ValueError, match="unknown sample type"):
        S.check_mix({"none": 1.0})
    with pytest.raises(ValueError, match="unknown split"):
        gen.sample("holdout", 0)


def _resolve(ann) -> list[str]:
    rel, d = parse_instruction(ann["instruction"])
    assert rel == ann["relation"]
    assert d == Descriptor.from_dict(ann["descriptor"])
    return matching_landmarks(d, ann["landmarks"])


def test_invariants_per_type(train_samples):
    seen = Counter()
    for s in train_samples:
        ann = s.annotation
        seen[s.type] += 1
        targets = ann["targets"]
        matched = _resolve(ann)
        assert sorted(matched) == sorted(t["landmark_id"] for t in targets), ann["instruction"]
        assert [t.landmark for t in s.scenario.targets] == [t["landmark_id"] for t in targets]
        if s.type == "no-target":
            assert targets == [] and matched == [] and not s.gt_mask.any()
            assert ann["no_target_kind"] in NO_TARGET_KINDS
        else:
            assert ann["no_target_kind"] is None
            assert len(s.polygons) == len(targets) >= (2 if s.type == "multi-target" else 1)
            if s.type == "single-target":
                assert len(targets) == 1
            assert s.gt_mask.any()
            for t in targets:
                assert len(t["polygon"]) >= 3 and t["area"] >= 0.001 * CAM.width * CAM.height
                row = next(r for r in ann["landmarks"] if r["id"] == t["landmark_id"])
                assert row["target"] and row["in_view"] and row["fraction_in_image"] >= 0.5
        assert s.rgb.shape == (CAM.height, CAM.width, 3) and s.depth.dtype == np.float32
    assert set(seen) == {"no-target", "single-target", "multi-target"}


def test_no_target_kinds_and_hard_negatives(train_samples):
    none = [s for s in train_samples if s.type == "no-target"]
    kinds = Counter(s.annotation["no_target_kind"] for s in none)
    assert {"absent_color", "absent_category", "wrong_side"} <= set(kinds)
    for s in none:
        ann = s.annotation
        d = Descriptor.from_dict(ann["descriptor"])
        facts = [landmark_facts(r) for r in ann["landmarks"]]
        cats = {f.category for f in facts}
        kind = ann["no_target_kind"]
        if kind == "absent_category":
            assert d.category not in cats
        elif kind in ("absent_color", "wrong_side"):
            assert d.category in cats      # existence is not decided by the category alone
    # distractors: an in-view landmark one attribute away from the descriptor
    share = np.mean([s.annotation["distractor"] for s in train_samples])
    same_cat = np.mean([bool(set(s.annotation["distractor_attributes"]) - {"category"}) for s in train_samples])
    assert share >= 0.6 and same_cat >= 0.35, (share, same_cat)
    for s in train_samples:
        ann = s.annotation
        d = Descriptor.from_dict(ann["descriptor"])
        for lid in ann["distractor_ids"]:
            row = next(r for r in ann["landmarks"] if r["id"] == lid)
            assert row["in_view"] and len(attribute_differences(d, landmark_facts(row))) == 1


def test_the_frame_ground_truth_matches_the_official_scene_path(train_samples):
    """The exported scenario builds with build_scene (the validating path) and
    renders to the same ground truth."""
    r = Renderer(CAM)
    for s in train_samples[:25]:
        spec = s.scenario
        scene = get_family(spec.family).build_scene(spec, "scenario")
        frame = r.render(scene, scene.ego_start)
        assert frame.frame_type == s.type
        assert np.array_equal(frame.rgb, s.rgb) and np.array_equal(frame.gt_mask, s.gt_mask)
        assert np.array_equal(frame.depth, s.depth) and np.array_equal(frame.road, s.road)


def test_determinism_and_disjoint_splits():
    g1, g2 = S.SampleGenerator(CAM), S.SampleGenerator(CAM)
    a = [g1.sample("test", i, seed=0).annotation for i in range(6)]
    b = [g2.sample("test", i, seed=0).annotation for i in reversed(range(6))][::-1]  # order does not matter
    assert _hash(a) == _hash(b)
    c = [g1.sample("test", i, seed=1).annotation for i in range(6)]
    d = [g1.sample("val", i, seed=0).annotation for i in range(6)]
    key = lambda ann: (ann["instruction"], json.dumps(ann["landmarks"], sort_keys=True))
    assert not {key(x) for x in a} & {key(x) for x in c}
    assert not {key(x) for x in a} & {key(x) for x in d}
    assert all(x["sample_id"].startswith("test-") for x in a)


def test_generate_split_keeps_order_with_two_workers():
    one = list(S.generate_split("val", 6, seed=3, camera=CAM, workers=1))
    two = list(S.generate_split("val", 6, seed=3, camera=CAM, workers=2))
    assert [s.index for s in two] == list(range(6))
    assert _hash([s.annotation for s in one]) == _hash([s.annotation for s in two])
    assert all(np.array_equal(x.rgb, y.rgb) for x, y in zip(one, two))


def test_paraphrase_split_shares_no_template_or_synonym_with_train(gen, train_samples):
    para = [gen.sample("test-paraphrase", i, seed=5) for i in range(40)]
    assert all(s.annotation["phrasing"] == "paraphrase" for s in para)
    assert not {s.annotation["template"] for s in para} & {s.annotation["template"] for s in train_samples}
    train_text = [s.instruction.lower() for s in train_samples]
    base = phrasing_vocabulary("base")
    for kind, phrases in phrasing_vocabulary("paraphrase").items():
        for p in phrases:
            if p in base.get(kind, ()):
                continue                         # colour names shared by both sets
            assert not any(f" {p} " in f" {t} ".replace(".", " ").replace(",", " ").replace("?", " ")
                           for t in train_text), (kind, p)
    for template in TEMPLATES["paraphrase"]:      # no train sentence fits a paraphrase template
        pat = template_pattern(template)
        assert not any(pat.match(s.instruction) for s in train_samples), template
    # the resolver reads the paraphrases too
    for s in para:
        assert sorted(_resolve(s.annotation)) == sorted(t["landmark_id"] for t in s.annotation["targets"])


def test_polygons_are_clockwise_from_the_top_left():
    p = S.clockwise_from_top_left(np.array([[0, 10], [10, 10], [10, 0], [0, 0]], float))
    assert p[0].tolist() == [0, 0] and p[1].tolist() == [10, 0]
