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


# -- camera mount variation: pitch, roll, yaw offset, height, FOV (issue 22 item 3) --------------------------

TILTED = [dict(pitch_deg=7.0, roll_deg=5.0, yaw_deg=-6.0, mount_height_m=2.1, fov_deg=52.0),
          dict(pitch_deg=-2.0, roll_deg=-4.0, yaw_deg=8.0, mount_height_m=1.1, fov_deg=78.0)]


@pytest.mark.parametrize("mount", TILTED)
@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_round_trip_under_a_tilted_rolled_yawed_camera(mount, heading):
    cam = Camera(CameraSpec(width=800, height=450, **mount))
    pose = cam.pose(3.0, -1.0, heading)
    np.testing.assert_allclose(pose.R @ pose.R.T, np.eye(3), atol=1e-12)     # still a rotation
    rng = np.random.default_rng(1)
    look = heading + np.radians(mount["yaw_deg"])
    fwd, left = np.array([np.cos(look), np.sin(look)]), np.array([-np.sin(look), np.cos(look)])
    d, lat = rng.uniform(6, 60, 80), rng.uniform(-6, 6, 80)
    pts = pose.C[:2] + d[:, None] * fwd + lat[:, None] * left
    uv, z = cam.project_ground(pose, pts)
    assert np.isfinite(uv).all() and (z > 0).all()
    np.testing.assert_allclose(cam.backproject_ground(pose, uv), pts, atol=1e-6)


def test_roll_tilts_the_horizon_and_yaw_turns_the_view():
    level, rolled = Camera(CameraSpec(pitch_deg=0.0)), Camera(CameraSpec(pitch_deg=0.0, roll_deg=5.0))
    far = np.array([[1e5, -2e4], [1e5, 2e4]])        # two far ground points, left and right of the axis
    v_level = level.project_ground(level.pose(0, 0, 0), far)[0][:, 1]
    v_rolled = rolled.project_ground(rolled.pose(0, 0, 0), far)[0][:, 1]
    assert abs(v_level[0] - v_level[1]) < 1e-6
    assert v_rolled[1] < v_rolled[0] - 30           # right side down: the horizon rises on the right (~45 px)
    yawed = Camera(CameraSpec(yaw_deg=10.0))
    u = yawed.project_ground(yawed.pose(0, 0, 0), np.array([[30.0, 0.0]]))[0][0, 0]
    assert u < yawed.K.cx - 100                     # turned right: what is straight ahead moves left


@pytest.mark.parametrize("mount", TILTED)
def test_rendered_gt_agrees_with_back_projection(mount):
    """Under a tilted, rolled, yawed camera the road mask, the z-depth and the
    region masks of the render are where back-projection puts them."""
    from envs.render import Renderer
    from tests.envs.helpers import scene_of
    scene = scene_of(landmarks=[{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 18}],
                     targets=[{"relation": "behind", "landmark": "a"}])
    cam = Camera(CameraSpec(width=400, height=225, **mount))
    frame = Renderer(cam).render(scene, scene.ego_start)
    H, W = frame.road.shape
    vv, uu = np.mgrid[4:H:7, 4:W:7]
    uv = np.column_stack([uu.ravel() + 0.5, vv.ravel() + 0.5])
    g = cam.backproject_ground(frame.pose, uv)
    road = frame.road[vv.ravel(), uu.ravel()]
    # every road pixel is flat ground at the depth back-projection gives, and on the scene's road
    on = road & np.isfinite(g).all(axis=1)
    assert on.sum() > 100
    want_z = cam.world_to_camera(frame.pose, np.column_stack([g[on], np.zeros(on.sum())]))[:, 2]
    np.testing.assert_allclose(frame.depth[vv.ravel()[on], uu.ravel()[on]], want_z, rtol=1e-3)
    assert np.mean([scene.is_road(p) for p in g[on]]) > 0.98
    # the sky is above the (tilted) horizon only: a pixel that sees ground within 150 m is not sky
    near = np.isfinite(g).all(axis=1) & (np.hypot(*(g - frame.pose.C[:2]).T) < 150)
    assert near.sum() > 200 and np.isfinite(frame.depth[vv.ravel()[near], uu.ravel()[near]]).all()
    # the target region's visible mask back-projects into its ground polygon (edge pixels aside)
    region = frame.regions[0]
    assert region.present
    mask = region.mask_visible
    ys, xs = np.nonzero(mask)
    pts = cam.backproject_ground(frame.pose, np.column_stack([xs + 0.5, ys + 0.5]))
    inside = np.mean([scene.regions[0].contains(p) for p in pts])
    assert inside > 0.97, inside
    # and the region's polygon projected with the same camera covers the mask
    poly, _ = cam.project_ground(frame.pose, scene.regions[0].polygon)
    assert poly[:, 0].min() - 1 <= xs.min() and xs.max() <= poly[:, 0].max() + 1


