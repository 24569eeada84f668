"""Sensor corruptions: monotone in severity, deterministic per seed, never touching GT."""
import numpy as np
import pytest

from envs.config import from_dict
from envs.families import get_family
from envs.render import Renderer
from envs.spec import CameraSpec, ScenarioSpec
from sim_eval.bench import STANDARD_CURBSIDE
from sim_eval.stress import corruptions as C
from sim_eval.stress.apply import Motion, Stressor
from sim_eval.stress.conditions import FRAME, PIXEL, SENSOR, Condition, Stress


@pytest.fixture(scope="module")
def frame():
    spec = from_dict(ScenarioSpec, STANDARD_CURBSIDE)
    scene = get_family("curbside").build_scene(spec)
    return Renderer(from_dict(CameraSpec, {"width": 640, "height": 360})).render(scene, tuple(scene.ego_start), [])


def _stress(name, sev):
    return Stress((Condition(name, sev),))


def _sequence(rgb, n):
    """A moving sequence: the reference frame shifted a few pixels per step."""
    return [np.roll(rgb, 3 * k, axis=1) for k in range(n)]


def _mean_psnr(name, sev, rgb, steps=60):
    st = Stressor(_stress(name, sev), "episode-1")
    seq = _sequence(rgb, steps)
    mse = np.mean([np.mean((st.frame(f, k).astype(float) - f.astype(float)) ** 2) for k, f in enumerate(seq)])
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


@pytest.mark.parametrize("name", PIXEL)
def test_pixel_corruption_psnr_decreases_with_severity(frame, name):
    rgb = frame.rgb.copy()
    values = [C.psnr(rgb, Stressor(_stress(name, s), "s-1").frame(rgb, 0)) for s in range(1, 6)]
    assert all(np.isfinite(values)), values                    # every severity changes the image
    assert all(a > b for a, b in zip(values, values[1:])), f"{name}: PSNR {values}"


@pytest.mark.parametrize("name", FRAME)
def test_frame_corruption_mean_psnr_decreases_with_severity(frame, name):
    """Whole-frame conditions hit a share of the frames: over a sequence, more at each severity."""
    rgb = frame.rgb.copy()
    values = [_mean_psnr(name, s, rgb) for s in range(1, 6)]
    assert all(np.isfinite(values)), values
    assert all(a > b for a, b in zip(values, values[1:])), f"{name}: PSNR {values}"


@pytest.mark.parametrize("name", SENSOR)
def test_same_seed_same_frames_and_gt_untouched(frame, name):
    rgb = frame.rgb.copy()
    gt, depth, road = frame.gt_mask.copy(), frame.depth.copy(), frame.road.copy()
    seq = _sequence(rgb, 6)
    originals = [f.copy() for f in seq]
    runs = []
    for _ in range(2):
        st = Stressor(_stress(name, 4), "episode-7")
        runs.append([st.frame(f, k, Motion(9.0, 0.2)) for k, f in enumerate(seq)])
    for a, b in zip(*runs):
        assert a.dtype == np.uint8 and a.shape == rgb.shape
        assert np.array_equal(a, b)
    for f, o in zip(seq, originals):                  # the input frames are never written
        assert np.array_equal(f, o)
    assert np.array_equal(frame.gt_mask, gt) and np.array_equal(frame.depth, depth)
    assert np.array_equal(frame.road, road)


def test_other_seed_other_noise(frame):
    rgb = frame.rgb.copy()
    a = Stressor(_stress("gaussian_noise", 3), "a").frame(rgb, 0)
    b = Stressor(_stress("gaussian_noise", 3), "b").frame(rgb, 0)
    c = Stressor(_stress("gaussian_noise", 3), "a").frame(rgb, 1)
    assert not np.array_equal(a, b) and not np.array_equal(a, c)


def test_motion_blur_follows_ego_motion():
    slow = C.motion_blur_length(3, 1600, 64.0, 2.0, 0.0)
    fast = C.motion_blur_length(3, 1600, 64.0, 15.0, 0.0)
    turning = C.motion_blur_length(3, 1600, 64.0, 2.0, 0.5)
    assert slow < fast and slow < turning


def test_lens_dirt_is_static_across_steps(frame):
    rgb = frame.rgb.copy()
    st = Stressor(_stress("lens_dirt", 3), "e")
    a, b = st.frame(rgb, 0), st.frame(rgb, 5)
    assert np.array_equal(a, b)


def test_rolling_latency_delivers_old_frame(frame):
    seq = _sequence(frame.rgb.copy(), 6)
    st = Stressor(_stress("rolling_latency", 2), "e")
    out = [st.frame(f, k) for k, f in enumerate(seq)]
    assert np.array_equal(out[0], seq[0])           # nothing older yet
    assert np.array_equal(out[5], seq[3])           # 2 groundings old


def test_controls(frame):
    rgb = frame.rgb.copy()
    grey = Stressor(Stress((Condition("text_only", None),)), "e").frame(rgb, 0)
    assert (grey == 128).all()
    other = np.zeros_like(rgb)
    shuffled = Stressor(Stress((Condition("shuffled_image", None),)), "e").frame(rgb, 0, other=lambda: other)
    assert np.array_equal(shuffled, other) and shuffled is not other
