"""The goal controller: turns predicted polygons into continuous driving
actions (docs/closed-loop.md).

Each grounding step, every predicted polygon is back-projected to the flat
ground (camera height and pitch known) giving a ground polygon; its centroid
and principal axis are one goal measurement. Measurements are fused over frames
into goal hypotheses weighted by 1/range^2 (back-projection error grows with
the square of the distance), the nearest confident hypothesis ahead is pursued,
and it is latched once close (or once it leaves the view). Latching, leaving
the lane and braking for a stop in the lane all commit the car, and each needs
the commit evidence: a goal believed less firmly is passed in the lane and
dropped (a decline). One frame is one sighting of a region, however many
polygons it has there. A bay that becomes sure only when the swing across the
aisle before it would be tighter than the car can follow is passed too. The
car keeps its lane until it is near, then follows a planned path into the
region: an S-curve
for regions along the road, a straight-arc-straight turn for bays across it,
with a speed profile that stops at the goal. With no target it keeps its lane
at cruise speed and never stops (a decline). Actions are highway-env
ContinuousAction values in [-1, 1]. The geometry it stands on lives beside it:
`policies.ground_geometry` (image to ground, obstacle points, the footprint)
and `policies.path_tracking` (the S, distances along a path, the tracker).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from envs.camera import Camera
from envs.config import ConfigError, check_range
from envs.spec import CameraSpec
from policies.ground_geometry import footprint_touches, ground_polygon, obstacle_points, polygon_centroid_axis
from policies.path_tracking import closest_index, distance_along, s_curve, s_radius, track

ACCEL_RANGE = 5.0              # highway-env ContinuousAction: [-5, 5] m/s^2
STEER_RANGE = math.pi / 4      # [-pi/4, pi/4]

# upper bounds of ControllerConfig values, by unit (the first matching suffix) or by name
MAX_BY_SUFFIX = (("_mps2", 10.0), ("_mps", 40.0), ("_m2", 10_000.0), ("_m", 1000.0), ("_s", 60.0),
                 ("_frames", 1000), ("_memory", 1000), ("_hits", 1000), ("_evidence", 100.0))
MAX_BY_NAME = {"min_weight": 1.0, "miss_penalty": 100.0, "decay": 1.0}
MAX_OTHER = 1e6

# fixed parts of the controller (not tuned per run, hence not in ControllerConfig)
DEFAULT_EXIST_PROB = (0.01, 0.99)  # a sighting's existence probability when the policy gives none (no / yes)
SPAN_RANGE_M = 35.0          # a region's across-road span is measured only this close (farther: too coarse)
AHEAD_M = 1.0                # a hypothesis counts as ahead once this far in front of the car
ARC_LEAD_IN_M = 3.0          # the straight between the swing across the aisle and the quarter arc into a bay
ARC_POINTS = 20              # points along the quarter arc
TIGHT_TURN_RADIUS_M = 6.0    # the quarter arc into a bay when the swing before turn_radius_m's would be too tight
                             # (the car's tightest is 5.6 m at full lock: 2.5 m / sin(atan(tan(pi/4) / 2)))
BAY_RUN_OUT_M = 6.0          # the path continues this far into the bay past its stop point
COMMIT_LEAD_M = 1.0          # the car commits this far before the point where its path leaves the lane
APPROACH_ZONE_M = 18.0       # within this distance (along the path) of the stop: at most approach_speed_mps
BAY_ZONE_M = 26.0            # ... and for a bay across the road, at most bay_speed_mps
ARRIVE_M = 0.35              # this close to the stop point the car brakes to a stop
SPEED_GAIN = 1.5             # acceleration per m/s of speed error on the path (m/s^2)
LANE_SPEED_GAIN = 1.0        # ... when keeping the lane


@dataclass(frozen=True)
class ControllerConfig:
    cruise_speed_mps: float = 7.0
    approach_speed_mps: float = 3.0
    decel_mps2: float = 1.6
    latch_distance_m: float = 7.0
    merge_length_m: float = 10.0
    wide_merge_length_m: float = 16.0   # lateral moves over 4 m (crossing a lane)
    turn_radius_m: float = 7.5          # into a bay across the road
    bay_straight_m: float = 2.8         # straight into the bay after the arc
    across_min_depth_m: float = 4.2     # a region this deep across the road is a bay
    bay_max_length_m: float = 3.5       # ... and so is one at most this long along the road (in a lot)
    bay_speed_mps: float = 2.2
    bay_aim_back_m: float = 0.4         # aim this far short (along the road) of the bay centre
    max_prep_offset_m: float = 3.3      # how far across the aisle the car may swing before a bay
    preview_s: float = 0.3              # the tracker aims along the path this far ahead (seconds)
    s_curve_radius_m: float = 9.0       # tightest radius of a lateral S
    min_swing_radius_m: float = 2.0     # a bay whose swing would be tighter (sure too late) is passed
    stop_ahead_m: float = 0.0           # stop this far past the region centre (along the road)
    lane_bias_m: float = 0.4            # aim this much short of the region centre, across the road
    settle_m: float = 3.0               # a lateral S ends this far before the stop point
    max_range_m: float = 70.0           # ignore measurements beyond
    fuse_radius_m: float = 4.0
    min_weight: float = 1.0 / 60.0 ** 2  # one measurement at 60 m
    decay: float = 0.8                  # per grounding step with a detection
    # existence evidence per region, the sum of logit(exist_prob) over its sightings (a miss while
    # it is in view adds logit(p) too, at most miss_penalty): one sighting at p = 0.95 confirms
    confirm_evidence: float = 3.0       # ... a region becomes the goal
    commit_evidence: float = 5.0        # ... the car leaves its lane for it
    miss_penalty: float = 0.5
    max_exist_prob: float = 0.97        # a sighting counts at most logit(this) = 3.5: never commits alone
    decline_frames: int = 4             # consecutive "no target" frames that drop a weak goal
    weak_hits: int = 2                  # a goal seen this often or less is weak
    vanish_latch_m: float = 12.0        # a goal this close that vanishes twice is latched, not dropped
    trust_range_m: float = 12.0         # closer measurements weigh no more than at this range
    min_area_m2: float = 3.0            # plausible region areas on the ground
    max_area_m2: float = 60.0
    lookahead_m: float = 4.0
    # clearance from the depth camera: obstacle points (0.25-2.5 m above the ground, within
    # obstacle_range_m) of the last few frames keep the car's footprint (plus body_margin_m) clear
    depth_clearance: bool = True        # False: ignore the depth buffer (tests, ablation)
    obstacle_range_m: float = 40.0
    obstacle_memory: int = 4            # frames (with a detection) whose obstacle points are kept
    body_margin_m: float = 0.35
    stop_overshoot_m: float = 0.5       # the car may roll this far past its stop point: kept clear too
    max_clearance_shift_m: float = 1.5  # ... moving it towards the lane or back along the road
    max_clearance_back_m: float = 3.0   # ... back along the road, where that keeps it inside the region
    inside_margin_m: float = 0.3        # "inside": the car's centre this far within the region's edge
    path_margin_m: float = 0.15         # the swept footprint along the part of the path off the lane
    path_stop_back_m: float = 1.0       # a blocked path ends in the lane, this far before it leaves it
    max_path_shift_m: float = 1.5       # ... after trying to end the S up to this much nearer the lane
    stop_hold_s: float = 0.6

    def _validate(self, path: str) -> None:
        """Speeds, distances and counts must be positive (evidence levels and margins may be 0),
        and at most the cap of their unit (`MAX_BY_SUFFIX`, else `MAX_OTHER`): a value beyond is a typo."""
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if not math.isfinite(v):
                raise ConfigError(f"{path}.{f.name}" if path else f.name, f"{v!r} is not a finite number")
            cap = MAX_BY_NAME.get(f.name) or next((c for suffix, c in MAX_BY_SUFFIX if f.name.endswith(suffix)),
                                                  MAX_OTHER)
            if abs(v) > cap:
                raise ConfigError(f"{path}.{f.name}" if path else f.name,
                                  f"{v:g} is out of range; allowed: at most {cap:g}")
            if f.name == "stop_ahead_m":      # signed: negative stops short of the region's centre
                continue
            positive = f.name.endswith(("_mps", "_mps2", "_m", "_m2", "_s", "_frames", "_memory")) and not \
                f.name.endswith(("margin_m", "bias_m", "shift_m", "back_m"))
            if v < 0 or (positive and v == 0):
                raise ConfigError(f"{path}.{f.name}" if path else f.name,
                                  f"{v:g} is out of range; allowed: {'> 0' if positive else '>= 0'}")
        check_range(path, "max_exist_prob", self.max_exist_prob, 0.5, 0.999999)
        check_range(path, "decay", self.decay, 1e-9, 1.0)
        if self.commit_evidence < self.confirm_evidence:
            raise ConfigError(f"{path}.commit_evidence" if path else "commit_evidence",
                              f"{self.commit_evidence:g} is below confirm_evidence {self.confirm_evidence:g}; "
                              "allowed: >= confirm_evidence")


@dataclass(frozen=True)
class GoalMeasurement:
    """One predicted polygon on the ground: centroid, principal axis, fusion weight (1/range^2)."""

    xy: np.ndarray
    angle: float
    weight: float
    range_m: float
    extent: np.ndarray              # along / across the road, m
    span: tuple[float, float]       # across-road coordinates covered (empty beyond SPAN_RANGE_M)


@dataclass
class GoalHypothesis:
    xy: np.ndarray
    axis_angle: float      # principal axis of the region, radians (mod pi)
    weight: float
    hits: int = 1
    last_range: float = 0.0
    extent: np.ndarray = field(default_factory=lambda: np.zeros(2))  # along / across the road, m
    across_span: tuple[float, float] = (math.inf, -math.inf)  # union of seen across-road coordinates
    evidence: float = 0.0     # summed existence log-odds (see ControllerConfig.confirm_evidence)

    def update(self, xy: np.ndarray, angle: float, w: float, rng: float, extent: np.ndarray,
               span: tuple[float, float], count: bool = True) -> None:
        """Fuse one measurement; `count`: it is this frame's first sighting of the region (a hit)."""
        tot = self.weight + w
        self.xy = (self.weight * self.xy + w * xy) / tot
        self.extent = np.maximum(self.extent, extent)   # occlusion only ever hides part of a region
        self.across_span = (min(self.across_span[0], span[0]), max(self.across_span[1], span[1]))
        # average axis angles mod pi via doubled angles
        a = self.weight * np.exp(2j * self.axis_angle) + w * np.exp(2j * angle)
        self.axis_angle = float(np.angle(a) / 2)
        self.weight = tot
        self.hits += int(count)
        self.last_range = rng


