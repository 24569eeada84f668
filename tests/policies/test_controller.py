import numpy as np
import pytest

from envs.camera import Camera
from envs.families import get_family
from envs.spec import CameraSpec
from policies.controller import ACCEL_RANGE, TIGHT_TURN_RADIUS_M, GoalController, GoalHypothesis
from policies.ground_geometry import footprint_touches
from tests.envs.helpers import scene_of

CAM = CameraSpec(width=640, height=360)


def _drive(scene, goal_poly_world, steps=160, observe_every=2, seen_from_x=-np.inf, trace=None):
    """Feed the controller the exact image polygon of a fixed world region (from
    `seen_from_x` on; `trace` collects the car's poses)."""
    world = get_family(scene.family).world_class()(scene, np.random.default_rng(0))
    world.reset(seed=0)
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=scene.ego_start[1])
    cam = Camera(CAM)
    for k in range(steps):
        v = world.vehicle
        ego = (float(v.position[0]), float(v.position[1]), float(v.heading))
        if trace is not None:
            trace.append(ego)
        if k % observe_every == 0:
            polys = []
            if goal_poly_world is not None and ego[0] >= seen_from_x:
                pose = cam.pose(*ego)
                uv, z = cam.project_ground(pose, goal_poly_world)
                if np.isfinite(uv).all() and (uv[:, 1] < CAM.height).any():
                    polys = [uv]
            ctrl.observe(ego, bool(polys), polys)
        world.step(ctrl.act(ego, float(v.speed)))
        if world.vehicle.crashed or ctrl.arrived:
            break
    v = world.vehicle
    return np.array(v.position, dtype=float), float(v.speed), bool(v.crashed), ctrl


@pytest.mark.parametrize("start_s, goal", [
    (0.0, ((24.0, 30.0), (3.5, 6.3))),     # right parking lane
    (10.0, ((45.0, 51.0), (3.5, 6.3))),
    (0.0, ((30.0, 36.0), (0.0, 3.5))),     # own lane
    (5.0, ((40.0, 46.0), (-6.3, -3.5))),   # across the oncoming lane
])
def test_controller_reaches_fixed_goals_from_several_starts(start_s, goal):
    scene = scene_of(ego={"s_m": start_s, "speed_mps": 6.0})
    (x0, x1), (y0, y1) = goal
    poly = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    pos, speed, crashed, ctrl = _drive(scene, poly)
    assert not crashed and ctrl.arrived and abs(speed) < 0.5
    assert x0 < pos[0] < x1 and y0 < pos[1] < y1
    assert np.hypot(pos[0] - (x0 + x1) / 2, pos[1] - (y0 + y1) / 2) < 2.6


def test_controller_parks_in_a_bay():
    scene = scene_of("parking", ego={"speed_mps": 4.0})
    bay = np.array([[31.1, 4.0], [33.9, 4.0], [33.9, 9.6], [31.1, 9.6]])
    pos, speed, crashed, ctrl = _drive(scene, bay)
    assert not crashed and ctrl.arrived
    assert 31.1 < pos[0] < 33.9 and 4.0 < pos[1] < 9.6


def test_a_bay_whose_deep_end_is_hidden_is_entered_head_in():
    """Only the first 3 m of a 5.6 m bay are seen (a parked car hides the rest): shallower than
    across_min_depth_m, but deeper than long and too short along the road to hold the car, so it is
    a bay: the car turns into it instead of stopping beside it in the aisle (where the parked cars
    either side would push its stop out of the bay)."""
    scene = scene_of("parking", ego={"speed_mps": 4.0})
    seen = np.array([[31.1, 4.0], [33.9, 4.0], [33.9, 7.0], [31.1, 7.0]])
    pos, speed, crashed, ctrl = _drive(scene, seen)
    assert ctrl.cfg.across_min_depth_m > 3.0 and ctrl.is_across(ctrl.state.goal)
    assert not crashed and ctrl.arrived
    assert 31.1 < pos[0] < 33.9 and 4.0 < pos[1] < 9.6
    heading = ctrl.state.path[-1] - ctrl.state.path[-2]
    assert abs(heading[1]) > abs(heading[0])                  # the path ends pointing into the bay


