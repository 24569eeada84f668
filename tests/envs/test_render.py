import numpy as np
import pytest

from envs.camera import Camera
from envs.render import Mover, Renderer
from envs.spec import CameraSpec
from tests.envs.helpers import scene_of

CAM = CameraSpec(width=640, height=360)


def _render(scene, ego=None, cam=CAM, movers=()):
    return Renderer(cam).render(scene, ego or scene.ego_start, list(movers))


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("category", ["car", "pedestrian", "cone"])
def test_side_maps_to_image_half(side, category):
    scene = scene_of(landmarks=[{"id": "a", "category": category, "color": "red", "side": side, "s_m": 25}])
    f = _render(scene)
    ys, xs = np.nonzero(f.instance == 1)
    assert len(xs) > 20
    cx = CAM.width / 2
    assert (xs.mean() > cx) if side == "right" else (xs.mean() < cx)
    lm = f.landmarks[0]
    assert lm.fraction_in_image == 1.0 and lm.visible_px == len(xs)
    assert lm.box2d[0] <= xs.min() + 1 and xs.max() <= lm.box2d[2] + 1


def test_buffers_have_the_documented_types():
    scene = scene_of(landmarks=[{"id": "a", "category": "car", "color": "blue", "side": "right", "s_m": 20}])
    f = _render(scene)
    assert f.rgb.shape == (360, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth.dtype == np.float32 and f.road.dtype == bool and f.instance.dtype == np.int16
    assert np.isinf(f.depth[0, CAM.width // 2])  # sky between the buildings
    assert np.isfinite(f.depth[-1]).all()       # ground row
    assert f.road[-1, CAM.width // 2]           # the ego lane in front of the car


def test_object_depth_matches_geometry():
    # a car parked right ahead in the parking lane: its rear face at x = s - L/2
    scene = scene_of(landmarks=[{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 30}])
    cam = Camera(CAM)
    ego = (0.0, 4.9, 0.0)  # drive in the parking lane, straight at it
    f = Renderer(cam).render(scene, ego)
    mask = f.instance == 1
    pose = f.pose
    ys, xs = np.nonzero(mask)
    pts = cam.backproject_depth(pose, np.column_stack([xs + 0.5, ys + 0.5]), f.depth[ys, xs])
    lm = scene.landmarks[0]
    # every visible point of the car lies within its 3D box (plus decal offsets)
    assert (pts[:, 0] > lm.x - lm.length / 2 - 0.05).all() and (pts[:, 0] < lm.x + lm.length / 2 + 0.05).all()
    assert (np.abs(pts[:, 1] - lm.y) < lm.width / 2 + 0.05).all()
    assert (pts[:, 2] < 0.01).all() and (pts[:, 2] > -lm.height - 0.05).all()
    # and the nearest points are on the rear face
    assert abs(pts[:, 0].min() - (lm.x - lm.length / 2)) < 0.1


def test_road_pixels_backproject_onto_the_ground_and_the_road():
    scene = scene_of(landmarks=[{"id": "a", "category": "truck", "color": "white", "side": "right", "s_m": 30}])
    cam = Camera(CAM)
    f = Renderer(cam).render(scene, scene.ego_start)
    ys, xs = np.nonzero(f.road)
    sel = np.random.default_rng(0).choice(len(xs), 300, replace=False)
    uv = np.column_stack([xs[sel] + 0.5, ys[sel] + 0.5])
    pts = cam.backproject_depth(f.pose, uv, f.depth[ys[sel], xs[sel]])
    assert np.abs(pts[:, 2]).max() < 0.02 * np.abs(pts[:, 0] - f.pose.C[0]).max()
    ground = cam.backproject_ground(f.pose, uv)
    assert all(scene.is_road(g) or _near_edge(g) for g in ground)


def _near_edge(g, tol=0.3):
    # pixel-centre quantisation at the road edge
    return abs(abs(g[1]) - 6.3) < tol or abs(g[1]) < 6.3 + tol


def test_region_masks_lie_inside_the_road_mask():
    scene = scene_of(landmarks=[{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 22},
                                {"id": "b", "category": "pedestrian", "color": "blue", "side": "left", "s_m": 18},
                                {"id": "c", "category": "van", "color": "white", "side": "right", "s_m": 4}],
                     targets=[{"relation": "behind", "landmark": "a"}, {"relation": "right_of", "landmark": "b"},
                              {"relation": "next_to", "landmark": "a"}])
    f = _render(scene)
    for r in f.regions:
        assert r.visible_px > 0
        assert not (r.mask_visible & ~f.road).any()
        assert not (r.mask_visible & ~r.mask_amodal).any()
    assert f.frame_type == "multi-target"
    assert f.gt_mask.sum() == np.logical_or.reduce([r.mask_visible for r in f.regions]).sum()


def test_occluded_region_visible_mask_excludes_the_occluder():
    # the van at 26.5 m stands in front of the region behind the car at 35 m
    scene = scene_of(landmarks=[{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 35},
                                {"id": "c", "category": "van", "color": "white", "side": "right", "s_m": 20}],
                     targets=[{"relation": "behind", "landmark": "a"}])
    f = _render(scene)
    r = f.regions[0]
    occluded = r.mask_amodal & (f.instance == 2)
    assert occluded.any()
    assert not (r.mask_visible & occluded).any()


def test_landmark_partly_behind_the_camera_renders_cleanly():
    # ego stopped beside a parked bus, camera level with its middle
    scene = scene_of(landmarks=[{"id": "a", "category": "bus", "color": "yellow", "side": "right", "s_m": 10}])
    f = _render(scene, ego=(10.0, 1.75, 0.0))
    bus = f.instance == 1
    assert bus.any()
    ys, xs = np.nonzero(bus)
    assert xs.min() > CAM.width / 2          # nothing leaks to the left half
    assert np.isfinite(f.depth[bus]).all() and (f.depth[bus] > 0).all()
    lm = f.landmarks[0]
    assert lm.fraction_in_image < 1.0
    # the road to the left of the bus is still road
    assert f.road[-5, 5]


def test_everything_behind_the_camera_is_not_drawn():
    scene = scene_of(landmarks=[{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 10}])
    f = _render(scene, ego=(40.0, 1.75, 0.0))
    assert not (f.instance == 1).any()
    assert f.landmarks[0].box2d is None and f.landmarks[0].fraction_in_image == 0.0


def test_same_inputs_give_identical_frames():
    lms = [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 35}]
    tg = [{"relation": "behind", "landmark": "a"}]
    f1 = _render(scene_of(landmarks=lms, targets=tg, seed=4), movers=[Mover(30, -1.75, np.pi)])
    f2 = _render(scene_of(landmarks=lms, targets=tg, seed=4), movers=[Mover(30, -1.75, np.pi)])
    for a in ("rgb", "depth", "road", "instance"):
        assert np.array_equal(getattr(f1, a), getattr(f2, a))
    assert np.array_equal(f1.gt_mask, f2.gt_mask)
    assert [l.to_dict() for l in f1.landmarks] == [l.to_dict() for l in f2.landmarks]


def test_movers_are_drawn_with_their_own_instances():
    scene = scene_of()
    f = _render(scene, movers=[Mover(25.0, -1.75, np.pi, "car", "blue")])
    assert ((f.instance >= 1000)).sum() > 50


def test_presence_rule_needs_the_landmark_mostly_in_view():
    lms = [{"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 40}]
    scene = scene_of(landmarks=lms, targets=[{"relation": "behind", "landmark": "a"}])
    far = _render(scene, ego=(5.0, 1.75, 0.0))
    assert far.regions[0].present
    near = _render(scene, ego=(38.0, 1.75, 0.0))   # car beside the camera: box mostly out of view
    assert near.landmarks[0].fraction_in_image < 0.5 and not near.regions[0].present


def test_parking_goal_marker_is_not_drawn():
    import gymnasium as gym  # noqa: F401
    from envs.highway import ParkingWorld
    scene = scene_of("parking", landmarks=[{"id": "a", "category": "car", "color": "red", "spot": [1, 5]}],
                     targets=[{"relation": "behind", "landmark": "a"}])
    world = ParkingWorld(scene, np.random.default_rng(0))
    world.reset(seed=0)
    assert world.vehicle.goal is not None
    f = _render(scene)
    r = f.regions[0]
    # the goal sits in the region; the region shows only the bay surface
    colors = np.unique(f.rgb[r.mask_visible].reshape(-1, 3), axis=0)
    assert len(colors) <= 2
    assert set(np.unique(f.instance[r.mask_amodal])) <= {0, 1}


def test_the_lines_between_parking_bays_are_drivable_and_the_verge_is_not():
    """is_road (the closed loop's offroad test) agrees with the road mask: a car whose
    centre crosses the painted line between two bays is not off the road."""
    scene = scene_of("parking")
    lines = [g for g in scene.ground if g.kind == "marking" and g.road]
    bays = [g for g in scene.ground if g.kind == "bay"]
    assert lines and bays
    between = [g for g in lines if np.ptp(g.polygon[:, 0]) < 0.5 and np.ptp(g.polygon[:, 1]) > 3.0]
    assert between, "no line between bays in the parking scene"
    assert all(scene.is_road(g.polygon.mean(0)) for g in between)
    verge = [g for g in scene.ground if not g.road]
    assert verge and not any(scene.is_road(g.polygon.mean(0)) for g in verge)
