import numpy as np

from envs.camera import Camera
from envs.render import Renderer
from envs.spec import CameraSpec
from policies.ground_geometry import ground_polygon, obstacle_points, polygon_centroid_axis
from tests.envs.helpers import scene_of

CAM = CameraSpec(width=640, height=360)


def test_ground_polygon_round_trip_and_axis():
    cam = Camera(CAM)
    pose = cam.pose(0, 1.75, 0)
    world = np.array([[20.0, 3.5], [26.0, 3.5], [26.0, 6.3], [20.0, 6.3]])
    uv, _ = cam.project_ground(pose, world)
    g = ground_polygon(cam, pose, uv, 70.0)
    np.testing.assert_allclose(g, world, atol=1e-6)
    c, ang, area = polygon_centroid_axis(g)
    np.testing.assert_allclose(c, [23.0, 4.9], atol=1e-6)
    assert abs(np.sin(ang)) < 1e-6 and abs(area - 6 * 2.8) < 1e-6
    assert ground_polygon(cam, pose, np.array([[0, 0], [1, np.nan], [2, 2]]), 70.0) is None


def test_obstacle_points_find_a_box_and_ignore_the_ground():
    scene = scene_of(landmarks=[{"id": "v", "category": "van", "color": "white", "side": "right", "s_m": 20.0}])
    frame = Renderer(CAM).render(scene, scene.ego_start)
    cam = Camera(CAM)
    pts = obstacle_points(cam, cam.pose(*scene.ego_start), frame.depth, 40.0)
    assert len(pts) > 20
    van = scene.landmarks[0]
    near = np.hypot(pts[:, 0] - van.x, pts[:, 1] - van.y) < 4.0
    on_road = np.abs(pts[:, 1]) < 6.3                # lanes and parking lanes (buildings stand beyond)
    assert near.sum() > 20 and on_road.any()
    assert near[on_road].all()                       # the only thing on the road is the van


def _obstacle_points_per_pixel(camera, pose, depth, max_range, step=6, min_height=0.25, max_height=2.5):
    """The reference: every sampled pixel back-projected with `Camera.backproject_depth`."""
    H, W = depth.shape
    sy, sx = max(1, int(round(step * H / camera.height))), max(1, int(round(step * W / camera.width)))
    vv, uu = np.mgrid[sy // 2:H:sy, sx // 2:W:sx]
    z = depth[vv, uu].reshape(-1).astype(np.float64)
    ok = np.isfinite(z) & (z > 0) & (z < max_range)
    uv = np.column_stack([uu.reshape(-1)[ok] * (camera.width / W), vv.reshape(-1)[ok] * (camera.height / H)])
    pts = camera.backproject_depth(pose, uv, z[ok])
    return pts[(pts[:, 2] < -min_height) & (pts[:, 2] > -max_height), :2]


def test_obstacle_points_equal_the_per_pixel_back_projection_bit_for_bit():
    scene = scene_of(landmarks=[{"id": "v", "category": "van", "color": "white", "side": "right", "s_m": 14.0},
                                {"id": "c", "category": "car", "color": "red", "side": "left", "s_m": 25.0}])
    r = Renderer(CAM)
    cam = Camera(CAM)
    for dx, heading in ((0.0, 0.0), (6.0, 0.08), (11.0, -0.05)):
        ego = (scene.ego_start[0] + dx, scene.ego_start[1], heading)
        depth = r.render(scene, ego).depth
        pose = cam.pose(*ego)
        for d in (depth, depth[::2, ::2].copy(), depth[:, :-7].copy()):   # other resolutions, an odd width
            ref = _obstacle_points_per_pixel(cam, pose, d, 40.0)
            got = obstacle_points(cam, pose, d, 40.0)
            assert len(ref) > 20 and got.shape == ref.shape and np.array_equal(got, ref)