def test_a_short_region_in_a_lot_is_a_bay_however_shallow_it_looks():
    """Only 2.4 m of a 5.6 m bay are seen: no deeper than long, yet a region 2.8 m long could not
    hold the car along the aisle, so in a lot it is a bay (the car turns in head first); on a
    street, or 6 m long along the aisle, it stays a region along the road."""
    scene = scene_of("parking", ego={"speed_mps": 4.0})
    seen = np.array([[31.1, 4.0], [33.9, 4.0], [33.9, 6.4], [31.1, 6.4]])
    pos, speed, crashed, ctrl = _drive(scene, seen)
    assert ctrl.is_across(ctrl.state.goal) and not crashed and ctrl.arrived
    assert 31.1 < pos[0] < 33.9 and 5.0 < pos[1] < 9.6
    heading = ctrl.state.path[-1] - ctrl.state.path[-2]
    assert abs(heading[1]) > abs(heading[0])                  # the path ends pointing into the bay
    for bays, extent, across in ((False, (2.8, 2.4), False), (True, (6.0, 3.5), False), (True, (2.8, 2.4), True)):
        ctrl = GoalController(CAM)
        ctrl.reset(lane_y=0.0, bays=bays)
        goal = GoalHypothesis(np.array([32.5, 5.2]), 0.0, 1.0, extent=np.array(extent))
        assert ctrl.is_across(goal) is across


def test_a_bay_sure_late_is_entered_on_the_tighter_arc():
    """First seen 20 m before the bay: the swing before the usual 7.5 m arc would be too tight to
    follow, but the one before a 6 m arc is not, so the car enters the bay on it (without that arc
    it would pass the bay: test_a_bay_sure_too_late_for_the_swing_is_passed_not_entered)."""
    scene = scene_of("parking", ego={"speed_mps": 6.0})
    bay = np.array([[31.1, 4.0], [33.9, 4.0], [33.9, 9.6], [31.1, 9.6]])
    trace = []
    pos, speed, crashed, ctrl = _drive(scene, bay, seen_from_x=12.0, steps=200, trace=trace)
    assert ctrl.state.turn_radius == TIGHT_TURN_RADIUS_M < ctrl.cfg.turn_radius_m
    assert ctrl.state.swing_turn == TIGHT_TURN_RADIUS_M        # kept while the swing is under way
    assert not crashed and ctrl.arrived
    assert 31.1 < pos[0] < 33.9 and 4.0 < pos[1] < 9.6
    assert min(p[1] for p in trace) > -3.5                    # the swing stays within the aisle


def test_the_tighter_arc_is_taken_only_on_a_clear_path():
    """Sure 15 m before a bay: the swing before the 7.5 m arc is too tight, the one before the 6 m
    arc is not, and nothing is in the way: the 6 m arc. With a car where that swing goes (so the
    planned path would end in the lane), the bay is passed as before, not swung towards."""
    for obstacles, turn, commits in ((np.zeros((0, 2)), TIGHT_TURN_RADIUS_M, True),
                                     (np.array([[x, y] for x in np.linspace(21, 24, 7)
                                                for y in np.linspace(-3.4, -1.4, 6)]), 7.5, False)):
        ctrl = GoalController(CAM)
        ctrl.reset(lane_y=0.0, bays=True)
        goal = GoalHypothesis(np.array([32.5, 6.8]), np.pi / 2, 1.0, 3, 20.0, np.array([2.8, 5.6]), (4.0, 9.6), 7.0)
        ctrl.state.obstacles = obstacles
        ctrl._plan((17.0, 0.0, 0.0), goal)
        assert ctrl.state.turn_radius == turn and ctrl.state.path_blocked is not commits
        assert ctrl._can_commit(goal) is commits


