import numpy as np
import pytest

from envs.camera import Camera
from envs.spec import CameraSpec


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
@pytest.mark.parametrize("pitch", [0.0, 2.0, 10.0])
def test_project_backproject_ground_round_trip(heading, pitch):
    cam = Camera(CameraSpec(width=800, height=450, pitch_deg=pitch))
    pose = cam.pose(3.0, -1.0, heading)
    rng = np.random.default_rng(0)
    fwd = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-np.sin(heading), np.cos(heading)])
    d = rng.uniform(5, 60, 50)
    lat = rng.uniform(-8, 8, 50)
    pts = pose.C[:2] + d[:, None] * fwd + lat[:, None] * left
    uv, z = cam.project_ground(pose, pts)
    assert np.isfinite(uv).all() and (z > 0).all()
    back = cam.backproject_ground(pose, uv)
    np.testing.assert_allclose(back, pts, atol=1e-6)


def test_depth_backprojection_round_trip():
    cam = Camera()
    pose = cam.pose(0, 0, 0.3)
    pts = np.array([[20.0, 3.0, -1.0], [8.0, -2.0, -0.2], [40.0, 1.0, -3.0]])
    uv, z = cam.project(pose, pts)
    np.testing.assert_allclose(cam.backproject_depth(pose, uv, z), pts, atol=1e-9)


def test_right_is_right_and_behind_is_nan():
    cam = Camera()
    pose = cam.pose(0, 0, 0)
    uv, _ = cam.project(pose, np.array([[20.0, 3.0, 0.0], [20.0, -3.0, 0.0], [-5.0, 0.0, 0.0]]))
    assert uv[0, 0] > cam.K.cx > uv[1, 0]
    assert np.isnan(uv[2]).all()


def test_pixels_above_horizon_have_no_ground():
    cam = Camera(CameraSpec(pitch_deg=0.0))
    pose = cam.pose(0, 0, 0)
    g = cam.backproject_ground(pose, np.array([[800.0, 100.0], [800.0, 800.0]]))
    assert np.isnan(g[0]).all() and np.isfinite(g[1]).all()
