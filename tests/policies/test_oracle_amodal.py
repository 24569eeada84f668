import numpy as np

from envs.spec import CameraSpec
from policies.base import GroundTruth, Observation
from policies.baselines import OracleAmodalPolicy
from policies.registry import default_registry, make_policy


def test_oracle_amodal_answers_the_amodal_polygons():
    amodal = (np.array([[0, 0], [10, 0], [10, 10.0]]),)
    gt = GroundTruth(False, (), None, "no-target", amodal)
    pred = OracleAmodalPolicy().predict(Observation("x", None, CameraSpec(), ground_truth=gt))
    assert pred.exists and len(pred.polygons) == 1 and np.allclose(pred.polygons[0], amodal[0])
    gt_none = GroundTruth(False, (), None, "no-target", ())
    assert not OracleAmodalPolicy().predict(Observation("x", None, CameraSpec(), ground_truth=gt_none)).exists
    assert make_policy("oracle-amodal").requirements.ground_truth


def test_oracle_amodal_is_registered_as_reading_ground_truth():
    entry = default_registry().entry("oracle-amodal")
    assert entry.reads_ground_truth and entry.options == ()