def test_a_late_swing_before_a_bay_is_replanned_from_where_it_left_the_lane():
    """A bay seen late: the swing across the aisle starts at once. Re-planned on the way from
    where it left the lane, the S stays the one begun; re-planned afresh from the car (still within
    0.6 m of its lane, so taken as in it) it would start again ahead of the car, ever tighter, and
    the car would overshoot into the row behind the aisle."""
    bay = np.array([[31.1, 4.0], [33.9, 4.0], [33.9, 9.6], [31.1, 9.6]])
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=0.0, bays=True)
    for k in range(2):
        _sight(ctrl, (10.0 + k, 0.0, 0.0), bay, 0.97)          # sure, 20 m before the bay
    start, radius = ctrl.merge_start(), ctrl.state.swing_radius
    assert start < 12.5 and ctrl.cfg.min_swing_radius_m < radius < ctrl.cfg.s_curve_radius_m   # a late, short S
    ctrl.act((start + 0.5, 0.0, 0.0), 3.0)                     # the swing begins
    assert ctrl.state.swinging and not ctrl.state.latched
    _sight(ctrl, (start + 2.5, -0.45, -0.3), bay, 0.97)       # on the way, 0.45 m across
    assert ctrl.merge_start() == pytest.approx(start, abs=0.6)
    assert ctrl.state.swing_radius == pytest.approx(radius, rel=0.2)


def test_controller_declines_without_a_goal():
    scene = scene_of(ego={"speed_mps": 6.0})
    pos, speed, crashed, ctrl = _drive(scene, None, steps=60)
    assert ctrl.declined and not ctrl.arrived and not crashed
    assert speed > 5.0 and abs(pos[1] - 1.75) < 0.2 and pos[0] > 60


def _sight(ctrl, ego, world_poly, p):
    cam = Camera(CAM)
    uv, _ = cam.project_ground(cam.pose(*ego), world_poly)
    ctrl.observe(ego, p >= 0.5, [uv], p)


REGION = np.array([[30.0, 3.5], [36.0, 3.5], [36.0, 6.3], [30.0, 6.3]])


def test_a_hesitant_sighting_is_not_a_goal_but_repeated_ones_are():
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    _sight(ctrl, (0.0, 1.75, 0.0), REGION, 0.75)         # log-odds 1.1 < 3: not yet believed
    assert ctrl.declined
    _sight(ctrl, (1.0, 1.75, 0.0), REGION, 0.8)
    assert ctrl.declined
    _sight(ctrl, (2.0, 1.75, 0.0), REGION, 0.8)          # 1.1 + 1.39 + 1.39 >= 3
    assert not ctrl.declined
    np.testing.assert_allclose(ctrl.state.goal.xy, [33.0, 4.9], atol=0.3)


def test_a_confident_sighting_is_a_goal_and_misses_in_view_undo_it():
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    _sight(ctrl, (0.0, 1.75, 0.0), REGION, 0.99)
    assert not ctrl.declined
    for k in range(4):                                   # in view, not seen: 4.6 - 4 * 0.5 < 3
        ctrl.observe((0.5 * (k + 1), 1.75, 0.0), False, [], 0.02)
    assert ctrl.declined


def test_an_unconfirmed_goal_keeps_the_car_in_its_lane():
    """Below the commit evidence the car holds its lane (slowly) where the path would leave it."""
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    _sight(ctrl, (0.0, 1.75, 0.0), REGION, 0.97)         # 3.5: a goal, not enough to commit (4)
    assert not ctrl.declined and not ctrl.state.latched
    start = ctrl.merge_start()
    ego = (start + 0.5, 1.75, 0.0)
    a = ctrl.act(ego, 7.0)
    assert not ctrl.state.latched and a[0] < 0 and abs(a[1]) < 0.05     # braking, straight
    ctrl.observe(ego, True, [Camera(CAM).project_ground(Camera(CAM).pose(*ego), REGION)[0]], 0.9)
    ctrl.act(ego, 3.0)
    assert ctrl.state.latched


def test_the_stop_pose_moves_clear_of_an_obstacle():
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    ctrl.state.obstacles = np.array([[33.0, 6.0], [34.0, 6.1]])     # the nose of something beside the region
    u, v = ctrl._clear_stop(33.0, 4.9, 1.75, 1.0, 0.0)
    assert u == 33.0 and v < 4.9 and 6.0 - (v + 1.0) >= ctrl.cfg.body_margin_m - 1e-9
    ctrl.state.obstacles = np.array([[60.0, 6.0]])                  # nothing in the way: unchanged
    assert ctrl._clear_stop(33.0, 4.9, 1.75, 1.0, 0.0) == (33.0, 4.9)


