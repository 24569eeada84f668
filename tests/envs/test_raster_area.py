"""envs.raster_area.resize_area is byte for byte cv2.resize(INTER_AREA)."""
import cv2
import numpy as np
import pytest

from envs.config import from_dict
from envs.families import get_family
from envs import raster_area
from envs.raster_area import resize_area
from envs.render import Renderer
from envs.spec import ScenarioSpec
from sim_eval.bench import STANDARD_CURBSIDE


def _images(shape):
    rng = np.random.default_rng(3)
    yield rng.integers(0, 256, shape, dtype=np.uint8)
    for v in (0, 1, 127, 128, 254, 255):
        yield np.full(shape, v, np.uint8)
    stripes = rng.integers(0, 256, shape, dtype=np.uint8)
    stripes[:, ::2] = 255
    stripes[1::3] = 0
    yield stripes
    ramp = (np.add.outer(np.arange(shape[0]), 3 * np.arange(shape[1])) % 256).astype(np.uint8)
    yield np.ascontiguousarray(np.stack([ramp, ramp[::-1], 255 - ramp], axis=2))


@pytest.mark.parametrize("src, dst", [((1600, 900), (640, 360)), ((800, 450), (320, 180)), ((50, 30), (20, 12))])
def test_same_bytes_as_opencv_at_2_5(src, dst, monkeypatch):
    imgs = list(_images((src[1], src[0], 3)))
    refs = [cv2.resize(img, dst, interpolation=cv2.INTER_AREA) for img in imgs]
    monkeypatch.setattr(raster_area, "cv2", None)     # the kernel, not the fallback
    for img, ref in zip(imgs, refs):
        np.testing.assert_array_equal(resize_area(img, dst), ref)


def test_same_bytes_on_a_rendered_frame():
    spec = from_dict(ScenarioSpec, STANDARD_CURBSIDE)
    scene = get_family("curbside").build_scene(spec)
    rgb = Renderer(spec.camera).render(scene, scene.ego_start).rgb
    assert rgb.shape == (900, 1600, 3)
    ref = cv2.resize(rgb, (640, 360), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(resize_area(rgb, (640, 360)), ref)
    view = rgb[:, 100:1100]          # not contiguous: copied first
    ref = cv2.resize(view, (400, 360), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(resize_area(view, (400, 360)), ref)


@pytest.mark.parametrize("src, dst", [((1600, 900), (800, 450)), ((1600, 900), (640, 480)), ((320, 180), (640, 360))])
def test_other_shapes_fall_back_to_opencv(src, dst):
    img = next(_images((src[1], src[0], 3)))
    np.testing.assert_array_equal(resize_area(img, dst), cv2.resize(img, dst, interpolation=cv2.INTER_AREA))
    gray = img[:, :, 0].copy()
    np.testing.assert_array_equal(resize_area(gray, dst), cv2.resize(gray, dst, interpolation=cv2.INTER_AREA))
