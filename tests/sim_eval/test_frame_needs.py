"""What the closed loop renders: depth and road only on the rows read
(OpenCV's INTER_NEAREST rows, the controller's), RGB on every row."""
import cv2
import numpy as np

from envs.config import from_dict
from envs.spec import CameraSpec
from policies.base import Requirements
from policies.controller import ControllerConfig, GoalController
from policies.ground_geometry import obstacle_rows
from sim_eval.frame_needs import loop_needs, nearest_rows


def test_nearest_rows_are_opencvs():
    for (H, W, h, w) in ((900, 1600, 360, 640), (180, 320, 360, 640), (226, 400, 100, 170)):
        img = np.arange(H * W, dtype=np.float32).reshape(H, W)
        used = np.unique(cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST).astype(np.int64) // W)
        assert np.array_equal(np.flatnonzero(nearest_rows(H, W, h, w)), used)


def _ctrl(cam):
    return GoalController(cam, ControllerConfig(), 0.2)


def test_loop_needs_read_rows():
    cam = from_dict(CameraSpec, {"width": 1600, "height": 900})
    ctrl = _ctrl(cam)
    ctrl_rows = obstacle_rows(ctrl.camera, 900, 1600)
    gennav = Requirements(rgb=True, depth=True, road=True, resolution=(640, 360))
    n = loop_needs(gennav, ctrl, 900, 1600)
    assert n.rows is None and n.rgb
    assert np.array_equal(n.read_rows, np.maximum(ctrl_rows != 0, nearest_rows(900, 1600, 360, 640)))
    assert 360 <= n.read_rows.sum() < 900
    rgb_only = loop_needs(Requirements(rgb=True, resolution=(640, 360)), ctrl, 900, 1600)
    assert np.array_equal(rgb_only.read_rows, ctrl_rows != 0)
    assert loop_needs(gennav, ctrl, 900, 1600, whole_buffers=True).read_rows is None     # stress
    assert loop_needs(Requirements(rgb=True, depth=True, resolution=(1600, 900)), ctrl, 900, 1600).read_rows is None
    assert loop_needs(Requirements(rgb=True, depth=True), ctrl, 900, 1600).read_rows is None