def test_the_stop_pose_keeps_room_ahead_for_rolling_past_it():
    """A parked car's rear just beyond the body margin still counts: the car may roll past its stop."""
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    cfg = ctrl.cfg
    rear = 33.0 + 2.5 + cfg.body_margin_m + 0.3                    # clear by the margin, not by the overshoot
    ctrl.state.obstacles = np.array([[rear, 4.9], [rear, 5.5]])
    u, v = ctrl._clear_stop(33.0, 4.9, 1.75, 1.0, 0.0)
    assert (u, v) != (33.0, 4.9)
    assert not footprint_touches(ctrl.state.obstacles, (u, v), (1.0, 0.0), cfg.body_margin_m, cfg.stop_overshoot_m)
    ctrl.state.obstacles = np.array([[33.0 - 2.5 - cfg.body_margin_m - 0.3, 4.9]])   # behind: the margin suffices
    assert ctrl._clear_stop(33.0, 4.9, 1.75, 1.0, 0.0) == (33.0, 4.9)


def _swept_hits(path, stop, obstacles, margin):
    """Obstacle points inside the car's footprint anywhere along the path up to the stop."""
    from policies.ground_geometry import CAR_LENGTH, CAR_WIDTH
    from policies.path_tracking import distance_along
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*(path[1:] - path[:-1]).T))])
    end = distance_along(path, path[0], stop)
    hits = 0
    for t in np.arange(0.0, end + 1e-9, 0.25):
        p = np.array([np.interp(t, d, path[:, 0]), np.interp(t, d, path[:, 1])])
        q = np.array([np.interp(t + 0.1, d, path[:, 0]), np.interp(t + 0.1, d, path[:, 1])])
        tang = (q - p) / max(np.linalg.norm(q - p), 1e-9)
        rel = obstacles - p
        du, dv = rel @ tang, rel @ np.array([-tang[1], tang[0]])
        hits += int(((np.abs(du) < CAR_LENGTH / 2 + margin) & (np.abs(dv) < CAR_WIDTH / 2 + margin)).sum())
    return hits


def test_a_path_that_would_cut_into_an_obstacle_is_changed_to_clear_it():
    """A region predicted beyond a parked car whose S-curve sweeps over the car:
    the S ends nearer the lane if that clears the car, otherwise the car stops
    in its lane before the S; either way the swept footprint stays clear."""
    from policies.controller import GoalHypothesis
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    goal = GoalHypothesis(np.array([30.0, 5.0]), 0.0, 1.0, 3, 20.0, np.array([6.0, 2.5]), (3.8, 6.2), 5.0)
    ctrl.state.obstacles = np.zeros((0, 2))
    path, stop = ctrl._plan((0.0, 1.75, 0.0), goal)
    assert stop[0] > 28.0 and stop[1] > 4.0                # nothing seen: the stop is in the region
    margin = ctrl.cfg.path_margin_m
    for y0, y1, expect_in_lane in ((4.6, 5.8, False), (3.2, 5.8, True)):
        car = np.array([[x, y] for x in np.linspace(20.0, 24.5, 10) for y in np.linspace(y0, y1, 5)])
        assert _swept_hits(path, stop, car, margin) > 0  # the unobstructed plan would cut into it
        ctrl.state.obstacles = car
        path2, stop2 = ctrl._plan((0.0, 1.75, 0.0), goal)
        assert _swept_hits(path2, stop2, car, margin) == 0
        if expect_in_lane:                                 # no S clears it: stop in the lane before it
            assert abs(stop2[1] - 1.75) < 0.3 and stop2[0] < 20.0
        else:                                              # a shallower S clears it
            assert stop2[0] > 28.0 and 1.75 + 0.5 <= stop2[1] < stop[1]
    ctrl.state.obstacles = np.array([[x, 14.0] for x in np.linspace(20.0, 24.5, 10)])   # far off the path
    assert np.allclose(ctrl._plan((0.0, 1.75, 0.0), goal)[1], stop)


