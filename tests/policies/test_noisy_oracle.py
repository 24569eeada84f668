"""The noisy-oracle family: seeded, deterministic, and degrading as its noise grows."""
import numpy as np
import pytest

from envs.spec import CameraSpec
from policies.base import GroundTruth, Observation
from policies.noisy_oracle import NoisyOraclePolicy, morph_polygons
from policies.registry import PolicyError, make_policy
from sim_eval.metrics import mask_iou, rasterize_polygons

CAM = CameraSpec(width=320, height=180)
BOX = np.array([[100.0, 100.0], [220.0, 100.0], [220.0, 150.0], [100.0, 150.0]])


def obs(i, exists=True):
    gt = GroundTruth(exists, (BOX,) if exists else (), None, "single-target" if exists else "no-target")
    return Observation("park there", np.zeros((180, 320, 3), np.uint8), CAM, ground_truth=gt, sample_id=f"ep@{i}")


def mean_iou(policy, n=40):
    gt, _ = rasterize_polygons([BOX], 180, 320)
    out = []
    for i in range(n):
        p = policy.predict(obs(i))
        m, _ = rasterize_polygons(p.polygons, 180, 320)
        out.append(mask_iou(m, gt)[0] if p.exists else 0.0)
    return float(np.mean(out))


def test_deterministic_per_sample_id_and_seed():
    a = [make_policy("noisy-oracle", jitter_px=4.0, flip_p=0.3).predict(obs(i)) for i in range(10)]
    b = [make_policy("noisy-oracle", jitter_px=4.0, flip_p=0.3).predict(obs(i)) for i in reversed(range(10))][::-1]
    assert [x.exist_prob for x in a] == [x.exist_prob for x in b]
    assert all(np.array_equal(p, q) for x, y in zip(a, b) for p, q in zip(x.polygons, y.polygons))
    c = [make_policy("noisy-oracle", jitter_px=4.0, seed=1).predict(obs(i)) for i in range(10)]
    assert not all(np.array_equal(x.polygons[0], y.polygons[0]) for x, y in zip(a, c) if x.polygons and y.polygons)


def test_iou_degrades_with_jitter():
    ious = [mean_iou(NoisyOraclePolicy(jitter_px=j)) for j in (0.0, 4.0, 16.0)]
    assert ious[0] == pytest.approx(1.0)
    assert ious[0] > ious[1] > ious[2]


def test_drop_and_flip_rates_and_false_positives():
    n = 400
    dropped = sum(not NoisyOraclePolicy(drop_p=0.25).predict(obs(i)).exists for i in range(n)) / n
    assert 0.18 < dropped < 0.32
    flipped_absent = sum(NoisyOraclePolicy(flip_p=0.25).predict(obs(i, False)).exists for i in range(n)) / n
    assert 0.18 < flipped_absent < 0.32
    assert all(NoisyOraclePolicy(fp_region=20.0).predict(obs(i, False)).exists for i in range(20))
    assert not any(NoisyOraclePolicy().predict(obs(i, False)).exists for i in range(20))


def test_dilation_grows_and_erosion_shrinks_the_region():
    area = lambda ps: rasterize_polygons(ps, 180, 320)[0].sum()  # noqa: E731
    assert area(morph_polygons([BOX], 180, 320, 5)) > area([BOX]) > area(morph_polygons([BOX], 180, 320, -5))
    assert morph_polygons([BOX], 180, 320, -40) == []          # eroded away: an absent answer
    assert not NoisyOraclePolicy(dilate_px=-40).predict(obs(0)).exists


def test_options_are_declared_and_checked():
    with pytest.raises(PolicyError, match="flip_p"):
        make_policy("noisy-oracle", flip_p=1.5)
    with pytest.raises(PolicyError, match="unknown option"):
        make_policy("noisy-oracle", blur=2)
    assert make_policy("noisy-oracle").requirements.ground_truth


def test_the_cli_takes_comma_separated_options():
    from sim_eval.cli.common import key_values
    assert key_values(["jitter_px=4,flip_p=0.1", "seed=3"], "--policy-opt") == \
        {"jitter_px": 4, "flip_p": 0.1, "seed": 3}