@dataclass
class ControllerState:
    hypotheses: list[GoalHypothesis] = field(default_factory=list)
    goal: GoalHypothesis | None = None
    latched: bool = False
    no_target_streak: int = 0
    path: np.ndarray | None = None       # (N, 2) polyline to the goal
    stop_xy: np.ndarray | None = None    # where on the path the car stops
    stopped_for: float = 0.0
    arrived: bool = False
    lane_y: float = 0.0
    road_heading: float = 0.0
    bays: bool = True
    obstacles: np.ndarray | None = None  # (N, 2) world xy of the obstacle points remembered (None: rebuild)
    obstacle_frames: list = field(default_factory=list)   # per recent frame with a detection: (N, 2) points
    swing_radius: float = math.inf       # tightest radius of the planned swing before a bay
    swinging: bool = False               # ... which has begun (re-plans on the way are not judged)
    swing_from: tuple[float, float] | None = None   # road (u, v) where that swing left the lane
    turn_radius: float | None = None     # radius of the quarter arc into the bay planned last (None: turn_radius_m)
    swing_turn: float | None = None      # ... kept while the swing before it is under way
    path_blocked: bool = False           # the path planned last touches an obstacle (it stops in the lane)


class GoalController:
    """Stateful controller; call `reset` per episode, `observe` per grounding
    step, `act` per control step."""

    def __init__(self, camera_spec: CameraSpec, config: ControllerConfig | None = None, dt: float = 0.2):
        self.camera = Camera(camera_spec)
        self.cfg = config or ControllerConfig()
        self.dt = dt
        self.state = ControllerState()

    def reset(self, lane_y: float, road_heading: float = 0.0, bays: bool = True) -> None:
        """`bays`: the map has parking bays across the road (a parking lot); on a
        street (False) every region is along the road, however a far region looks."""
        self.state = ControllerState(lane_y=lane_y, road_heading=road_heading, bays=bays)

    # -- perception -> goal ---------------------------------------------
    def observe(self, ego: tuple[float, float, float], exists: bool, polygons: list[np.ndarray],
                exist_prob: float | None = None, depth: np.ndarray | None = None) -> None:
        """One grounding step: the policy's answer for the frame taken at `ego`.
        `exist_prob` (default: 0.99 if `exists` else 0.01) weighs the sighting;
        `depth` (the camera's z-depth, metres) lets the planner keep clear of obstacles."""
        st = self.state
        if st.latched:
            return
        pose = self.camera.pose(*ego)
        if depth is not None and self.cfg.depth_clearance and (exists or st.hypotheses):
            self._remember_obstacles(pose, depth)
        log_odds = self._sighting_log_odds(exists, exist_prob)
        meas = self._measurements(pose, polygons) if exists else []
        if meas:
            self._on_sighting(ego, meas, log_odds)
        else:
            self._on_miss(ego, pose, log_odds)

    def _remember_obstacles(self, pose, depth: np.ndarray) -> None:
        """What stands on the ground, kept for a few frames: what passes out of view still counts."""
        st, cfg = self.state, self.cfg
        st.obstacle_frames = (st.obstacle_frames + [obstacle_points(self.camera, pose, depth,
                                                                    cfg.obstacle_range_m)])[-cfg.obstacle_memory:]
        st.obstacles = None

    def _sighting_log_odds(self, exists: bool, exist_prob: float | None) -> float:
        """The existence evidence of this frame: logit(exist_prob), capped by max_exist_prob."""
        cfg = self.cfg
        p = DEFAULT_EXIST_PROB[bool(exists)] if exist_prob is None or not math.isfinite(exist_prob) else exist_prob
        p = min(max(float(p), 1.0 - cfg.max_exist_prob), cfg.max_exist_prob)
        return math.log(p / (1 - p))

    def _measurements(self, pose, polygons: list[np.ndarray]) -> list[GoalMeasurement]:
        """The predicted polygons as ground measurements (those within range and of a plausible area)."""
        cfg, rh = self.cfg, self.state.road_heading
        along_dir = np.array([math.cos(rh), math.sin(rh)])
        across_dir = np.array([-math.sin(rh), math.cos(rh)])
        meas = []
        for poly in polygons:
            g = ground_polygon(self.camera, pose, poly, cfg.max_range_m)
            if g is None:
                continue
            c, ang, area = polygon_centroid_axis(g)
            if not (cfg.min_area_m2 <= area <= cfg.max_area_m2):
                continue
            rng = float(np.hypot(c[0] - pose.C[0], c[1] - pose.C[1]))
            along, across = g @ along_dir, g @ across_dir
            ext = np.array([np.ptp(along), np.ptp(across)])
            span = (float(across.min()), float(across.max())) if rng < SPAN_RANGE_M else (math.inf, -math.inf)
            meas.append(GoalMeasurement(c, ang, 1.0 / max(rng, cfg.trust_range_m) ** 2, rng, ext, span))
        return meas

    def _on_miss(self, ego, pose, log_odds: float) -> None:
        """A frame without a measurement: evidence against what is in view; the goal may be dropped or latched."""
        st, cfg = self.state, self.cfg
        st.no_target_streak += 1
        for hyp in st.hypotheses:       # not seen though in view: evidence against it
            if self._in_view(pose, hyp.xy):
                hyp.evidence += max(min(log_odds, 0.0), -cfg.miss_penalty)
        if st.goal is not None and st.goal.evidence < cfg.confirm_evidence:
            st.goal, st.path = None, None        # no longer believed
        self._choose_goal(ego)
        if st.goal is not None:
            self._latch_or_drop_unseen(ego, st.goal)

    def _latch_or_drop_unseen(self, ego, goal: GoalHypothesis) -> None:
        """A goal not seen this frame: latched if close and sure (out of view or
        occluded), dropped if weak after decline_frames misses."""
        st, cfg = self.state, self.cfg
        dist = float(np.hypot(goal.xy[0] - ego[0], goal.xy[1] - ego[1]))
        if dist < cfg.vanish_latch_m and st.no_target_streak >= 2 and self._can_commit(goal):
            st.latched = True          # close, sure, and out of view / occluded: commit
        elif (st.no_target_streak >= cfg.decline_frames and goal.hits <= cfg.weak_hits
              and not self._sure(goal)):
            # a weak goal, not sure enough to commit to (a sure one out of view, e.g. during
            # the swing before a bay, is kept: misses in view already lower its evidence)
            st.goal, st.path, st.hypotheses = None, None, []

    def _on_sighting(self, ego, meas: list[GoalMeasurement], log_odds: float) -> None:
        """A frame with measurements: older evidence fades, the measurements are fused, the goal re-chosen."""
        st = self.state
        st.no_target_streak = 0
        for hyp in st.hypotheses:      # evidence fades unless seen again: false positives die out
            hyp.weight *= self.cfg.decay
        self._fuse(meas, log_odds)
        self._choose_goal(ego)

    def _nearest_hypothesis(self, c: np.ndarray) -> GoalHypothesis | None:
        """The hypothesis nearest `c` within fuse_radius_m (the first of equals)."""
        best = None
        for hyp in self.state.hypotheses:
            d = float(np.hypot(*(hyp.xy - c)))
            if d < self.cfg.fuse_radius_m and (best is None or d < best[0]):
                best = (d, hyp)
        return None if best is None else best[1]

    def _fuse(self, meas: list[GoalMeasurement], log_odds: float) -> None:
        """Each measurement joins its nearest hypothesis or starts one; one frame
        is one sighting (one hit, one evidence) per hypothesis, however many polygons it has there."""
        st = self.state
        seen: list[GoalHypothesis] = []
        for m in meas:
            hyp = self._nearest_hypothesis(m.xy)
            first = hyp is None or not any(hyp is h for h in seen)
            if hyp is None:
                hyp = GoalHypothesis(np.asarray(m.xy, float), m.angle, m.weight, 1, m.range_m, m.extent, m.span)
                st.hypotheses.append(hyp)
            else:
                hyp.update(np.asarray(m.xy, float), m.angle, m.weight, m.range_m, m.extent, m.span, count=first)
            if first:
                hyp.evidence += log_odds
                seen.append(hyp)

    def _choose_goal(self, ego) -> None:
        st, cfg = self.state, self.cfg
        x, y, h = ego
        fwd = np.array([math.cos(h), math.sin(h)])
        ahead = [hy for hy in st.hypotheses
                 if hy.weight >= cfg.min_weight and hy.evidence >= cfg.confirm_evidence
                 and float((hy.xy - np.array([x, y])) @ fwd) > AHEAD_M]
        if not ahead:
            if st.goal is not None and float((st.goal.xy - np.array([x, y])) @ fwd) <= AHEAD_M:
                st.goal, st.path = None, None      # passed without committing: a decline
            return
        goal = max(ahead, key=lambda hy: hy.weight)     # the best-supported region ahead
        if goal is not st.goal:
            st.swinging, st.swing_from, st.swing_turn = False, None, None
        st.goal = goal
        st.path, st.stop_xy = self._plan(ego, goal)
        dist = float(np.hypot(*(goal.xy - np.array([x, y]))))
        if dist < cfg.latch_distance_m and self._can_commit(goal):
            st.latched = True      # close and sure (latching commits the car, like leaving the lane)

    def _sure(self, goal: GoalHypothesis) -> bool:
        """Sure enough to commit the car (leave the lane, latch, brake for a stop): commit_evidence."""
        return goal.evidence >= self.cfg.commit_evidence

    def _can_commit(self, goal: GoalHypothesis) -> bool:
        """Sure, and (for a bay) the planned swing before it is one the car can follow: a bay
        that became sure too late is passed rather than entered on a swing it would cut."""
        st = self.state
        return self._sure(goal) and (not self.is_across(goal) or st.swinging
                                     or st.swing_radius >= self.cfg.min_swing_radius_m)

    def _along(self, xy) -> float:
        """A world point's coordinate along the road."""
        rh = self.state.road_heading
        return math.cos(rh) * float(xy[0]) + math.sin(rh) * float(xy[1])

    def _in_view(self, pose, xy: np.ndarray, margin_px: float = 8.0) -> bool:
        uv, _ = self.camera.project_ground(pose, xy)
        u, v = float(uv[0, 0]), float(uv[0, 1])
        if not (math.isfinite(u) and math.isfinite(v)):
            return False
        return margin_px <= u <= self.camera.width - margin_px and margin_px <= v <= self.camera.height - margin_px

    # -- planning ---------------------------------------------------------
    def _plan(self, ego, goal: GoalHypothesis) -> tuple[np.ndarray, np.ndarray]:
        """The path to the goal and its stop point (`_plan_turn`). A bay whose swing across
        the aisle would be tighter than min_swing_radius_m before a quarter arc of
        turn_radius_m (the bay became sure late) is planned with the tighter arc of
        TIGHT_TURN_RADIUS_M, if that makes the swing one the car can follow and its
        swept footprint is clear of obstacles; a swing under way keeps the arc it began with."""
        cfg, st = self.cfg, self.state
        if not self.is_across(goal):
            return self._plan_turn(ego, goal, cfg.turn_radius_m)
        if st.swing_turn is not None:
            st.turn_radius = st.swing_turn
            return self._plan_turn(ego, goal, st.swing_turn)
        st.turn_radius = cfg.turn_radius_m
        plan, radius = self._plan_turn(ego, goal, cfg.turn_radius_m), st.swing_radius
        if radius < cfg.min_swing_radius_m and TIGHT_TURN_RADIUS_M < cfg.turn_radius_m:
            blocked = st.path_blocked
            tight = self._plan_turn(ego, goal, TIGHT_TURN_RADIUS_M)
            if st.swing_radius >= cfg.min_swing_radius_m and not st.path_blocked:
                st.turn_radius = TIGHT_TURN_RADIUS_M
                return tight
            st.swing_radius, st.path_blocked = radius, blocked
        return plan

    def _plan_turn(self, ego, goal: GoalHypothesis, R: float) -> tuple[np.ndarray, np.ndarray]:
        """A polyline for the car's centre to the goal and the stop point on it:
        a cosine S for regions along the road; for bays across it, an S to the
        far side of the aisle, a straight, a quarter arc and a straight in. The
        first candidate whose swept footprint is clear of obstacles is taken."""
        cfg, st = self.cfg, self.state
        x, y, _ = ego
        rh = st.road_heading
        c, s = math.cos(rh), math.sin(rh)
        ux, vy = c * x + s * y, -s * x + c * y
        ug, vg = c * goal.xy[0] + s * goal.xy[1], -s * goal.xy[0] + c * goal.xy[1]
        lane_v = c * st.lane_y
        v0 = lane_v if abs(vy - lane_v) < 0.6 else vy
        if not self.is_across(goal):
            ug += cfg.stop_ahead_m          # more room behind; still well inside a 6 m region
            if abs(vg - v0) > cfg.lane_bias_m:
                vg -= math.copysign(cfg.lane_bias_m, vg - v0)   # keep the body clear of what borders it
            ug, vg = self._clear_stop(ug, vg, v0, c, s, goal.across_span)
            toward = -math.copysign(1.0, vg - v0)

            def candidates():   # a path that cuts into something: end the S nearer the lane
                for k in range(int(cfg.max_path_shift_m / 0.25) + 1):
                    vk = vg + toward * 0.25 * k
                    if k and (vk - v0) * -toward < 0.5:
                        return
                    u, v = s_curve(ux, v0, ug - cfg.settle_m, vk, cfg.s_curve_radius_m, strict=True)
                    # too close for the S at its radius: stop where the path is at the stop's u (mid-S)
                    yield u, v, ug, float(np.interp(ug, u, v)), math.inf
        else:
            side = 1.0 if vg > v0 else -1.0
            lo, hi = goal.across_span
            if hi - lo >= cfg.across_min_depth_m:
                vg = 0.5 * (lo + hi)     # the bay's middle: the deep end is often hidden (centroid biased)
            mouth_v = vg - side * cfg.bay_straight_m
            ug -= cfg.bay_aim_back_m      # the body lags the path in the turn: its front swings forward
            u_arc = ug - R
            th = np.linspace(0, np.pi / 2, ARC_POINTS)
            # swing to the far side of the aisle as far as the arc wants, within reach of the lane
            # (a far, partly seen bay looks shallower), and less if that would touch something there
            want = float(np.clip(mouth_v - side * R, lane_v - cfg.max_prep_offset_m, lane_v + cfg.max_prep_offset_m))

            # a swing under way is re-planned from where it left the lane, not from the car
            # (an S begun afresh from the car on each frame would grow ever tighter)
            su, sv = (ux, v0) if st.swing_from is None else (st.swing_from[0] - 0.5, st.swing_from[1])

            def candidates():
                for k in range(int(cfg.max_path_shift_m / 0.3) + 1):
                    v_start = want + side * 0.3 * k
                    if k and (v_start - (vg - side * R)) * side > 0:
                        return                    # the arc would overshoot the bay
                    u1, v1 = s_curve(su, sv, u_arc - ARC_LEAD_IN_M, v_start, cfg.s_curve_radius_m)
                    keep = u1 < u_arc - (ARC_LEAD_IN_M + 0.05)     # the S up to the straight's start
                    u = np.concatenate([u1[keep], [u_arc - ARC_LEAD_IN_M], u_arc + R * np.sin(th), [ug, ug]])
                    v = np.concatenate([v1[keep], [v_start], v_start + side * R * (1 - np.cos(th)),
                                        [vg, vg + side * BAY_RUN_OUT_M]])
                    yield u, v, ug, vg, s_radius(u_arc - ARC_LEAD_IN_M - u1[1], v_start - sv)
        first = None
        for u, v, gu, gv, radius in candidates():
            xy, stop = self._polyline(u, v, gu, gv, c, s)
            fallback = self._blocked_path_stop(xy, stop, np.array([x, y]), lane_v, c, s)
            if fallback is None:
                st.swing_radius, st.path_blocked = radius, False
                return xy, stop
            if first is None:   # nothing clears: the first, ending in the lane
                first, st.swing_radius = (xy, fallback), radius
        st.path_blocked = True
        return first

    @staticmethod
    def _polyline(u, v, ug: float, vg: float, c: float, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Road coordinates -> world polyline (repeated points dropped) and stop point."""
        xy = np.column_stack([c * np.asarray(u) - s * np.asarray(v), s * np.asarray(u) + c * np.asarray(v)])
        keep = np.concatenate([[True], np.hypot(*(xy[1:] - xy[:-1]).T) > 1e-3])
        return xy[keep], np.array([c * ug - s * vg, s * ug + c * vg])

    def _blocked_path_stop(self, path: np.ndarray, stop: np.ndarray, p: np.ndarray, lane_v: float,
                           c: float, s: float) -> np.ndarray | None:
        """None if the car's swept footprint (plus `path_margin_m`) along the path
        stays clear of the remembered obstacle points where the path is off
        the lane; otherwise a stop in the lane, `path_stop_back_m`
        before the path leaves it: the car never cuts into what it can see (a
        region predicted where a car is parked ends as a stop short of it)."""
        cfg = self.cfg
        obs = self._obstacles()
        if obs is None or not len(obs) or len(path) < 2:
            return None
        i0, _ = closest_index(path, p)
        i1, _ = closest_index(path, stop)
        if i1 <= i0:
            return None
        seg = path[i0:i1 + 2]
        # resample every 0.5 m up to the stop
        d = np.concatenate([[0.0], np.cumsum(np.hypot(*(seg[1:] - seg[:-1]).T))])
        end = distance_along(path, path[i0], stop)
        ts = np.arange(0.0, min(end, d[-1]) + 1e-9, 0.5)
        if len(ts) < 2:
            return None
        pts = np.column_stack([np.interp(ts, d, seg[:, 0]), np.interp(ts, d, seg[:, 1])])
        tang = np.gradient(pts, axis=0)
        tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
        off_lane = np.abs(-s * pts[:, 0] + c * pts[:, 1] - lane_v) > 0.3
        if not off_lane.any():
            return None
        lo, hi = pts[off_lane].min(0) - 4.0, pts[off_lane].max(0) + 4.0
        near = obs[((obs >= lo) & (obs <= hi)).all(1)]
        if not len(near):
            return None
        for k in np.nonzero(off_lane)[0]:
            if footprint_touches(near, pts[k], tang[k], cfg.path_margin_m):
                leave = ts[int(np.argmax(off_lane))]
                j = int(np.searchsorted(ts, leave - cfg.path_stop_back_m, side="right")) - 1
                return pts[max(j, 0)].copy()
        return None

    def _obstacles(self) -> np.ndarray | None:
        """The obstacle points of the last few frames (world xy; None without depth)."""
        st = self.state
        if not self.cfg.depth_clearance:
            return None
        if st.obstacles is None and st.obstacle_frames:
            st.obstacles = np.concatenate(st.obstacle_frames)
        return st.obstacles

    def _clear_stop(self, ug: float, vg: float, v0: float, c: float, s: float,
                    span: tuple[float, float] = (-math.inf, math.inf)) -> tuple[float, float]:
        """Move an along-road stop pose (road coordinates) towards the lane or
        back along the road, whichever clears first, until the car's footprint
        (plus a margin) holds no obstacle point seen lately. Moves towards the
        lane that would take the car's centre out of the region's across-road
        `span` come last: a stop backed up inside the region (up to
        `max_clearance_back_m`) is preferred. Unchanged when nothing is in the
        way or no depth was given."""
        cfg = self.cfg
        obs = self._obstacles()
        if obs is None or not len(obs):
            return ug, vg
        def blocked(u, v):   # the stop pose lies along the road
            return footprint_touches(obs, (c * u - s * v, s * u + c * v), (c, s), cfg.body_margin_m,
                                     cfg.stop_overshoot_m)
        if not blocked(ug, vg):
            return ug, vg
        toward = -math.copysign(1.0, vg - v0) if abs(vg - v0) > 1e-6 else 0.0
        lo, hi = span[0] + cfg.inside_margin_m, span[1] - cfg.inside_margin_m
        if not (math.isfinite(lo) and math.isfinite(hi)):
            lo, hi = -math.inf, math.inf       # span not seen (only measured within 35 m): no limit
        shift, back = cfg.max_clearance_shift_m + 1e-9, cfg.max_clearance_back_m + 1e-9

        def candidates():
            """Poses nearest first, first those that keep the centre inside the region,
            then the moves towards the lane that leave it (and backs beyond `back`)."""
            for first_pass in (True, False):
                for k in range(1, int(round(max(back, shift) / 0.1)) + 1):
                    d = 0.1 * k
                    v = vg + toward * d
                    if toward and abs(vg - v0) > d - 1e-9 and d <= shift and (lo <= v <= hi) is first_pass:
                        yield ug, v
                    if (d <= back) is first_pass and d <= max(back, shift):
                        yield ug - d, vg
        for u, v in candidates():
            if not blocked(u, v):
                return u, v
        return ug, vg

    def is_across(self, goal: GoalHypothesis) -> bool:
        """A bay across the road rather than a region along it: deeper than long and
        deeper than any lane is wide, or too short along the road to hold the car,
        however shallow it looks (a bay whose deep end is hidden behind its parked
        neighbour can look no deeper than long); decided on extents, which occlusion
        can only shrink."""
        cfg = self.cfg
        along, across = goal.extent
        return bool(self.state.bays and ((across > along and across >= cfg.across_min_depth_m)
                                         or along <= cfg.bay_max_length_m))

    def merge_start(self) -> float | None:
        """Along-road coordinate where the path leaves the lane (None without a path)."""
        st = self.state
        if st.path is None:
            return None
        rh = st.road_heading
        c, s = math.cos(rh), math.sin(rh)
        v = -s * st.path[:, 0] + c * st.path[:, 1]
        u = c * st.path[:, 0] + s * st.path[:, 1]
        off = np.nonzero(np.abs(v - v[0]) > 0.05)[0]
        return float(u[off[0] - 1]) if len(off) else None

    # -- control ----------------------------------------------------------
    def act(self, ego: tuple[float, float, float], speed: float) -> np.ndarray:
        """One control step: keep the lane (no goal, or not yet sure at the commit point) or follow the path."""
        st, cfg = self.state, self.cfg
        if st.goal is None or st.path is None:
            return self._lane_keep(ego, speed, cfg.cruise_speed_mps)
        if not st.latched and not self._commit_or_hold(ego):
            # not sure enough to leave the lane, or sure too late to swing before the bay
            # at a radius the car can follow (it would cut into what borders the aisle):
            # hold the lane, slowly, and keep looking (a goal passed is dropped)
            return self._lane_keep(ego, speed, cfg.approach_speed_mps)
        return self._follow_path(ego, speed)

    def _commit_point(self, u_ego: float) -> float:
        """Where along the road the car must be sure: for a bay, where the quarter arc
        begins (or the swing before it, if not yet sure); else where the path leaves
        the lane, or latch_distance_m before a stop in the lane."""
        st, cfg = self.state, self.cfg
        if self.is_across(st.goal):
            # keep refining a bay until the quarter arc begins; the swing across the aisle
            # before it leaves the lane too, so it also waits for the commit evidence
            commit = self._along(st.goal.xy) - (st.turn_radius or cfg.turn_radius_m) - ARC_LEAD_IN_M
            start = self.merge_start()
            if not self._can_commit(st.goal) and start is not None:
                commit = min(commit, start)
            elif start is not None and u_ego >= start - COMMIT_LEAD_M:
                st.swinging = True       # the swing has begun on a path the car can follow
                if st.swing_from is None:
                    st.swing_from = (start, math.cos(st.road_heading) * st.lane_y)
                    st.swing_turn = st.turn_radius
            return commit
        commit = self.merge_start()
        if commit is None:   # the path stays in the lane: committing is braking for the stop
            commit = self._along(st.stop_xy) - cfg.latch_distance_m
        return commit

    def _commit_or_hold(self, ego) -> bool:
        """Latch on the goal at its commit point if sure; False: hold the lane (not there, or not sure)."""
        st = self.state
        u_ego = self._along(ego[:2])
        if not u_ego >= self._commit_point(u_ego) - COMMIT_LEAD_M:
            return True
        if not self._can_commit(st.goal):
            return False
        st.latched = True            # committed: the path leaves the lane / turns in now
        return True

    def _reference_speed(self, remaining: float) -> float:
        """The speed profile along the path: cruise, braking at decel_mps2 to the
        stop, slower near it (APPROACH_ZONE_M, BAY_ZONE_M), 0 on arrival."""
        st, cfg = self.state, self.cfg
        v_ref = min(cfg.cruise_speed_mps, math.sqrt(max(0.0, 2 * cfg.decel_mps2 * max(remaining - 0.2, 0.0))))
        if remaining < APPROACH_ZONE_M:
            v_ref = min(v_ref, cfg.approach_speed_mps)
        if remaining < BAY_ZONE_M and self.is_across(st.goal):
            v_ref = min(v_ref, cfg.bay_speed_mps)
        if remaining < ARRIVE_M or st.arrived:
            v_ref = 0.0
        return v_ref

    def _follow_path(self, ego, speed: float) -> np.ndarray:
        """Track the planned path at the reference speed; stopped for stop_hold_s, the car has arrived."""
        st, cfg = self.state, self.cfg
        x, y, h = ego
        p = np.array([x, y])
        v_ref = self._reference_speed(distance_along(st.path, p, st.stop_xy))
        steer = track(st.path, p, h, preview=cfg.preview_s * abs(speed))
        acc = np.clip(SPEED_GAIN * (v_ref - speed), -ACCEL_RANGE, ACCEL_RANGE)
        if v_ref == 0.0:     # brake firmly (at least 2 m/s^2) while rolling, then hold
            acc = -min(ACCEL_RANGE, max(2.0, 3.0 * speed)) if speed > 0.05 else -0.3 * speed
            if abs(speed) < 0.5:
                st.stopped_for += self.dt
                if st.stopped_for >= cfg.stop_hold_s:
                    st.arrived = True
        return np.array([acc / ACCEL_RANGE, np.clip(steer / STEER_RANGE, -1, 1)], dtype=np.float64)

    def _lane_keep(self, ego, speed, v_ref) -> np.ndarray:
        x, y, h = ego
        rh = self.state.road_heading
        c, s = math.cos(rh), math.sin(rh)
        lane = np.array([-s, c]) * self.state.lane_y
        u = c * x + s * y
        path = np.array([lane + (u - 8.0) * np.array([c, s]), lane + (u + 30.0) * np.array([c, s])])
        steer = track(path, np.array([x, y]), h)
        acc = np.clip(LANE_SPEED_GAIN * (v_ref - speed), -ACCEL_RANGE, ACCEL_RANGE)
        return np.array([acc / ACCEL_RANGE, np.clip(steer / STEER_RANGE, -1, 1)])

    @property
    def declined(self) -> bool:
        return self.state.goal is None

    @property
    def phase(self) -> str:
        """What the controller is doing: searching (no goal), approaching (a goal, not
        yet committed), committed (latched on its goal) or arrived."""
        if self.state.arrived:
            return "arrived"
        if self.state.latched:
            return "committed"
        return "approaching" if self.state.goal is not None else "searching"

    @property
    def arrived(self) -> bool:
        return self.state.arrived