def _roll(ctrl, x, speed, seconds, dt=0.2):
    """Drive straight along the lane (y = 1.75) with the controller's acceleration, no new sightings."""
    for _ in range(int(seconds / dt)):
        a = ctrl.act((x, 1.75, 0.0), speed)
        speed = max(0.0, speed + float(a[0]) * ACCEL_RANGE * dt)
        x += speed * dt
        if ctrl.arrived:
            break
    return x, speed


def test_a_close_goal_below_the_commit_evidence_is_not_latched_and_is_dropped_once_passed():
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    _sight(ctrl, (27.0, 1.75, 0.0), REGION, 0.97)        # 6.8 m away: a goal, evidence 3.5 < 5
    assert not ctrl.declined and not ctrl.state.latched
    x, speed = _roll(ctrl, 27.0, 5.0, 4.0)
    assert not ctrl.state.latched and not ctrl.arrived and speed > 1.0
    ctrl.observe((x, 1.75, 0.0), False, [], 0.01)         # the region is behind the car now
    assert x > 34.0 and ctrl.declined


def test_a_goal_that_vanishes_close_is_latched_only_when_sure():
    for p, n, latched in ((0.97, 1, False), (0.97, 2, True)):
        ctrl = GoalController(CAM)
        ctrl.reset(lane_y=1.75)
        for k in range(n):
            _sight(ctrl, (20.0 + k, 1.75, 0.0), REGION, p)   # 3.5 per sighting: 3.5 or 7.0
        for k in range(2):                                   # looking away: out of view, no misses
            ctrl.observe((22.0 + k, 1.75, -0.9), False, [], 0.01)
        assert ctrl.state.latched is latched
        assert ctrl.declined is False


def test_a_goal_in_the_own_lane_is_not_stopped_at_without_commit_evidence():
    lane_region = np.array([[30.0, 0.2], [36.0, 0.2], [36.0, 3.3], [30.0, 3.3]])
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    _sight(ctrl, (0.0, 1.75, 0.0), lane_region, 0.97)    # a goal the path reaches without leaving the lane
    assert ctrl.merge_start() is None and not ctrl.declined
    x, speed = _roll(ctrl, 0.0, 7.0, 12.0)
    assert not ctrl.arrived and speed > 1.0 and x > 36.0
    ctrl2 = GoalController(CAM)                          # the same goal, sure: the car stops in it
    ctrl2.reset(lane_y=1.75)
    for k in range(2):
        _sight(ctrl2, (float(k), 1.75, 0.0), lane_region, 0.97)
    x, speed = _roll(ctrl2, 1.0, 7.0, 20.0)
    assert ctrl2.arrived and 30.0 < x < 36.0


def test_an_unconfirmed_bay_does_not_swing_the_car_out_of_its_lane():
    """The swing across the aisle before a bay leaves the lane: it waits for the commit evidence too."""
    bay = np.array([[31.1, 4.0], [33.9, 4.0], [33.9, 9.6], [31.1, 9.6]])
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=0.0, bays=True)
    _sight(ctrl, (0.0, 0.0, 0.0), bay, 0.97)             # evidence 3.5: a goal, not enough to commit (5)
    assert not ctrl.declined and ctrl.is_across(ctrl.state.goal)
    start = ctrl.merge_start()
    assert start is not None and start < 31.1 - ctrl.cfg.turn_radius_m - 3.0   # the swing starts before the arc
    ego = (start + 0.5, 0.0, 0.0)
    a = ctrl.act(ego, 4.0)
    assert not ctrl.state.latched and abs(a[1]) < 0.02                       # straight on in the lane
    _sight(ctrl, ego, bay, 0.97)                                            # 7.0: sure now
    a = ctrl.act(ego, 4.0)
    assert abs(a[1]) > 0.02                                                 # the swing begins