def test_draw_camera_is_seeded_and_within_the_ranges():
    from envs.camera import draw_camera
    from envs.spec import CameraJitter
    j = CameraJitter(height_m=(1.2, 1.8), pitch_deg=(0.0, 4.0), roll_deg=(-3.0, 3.0), yaw_deg=(-5.0, 5.0),
                     fov_deg=(55.0, 70.0))
    base = CameraSpec(width=640, height=360)
    a, b, c = draw_camera(base, j, 7), draw_camera(base, j, 7), draw_camera(base, j, 8)
    assert a == b and a != c
    assert (a.width, a.height) == (640, 360)
    for cam in [draw_camera(base, j, s) for s in range(50)]:
        assert 1.2 <= cam.mount_height_m <= 1.8 and 0 <= cam.pitch_deg <= 4 and -3 <= cam.roll_deg <= 3
        assert -5 <= cam.yaw_deg <= 5 and 55 <= cam.fov_deg <= 70
    only_roll = draw_camera(base, CameraJitter(roll_deg=(-3.0, 3.0)), 7)
    assert only_roll.roll_deg == a.roll_deg and only_roll.pitch_deg == base.pitch_deg   # a key's draw is its own
    assert draw_camera(base, None, 7) is base


SCENARIO = {"id": "j", "family": "curbside", "seed": 3, "instruction": "Park behind the red car on the right.",
            "landmarks": [{"id": "car", "category": "car", "color": "red", "side": "right", "s_m": 25}],
            "targets": [{"relation": "behind", "landmark": "car"}]}


def _with_jitter(block):
    from envs.scenario_file import parse_scenario_dict
    return parse_scenario_dict({"scenarios": [dict(SCENARIO, camera_jitter=block)]}, "f.yaml").scenarios[0]


def test_scenario_file_camera_jitter_block():
    from envs.spec import CameraJitter
    spec = _with_jitter({"height_m": [1.3, 1.8], "roll_deg": [-2, 2], "fov_deg": [60, 60]})
    assert spec.camera_jitter == CameraJitter(height_m=(1.3, 1.8), roll_deg=(-2.0, 2.0), fov_deg=(60.0, 60.0))
    assert _with_jitter(None).camera_jitter is None


@pytest.mark.parametrize("block, message", [
    ({"pitch_deg": [4, 1]}, "scenarios[0].camera_jitter.pitch_deg: [4, 1] is reversed; allowed: [lo, hi]"),
    ({"roll_deg": [-40, 0]}, "scenarios[0].camera_jitter.roll_deg: [-40, 0] is out of range; allowed: [lo, hi] "
                             "within -30 to 30"),
    ({"height_m": [0.1, 1.5]}, "camera_jitter.height_m: [0.1, 1.5] is out of range; allowed: [lo, hi] within 0.3 to 5"),
    ({"tilt_deg": [0, 1]}, "scenarios[0].camera_jitter.tilt_deg: unknown field; allowed: height_m, pitch_deg, "
                           "roll_deg, yaw_deg, fov_deg"),
    ({"yaw_deg": [1]}, "scenarios[0].camera_jitter.yaw_deg: expected 2 items"),
    ({"fov_deg": "wide"}, "scenarios[0].camera_jitter.fov_deg: expected a list"),
])
def test_bad_camera_jitter_is_one_line_naming_the_field(block, message):
    from envs.config import ConfigError
    with pytest.raises(ConfigError) as e:
        _with_jitter(block)
    text = str(e.value)
    assert message in text and "\n" not in text, text


def test_camera_spec_limits_for_roll_and_yaw():
    from envs.config import ConfigError, from_dict
    with pytest.raises(ConfigError, match="camera.roll_deg: 31.0 is out of range; allowed: -30.0 to 30.0"):
        from_dict(CameraSpec, {"roll_deg": 31}, "camera")
    with pytest.raises(ConfigError, match="camera.yaw_deg"):
        from_dict(CameraSpec, {"yaw_deg": -50}, "camera")


def test_validate_cli_bad_camera_jitter_is_one_line_exit_2(tmp_path, capsys):
    import yaml

    from sim_eval.cli import main
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({"scenarios": [dict(SCENARIO, camera_jitter={"yaw_deg": [10, -10]})]}))
    rc = main(["validate", str(p)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "scenarios[0].camera_jitter.yaw_deg: [10, -10] is reversed" in err, err
    assert len(err.splitlines()) == 1
