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