def test_a_sure_goal_out_of_view_is_kept_a_weak_one_is_dropped():
    """Frames that cannot see a goal (the car swings away before a bay) do not decline a sure one."""
    for n, kept in ((2, True), (1, False)):
        ctrl = GoalController(CAM)
        ctrl.reset(lane_y=1.75)
        for k in range(n):
            _sight(ctrl, (float(k), 1.75, 0.0), REGION, 0.97)    # evidence 7.0 (sure) or 3.5 (weak)
        for k in range(ctrl.cfg.decline_frames):                 # looking away, 30 m off: no latch, no miss
            ctrl.observe((2.0 + 0.1 * k, 1.75, -0.9), False, [], 0.01)
        assert ctrl.declined is (not kept) and not ctrl.state.latched


def test_one_frame_is_one_sighting_however_many_polygons_it_has():
    """Two polygons of one frame on one region (a region split in two) add its evidence once."""
    cam = Camera(CAM)
    ego = (0.0, 1.75, 0.0)
    halves = [REGION[:, :] * 1.0, REGION.copy()]
    halves[0][[1, 2], 0] = 33.0        # 30-33 m
    halves[1][[0, 3], 0] = 33.0        # 33-36 m
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    ctrl.observe(ego, True, [cam.project_ground(cam.pose(*ego), h)[0] for h in halves], 0.97)
    assert len(ctrl.state.hypotheses) == 1
    hyp = ctrl.state.hypotheses[0]
    assert hyp.evidence == pytest.approx(np.log(0.97 / 0.03)) and hyp.hits == 1
    assert not ctrl._sure(hyp)                          # one frame never commits the car


def test_a_bay_sure_too_late_for_the_swing_is_passed_not_entered():
    """Sure only where the swing across the aisle would be tighter than the car can follow: the car
    keeps its lane and passes the bay (a decline); sure early, it swings as usual."""
    bay = np.array([[31.1, 4.0], [33.9, 4.0], [33.9, 9.6], [31.1, 9.6]])
    for x0, enters in ((18.0, False), (0.0, True)):
        ctrl = GoalController(CAM)
        ctrl.reset(lane_y=0.0, bays=True)
        for k in range(2):
            _sight(ctrl, (x0 + k, 0.0, 0.0), bay, 0.97)     # evidence 7.0: sure
        assert ctrl.is_across(ctrl.state.goal) and ctrl._sure(ctrl.state.goal)
        ego = (max(x0 + 1.0, ctrl.merge_start() + 0.5), 0.0, 0.0)
        a = ctrl.act(ego, 3.0)
        assert bool(abs(a[1]) > 0.02) is enters                # the swing begins, or straight on
        assert not ctrl.state.latched
        assert bool(ctrl.state.swing_radius >= ctrl.cfg.min_swing_radius_m) is enters
        if not enters:
            x = ego[0]
            for _ in range(40):                            # rolls on in the lane, past the bay
                a = ctrl.act((x, 0.0, 0.0), 3.0)
                assert abs(a[1]) < 0.02
                x += 0.6
            ctrl.observe((x, 0.0, 0.0), False, [], 0.01)
            assert x > 34.0 and ctrl.declined and not ctrl.arrived


def test_the_stop_pose_backs_up_inside_the_region_before_leaving_it_sideways():
    """Something at the region's front end: moving 1.5 m towards the lane would clear it but take the
    car's centre out of the region (3.5-6.3 m across), so the stop backs up inside the region instead."""
    ctrl = GoalController(CAM)
    ctrl.reset(lane_y=1.75)
    cfg = ctrl.cfg
    ctrl.state.obstacles = np.array([[35.35, 4.4], [35.6, 5.0]])      # a pedestrian at the front end
    u, v = ctrl._clear_stop(34.0, 4.5, 1.75, 1.0, 0.0, (3.5, 6.3))
    assert v == 4.5 and 34.0 - cfg.max_clearance_back_m <= u < 34.0
    assert not footprint_touches(ctrl.state.obstacles, (u, v), (1.0, 0.0), cfg.body_margin_m, cfg.stop_overshoot_m)
    u2, v2 = ctrl._clear_stop(34.0, 4.5, 1.75, 1.0, 0.0)               # region span unknown: sideways
    assert u2 == 34.0 and v2 < 3.5

