"""Scene appearance shaded from the render buffers: night darker and lit at the
lamps, fog contrast falling with depth, GT untouched, bad values refused."""
import cv2
import numpy as np
import pytest

from envs.appearance import (LAMP_LATERAL_M, LAMP_SPACING_M, NIGHT_SKY, SKY_DEPTH, Appearance, _night_kernel,
                             _fog_colour_rows, _fog_kernel, _fog_table, _rain_matrix, _small_light,
                             _small_light_bytes, _streaks,
                             apply_appearance, light_map)
from envs.config import ConfigError, from_dict
from envs.families import get_family
from envs.render import Renderer
from envs.spec import CameraSpec, ScenarioSpec
from sim_eval.bench import STANDARD_CURBSIDE


@pytest.fixture(scope="module")
def frame():
    spec = from_dict(ScenarioSpec, STANDARD_CURBSIDE)
    scene = get_family("curbside").build_scene(spec)
    return Renderer(from_dict(CameraSpec, {"width": 640, "height": 360})).render(scene, tuple(scene.ego_start), [])


def _lum(img):
    return img.astype(float).mean(axis=2)


def test_night_and_dusk_darker_than_day_gt_untouched(frame):
    keep = {k: getattr(frame, k).copy() for k in ("rgb", "depth", "road", "instance")}
    day = _lum(frame.rgb).mean()
    dusk = _lum(apply_appearance(frame.rgb, frame.depth, frame.road, Appearance("dusk"))).mean()
    night = _lum(apply_appearance(frame.rgb, frame.depth, frame.road, Appearance("night"))).mean()
    darker = _lum(apply_appearance(frame.rgb, frame.depth, frame.road, Appearance("night", darkness=1.0))).mean()
    assert day > dusk > night > darker
    for k, v in keep.items():
        assert np.array_equal(getattr(frame, k), v), k


def test_night_is_lit_where_the_lamps_are():
    w, h, fov = 640, 360, 64.0
    f = (w / 2) / np.tan(np.radians(fov) / 2)
    col = int(round(w / 2 + f * LAMP_LATERAL_M[1] / LAMP_SPACING_M))   # the right-hand lamp at 25 m
    at_lamp = light_map(np.full((h, w), LAMP_SPACING_M, np.float32), fov, 0.5)
    between = light_map(np.full((h, w), 1.5 * LAMP_SPACING_M, np.float32), fov, 0.5)
    row = h // 2 - 20                          # above the headlights' reach
    assert at_lamp[row, col] > 3 * between[row, int(round(w / 2 + f * LAMP_LATERAL_M[1] / (1.5 * LAMP_SPACING_M)))]
    assert at_lamp[row, col] > 3 * at_lamp[row, w // 2]


def test_fog_reduces_contrast_more_with_depth(frame):
    fog = apply_appearance(frame.rgb, frame.depth, frame.road, Appearance(fog=0.7))
    clean, foggy = _lum(frame.rgb), _lum(fog)
    ratios = []
    for lo, hi in ((3, 12), (12, 30), (30, 80)):
        m = (frame.depth >= lo) & (frame.depth < hi)
        assert m.sum() > 200
        ratios.append(foggy[m].std() / clean[m].std())
    assert ratios[0] > ratios[1] > ratios[2] and ratios[2] < 0.5, ratios


def test_rain_and_glare_change_rgb_only(frame):
    for app in (Appearance(rain=0.8), Appearance(sun_glare=0.8), Appearance("dusk", sun_glare=0.5)):
        out = apply_appearance(frame.rgb, frame.depth, frame.road, app, seed=3)
        assert out.shape == frame.rgb.shape and not np.array_equal(out, frame.rgb)
        assert np.array_equal(out, apply_appearance(frame.rgb, frame.depth, frame.road, app, seed=3))


@pytest.mark.parametrize("kw, field", [({"time_of_day": "noon"}, "time_of_day"), ({"fog": 1.5}, "fog"),
                                       ({"rain": -0.1}, "rain"), ({"fog": float("nan")}, "fog"),
                                       ({"time_of_day": "night", "sun_glare": 0.3}, "sun_glare")])
def test_bad_appearance_names_the_field(kw, field):
    with pytest.raises(ConfigError) as e:
        from_dict(Appearance, kw, "appearance")
    assert f"appearance.{field}" in str(e.value) and "\n" not in str(e.value)


SCRIPT = {"scenarios": [{**STANDARD_CURBSIDE, "camera": {"width": 320, "height": 180},
                         "appearance": {"time_of_day": "night", "fog": 0.3}}]}


def test_scenario_appearance_block_renders_night_with_the_same_gt(tmp_path):
    import yaml

    from envs.scenario_file import load_scenario_file
    p = tmp_path / "night.yaml"
    p.write_text(yaml.safe_dump(SCRIPT))
    spec = load_scenario_file(str(p)).scenarios[0]
    assert spec.appearance == Appearance("night", fog=0.3)
    scene = get_family(spec.family).build_scene(spec)
    night = Renderer(spec.camera, appearance=spec.appearance).render(scene, tuple(scene.ego_start), [])
    day = Renderer(spec.camera).render(scene, tuple(scene.ego_start), [])
    assert night.rgb.mean() < 0.5 * day.rgb.mean()
    assert np.array_equal(night.gt_mask, day.gt_mask) and np.array_equal(night.depth, day.depth)
    assert np.array_equal(night.instance, day.instance) and np.array_equal(night.road, day.road)


@pytest.mark.parametrize("block, field", [({"time_of_day": "noon"}, "time_of_day"), ({"fog": 2}, "fog"),
                                          ({"time_of_day": "night", "sun_glare": 0.5}, "sun_glare"),
                                          ({"haze": 0.5}, "haze")])
def test_scenario_bad_appearance_is_one_line_naming_the_field(block, field, tmp_path, capsys):
    import yaml

    from sim_eval.cli import main
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({"scenarios": [{**STANDARD_CURBSIDE, "appearance": block}]}))
    rc = main(["validate", str(p)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and f"appearance.{field}" in err and len(err.splitlines()) == 1, err


def _numpy_small_light(depth, fov_deg, darkness, phase_m, step=4):
    """The night light map in plain numpy float32 (the fused passes' reference)."""
    h, w = depth.shape
    zs = depth[step // 2::step, step // 2::step]
    z = np.minimum(zs, 400.0).astype(np.float32)
    f = (w / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    xn = ((np.arange(0, w, step) + step / 2.0 - w / 2.0) / f).astype(np.float32)[None, :z.shape[1]]
    yn = ((np.arange(0, h, step) + step / 2.0 - h / 2.0) / f).astype(np.float32)[:z.shape[0], None]
    lat = np.abs(xn * z)
    ambient = (0.16 - 0.11 * darkness) * np.exp(-z / 60.0)
    head = (1.1 * np.exp(-(xn / 0.3) ** 2)).astype(np.float32) * np.minimum(1.0, (9.0 / np.maximum(z, 1.0)) ** 2) \
        * (yn > -0.02)
    first = -(phase_m % LAMP_SPACING_M)
    k = np.clip(np.round((z - first) / LAMP_SPACING_M), 1, 6)
    dz = z - (first + LAMP_SPACING_M * k)
    dl = lat - LAMP_LATERAL_M[1]
    light = ambient + head + 0.95 * np.minimum(np.exp(-(dz * dz + dl * dl) / (2 * 3.0 ** 2)), 1.0)
    light[~np.isfinite(zs)] = 0.0
    return light.astype(np.float32)


@pytest.mark.parametrize("darkness, phase", [(0.0, 0.0), (0.5, 7.3), (1.0, 31.0)])
def test_night_fused_passes_are_the_numpy_and_opencv_ones(frame, darkness, phase):
    """The light map is numpy's bit for bit; the frame is cv2.multiply by the
    upscaled map with the sky colour copied where the depth is infinite."""
    light = _numpy_small_light(frame.depth, 64.0, darkness, phase)
    assert np.array_equal(_small_light(frame.depth, 64.0, darkness, phase, 4), light)
    h, w = frame.depth.shape
    small = cv2.merge([cv2.convertScaleAbs(np.minimum(light, 1.2), alpha=200.0 * t) for t in (1.0, 0.95, 0.8)])
    want = cv2.multiply(frame.rgb, cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR), scale=1.0 / 200.0)
    sky = frame.depth > SKY_DEPTH
    assert sky.any() and (~sky).any()
    want[sky] = NIGHT_SKY.astype(np.uint8)
    got = apply_appearance(frame.rgb, frame.depth, frame.road, Appearance("night", darkness=darkness), phase_m=phase)
    assert np.array_equal(got, want)


def test_night_frames_do_not_share_memory(frame):
    """The night pass reuses a work buffer between calls; the frames it returns stay the caller's."""
    a = apply_appearance(frame.rgb, frame.depth, frame.road, Appearance("night"), phase_m=0.0)
    keep = a.copy()
    b = apply_appearance(np.ascontiguousarray(frame.rgb[::-1]), np.ascontiguousarray(frame.depth[::-1]),
                         np.ascontiguousarray(frame.road[::-1]), Appearance("night", darkness=1.0), phase_m=9.0)
    assert np.array_equal(a, keep) and not np.shares_memory(a, b) and not np.array_equal(a, b)


def _reference_night(rgb, small, depth):
    """Night's frame from its 1/4 light bytes the plain OpenCV way: resize, multiply, sky copied in."""
    h, w = depth.shape
    want = cv2.multiply(rgb, cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR), scale=1.0 / 200.0)
    want[depth > SKY_DEPTH] = NIGHT_SKY.astype(np.uint8)
    return want


@pytest.mark.parametrize("h, w", [(900, 1600), (360, 640), (64, 64)])
def test_night_fused_upscale_is_opencv_resize_bit_for_bit(h, w):
    """The one-pass kernel (OpenCV's INTER_LINEAR 4x upscale in float32, the
    multiply, the sky) against the OpenCV ops, on random light bytes and frames
    (every value pair) with sky runs, scattered sky pixels and all-sky rows."""
    rng = np.random.default_rng(h + w)
    small = rng.integers(0, 256, (h // 4, w // 4, 3), dtype=np.uint8)
    small[:, :3] = 255                               # saturated light and the edges' clamped taps
    small[-2:] = 0
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(1.0, 300.0, (h, w)).astype(np.float32)
    depth[: h // 8] = np.inf                         # rows all sky
    depth[h // 8: h // 3, : w // 2] = np.inf         # rows part sky in one run
    depth[rng.random((h, w)) < 0.02] = np.inf        # and single pixels
    got = np.empty_like(rgb)
    _night_kernel(rgb, small, depth, NIGHT_SKY.astype(np.uint8), got)
    assert np.array_equal(got, _reference_night(rgb, small, depth))


@pytest.mark.parametrize("h, w", [(360, 640), (362, 642), (100, 1000)])
def test_night_light_bytes_and_frame_are_the_opencv_ones(frame, h, w):
    """The light bytes are cv2.convertScaleAbs of the capped, tinted map; the
    frame (fused pass, or OpenCV's ops where the size is no exact 4x or its rows
    end in OpenCV's scalar code) is the OpenCV ops' at every size."""
    depth = cv2.resize(frame.depth, (w, h), interpolation=cv2.INTER_NEAREST)
    rgb = cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_NEAREST)
    light = _numpy_small_light(depth, 64.0, 0.5, 3.0)
    small = cv2.merge([cv2.convertScaleAbs(np.minimum(light, 1.2), alpha=200.0 * t) for t in (1.0, 0.95, 0.8)])
    assert np.array_equal(_small_light_bytes(depth, 64.0, 0.5, 3.0, 4), small)
    got = apply_appearance(rgb, depth, None, Appearance("night"), phase_m=3.0)
    assert np.array_equal(got, _reference_night(rgb, small, depth))


@pytest.mark.parametrize("col", [(205, 208, 212), (120, 110, 105), (30, 32, 38), (0, 255, 1)])
def test_fog_kernel_is_the_integer_blend_on_every_value_pair(col):
    """The float32 fog pass is (img t + col (255 - t) + 127) // 255 for every
    byte value and transmission t (a table mapping depth y / 16 m to t = y)."""
    table = np.zeros(_fog_table(0.5).shape, np.uint8)
    table[:256] = np.arange(256)
    depth = np.repeat(((np.arange(256) + 0.5) / 16).astype(np.float32)[:, None], 256, axis=1)
    img = np.repeat(np.repeat(np.arange(256, dtype=np.uint8)[None, :, None], 256, axis=0), 3, axis=2)
    got = np.empty_like(img)
    _fog_kernel(img, depth, table, *_fog_colour_rows(col, 256), got)
    t = np.arange(256)[:, None, None]
    want = (img.astype(np.int64) * t + np.array(col) * (255 - t) + 127) // 255
    assert np.array_equal(got, want)


def test_fog_frame_is_the_table_blend(frame):
    """apply_appearance's fog: each pixel blended by its depth's table transmission."""
    got = apply_appearance(frame.rgb, frame.depth, frame.road, Appearance(fog=0.6))
    table = _fog_table(0.6)
    idx = (np.minimum(frame.depth, np.float32((table.shape[0] - 1) / 16.0)) * np.float32(16.0)).astype(np.int64)
    t = table[idx].astype(np.int64)[..., None]
    want = (frame.rgb.astype(np.int64) * t + np.array((205, 208, 212)) * (255 - t) + 127) // 255
    assert np.array_equal(got, want)


@pytest.mark.parametrize("time_of_day, rain, with_road", [("day", 0.6, True), ("day", 1.0, False), ("dusk", 0.3, True)])
def test_rain_is_the_opencv_masked_adds(frame, time_of_day, rain, with_road):
    """Rain's fused adds are the two masked saturating cv2.add's (wet road, then streaks)."""
    road = frame.road if with_road else None
    got = apply_appearance(frame.rgb, frame.depth, road, Appearance(time_of_day, rain=rain), seed=5)
    h, w = frame.depth.shape
    want = frame.rgb
    if time_of_day == "dusk":
        want = apply_appearance(frame.rgb, frame.depth, road, Appearance("dusk"))
    want = cv2.transform(want, _rain_matrix(round(rain, 4)))
    if with_road:
        v = round(60.0 * rain * (1.0 if time_of_day == "day" else 0.3))
        want = cv2.add(want, (v, v, v, 0), mask=frame.road.view(np.uint8), dst=want)
    v = round(45.0 * rain)
    want = cv2.add(want, (v, v, v, 0), mask=_streaks(h, w, rain, 5), dst=want)
    assert np.array_equal(got, want)
