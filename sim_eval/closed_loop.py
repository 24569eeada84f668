"""Closed-loop episodes: ground the instruction, drive there with the goal
controller, and classify how the episode ended (docs/closed-loop.md).

The episode steps the family's shipped Gymnasium env (`gym.make(env_id)`, in
its `observe=False` mode: no observation rendered that the loop would not
read), so what is measured is what a user of the env gets. Every
`ground_every` control steps the runner renders the camera frame, asks the
policy, scores the answer against that frame's ground truth and updates the
controller. Outcomes: success, wrong_stop, missed, declined, false_stop,
collision, offroad, timeout. `run_episode` reads as its steps: set up,
ground, control step, stop outcome, finish.
"""
from __future__ import annotations

import concurrent.futures as futures
import math
from dataclasses import dataclass, field, replace

import gymnasium as gym
import numpy as np

from envs.config import ConfigError
from envs.families import get_family
from envs.registration import register_envs
from envs.spec import ScenarioSpec
from policies.base import Policy
from policies.controller import ControllerConfig, GoalController
from sim_eval.open_loop import EvalSample, make_observation
from sim_eval.failures import InvalidPrediction, PolicyTimeout, classify_exception, meta_error
from sim_eval.frame_needs import loop_needs, policy_view
from sim_eval.metrics.temporal import episode_temporal
from sim_eval.phase_timing import PhaseClock
from sim_eval.records import EpisodeRow, FrameRecord
from sim_eval.rows import OUTCOMES, row_polygons  # noqa: F401 (OUTCOMES: also closed_loop's name)
from sim_eval.scoring import score
from sim_eval.solvability import amodal_polygons, row_fields
from sim_eval.stress.apply import Motion, Stressor
from sim_eval.stress.camera import episode_camera
from sim_eval.stress.conditions import parse_stress
from sim_eval.stress.decoy import decoy_frame_fn

STOP_SPEED = 0.5


@dataclass(frozen=True)
class LoopConfig:
    ground_every: int = 2            # control steps between groundings
    policy_timeout_s: float = 30.0
    camera_width: int | None = None  # override the scenarios' camera resolution
    camera_height: int | None = None
    controller: ControllerConfig = ControllerConfig()
    pass_margin_m: float = 15.0      # a decline ends once the ego is this far past every landmark
    stress: tuple = ()               # stress conditions (canonical NAME[:SEVERITY]) on what the policy receives
    render_at_policy_resolution: bool = True    # the policy's frame rendered at its resolution: frame_needs.PolicyView

    def __post_init__(self) -> None:
        """Checked where it enters (the CLI checks the flags first): a bad value is a ConfigError."""
        t = self.policy_timeout_s
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or not 0 < t <= 3600:
            raise ConfigError("policy_timeout_s", f"{t!r} is out of range; allowed: > 0 and <= 3600 seconds")
        if isinstance(self.ground_every, bool) or not isinstance(self.ground_every, int) or self.ground_every < 1:
            raise ConfigError("ground_every", f"{self.ground_every!r} is out of range; allowed: a positive integer")
        if not (isinstance(self.pass_margin_m, (int, float)) and math.isfinite(self.pass_margin_m)
                and 0 <= self.pass_margin_m <= 1000):
            raise ConfigError("pass_margin_m", f"{self.pass_margin_m!r} is out of range; allowed: 0 to 1000")
        object.__setattr__(self, "stress", parse_stress(list(self.stress)).labels)   # unknown name: UserError


def scenario_type(spec: ScenarioSpec) -> str:
    n = len(spec.targets)
    return "no-target" if n == 0 else ("single-target" if n == 1 else "multi-target")


def _call(fn, timeout: float, pool, *args):
    """`fn(*args)` (a policy's `submit`, or the answer it returned) within
    `timeout` seconds. In the main thread an interval timer interrupts a hung
    call (torch's CPU kernels run at full speed in the main thread, slower in a
    helper thread: docs/performance.md); elsewhere a given thread pool enforces
    the timeout."""
    import signal
    import threading
    if pool is None and timeout and threading.current_thread() is threading.main_thread() \
            and hasattr(signal, "setitimer"):
        def _alarm(signum, frame):
            raise PolicyTimeout(f"policy did not answer within {timeout:g} s")
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            return fn(*args)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    if pool is None:
        return fn(*args)
    fut = pool.submit(fn, *args)
    try:
        return fut.result(timeout=timeout)
    except futures.TimeoutError:
        raise PolicyTimeout(f"policy did not answer within {timeout:g} s") from None


def _checked(pred):
    """A policy must return a Prediction; anything else is a policy error."""
    from policies.base import Prediction
    if not isinstance(pred, Prediction):
        raise InvalidPrediction(f"policy returned {type(pred).__name__}, not a Prediction")
    return pred


@dataclass
class _Episode:
    """What one episode carries between its steps: the env and what the loop
    built around it, and what it has recorded so far."""

    spec: ScenarioSpec
    policy: Policy
    cfg: LoopConfig
    pool: object
    clock: PhaseClock
    row: EpisodeRow
    etype: str
    env: gym.Env | None = None
    scene: object = None
    renderer: object = None
    dt: float = 0.0
    ctrl: GoalController | None = None
    stressor: Stressor | None = None
    decoy: object = None
    pview: object = None
    needs: object = None
    last_x: float = 0.0
    frames: list = field(default_factory=list)
    goal_trace: list = field(default_factory=list)
    trajectory: list = field(default_factory=list)
    outcome: str | None = None
    status: str = "ok"
    error: str | None = None
    calls: int = 0                      # policy calls made
    errors_by_class: dict = field(default_factory=dict)   # failed calls by reason class
    first_failure: tuple | None = None  # (class, message) of the first failed call
    hard: bool = False                  # a call raised: the episode ended there
    t_goal: float | None = None
    commit_step: int | None = None      # the control step the controller committed (latched)

    @property
    def world(self):
        return self.env.unwrapped.world


def run_episode(spec: ScenarioSpec, policy: Policy, cfg: LoopConfig = LoopConfig(), pool=None) -> dict:
    """One episode; returns its row (never raises for policy or simulation faults)."""
    clock = PhaseClock()
    row = _row_start(spec, policy, cfg)
    if cfg.camera_width and cfg.camera_height:
        spec = replace(spec, camera=replace(spec.camera, width=cfg.camera_width, height=cfg.camera_height))
    spec = episode_camera(spec, cfg.stress, row)   # camera_jitter / camera_mount: the episode's true camera
    ep = _Episode(spec, policy, cfg, pool, clock, row, scenario_type(spec))
    try:
        _set_up(ep)
    except Exception as exc:
        if ep.env is not None:
            ep.env.close()
        clock.lap("sim")
        return row.ended("sim_error", f"{type(exc).__name__}: {exc}", clock.fields()).to_json()
    _set_up_control(ep)
    step = 0
    for step in range(spec.max_steps):
        clock.lap("sim")                # the outcome checks of the last step
        ego, speed = _pose(ep)
        if step % cfg.ground_every == 0 and not ep.ctrl.state.latched and not _ground(ep, step, ego, speed):
            break                       # the policy call raised: the episode ends here
        if not _control_step(ep, step, ego, speed):
            break                       # the simulation raised
        ep.outcome = _stop_outcome(ep, step)
        if ep.outcome is not None:
            break
    else:
        ep.outcome = ("declined" if ep.etype == "no-target" else "missed") if ep.ctrl.declined else "timeout"
    return _finish(ep, step)


def _row_start(spec: ScenarioSpec, policy: Policy, cfg: LoopConfig) -> EpisodeRow:
    """The row's identity fields, known before the episode runs."""
    return EpisodeRow.start(spec, scenario_type(spec), policy.name, policy.requirements.ground_truth, cfg.stress)


def _set_up(ep: _Episode) -> None:
    """The family's Gymnasium env, reset to the scenario (no observation: the
    loop renders only what it reads), and the solvability fields of the row."""
    spec = ep.spec
    register_envs()
    ep.env = gym.make(get_family(spec.family).env_id, camera=spec.camera, observe=False, reuse_frame_buffers=True)
    ep.env.reset(seed=int(spec.seed), options={"scenario": spec})
    env = ep.env.unwrapped
    ep.scene, ep.renderer = env.scene, env.renderer
    ep.clock.lap("sim")
    ep.row.update(row_fields(ep.scene, spec.camera, spec.ego.speed_mps, ep.renderer))   # sim_eval.solvability
    ep.clock.lap("render")


def _set_up_control(ep: _Episode) -> None:
    """The controller, the policy's reset, the stress conditions and what each frame must render."""
    spec, cfg, scene, policy = ep.spec, ep.cfg, ep.scene, ep.policy
    ep.dt = 1.0 / ep.world.config["policy_frequency"]
    ep.ctrl = GoalController(spec.camera, cfg.controller, ep.dt)
    ep.ctrl.reset(lane_y=scene.ego_start[1], road_heading=scene.road_heading,
                  bays=get_family(spec.family).has_bays)
    policy.reset()
    ep.stressor = Stressor(cfg.stress, spec.id, spec.camera.fov_deg) if cfg.stress else None
    if ep.stressor is not None and ep.stressor.stress.has("shuffled_image"):
        ep.decoy = decoy_frame_fn(spec)
    if ep.stressor is not None and ep.stressor.instruction(spec.instruction) != spec.instruction:
        ep.row.policy_instruction = ep.stressor.instruction(spec.instruction)
    ep.pview = policy_view(policy.requirements, spec.camera, cfg.render_at_policy_resolution, spec.appearance,
                           shading=ep.stressor is not None and ep.stressor.appearance is not None)
    ep.needs = loop_needs(policy.requirements, ep.ctrl, spec.camera.height, spec.camera.width, ep.pview is not None,
                          whole_buffers=bool(cfg.stress))   # stress conditions read whole frames
    ep.last_x = max([lm.x for lm in scene.landmarks] + [r.center[0] for r in scene.regions] + [scene.ego_start[0]])
    ep.clock.lap("control")


def _pose(ep: _Episode) -> tuple[tuple[float, float, float], float]:
    """The ego's pose and speed now, recorded in the trajectory."""
    v = ep.world.vehicle
    ego = (float(v.position[0]), float(v.position[1]), float(v.heading))
    speed = float(v.speed)
    ep.trajectory.append([round(ego[0], 3), round(ego[1], 3), round(ego[2], 4), round(speed, 3)])
    return ego, speed


def _ground(ep: _Episode, step: int, ego, speed: float) -> bool:
    """One grounding: render, ask the policy, score its answer against the
    frame's ground truth, update the controller. False if the call raised.
    A policy fed from its own view gets its call before the scenario's frame
    is rendered (`Policy.submit`), so a remote policy computes meanwhile."""
    spec, policy, clock, scene, cfg = ep.spec, ep.policy, ep.clock, ep.scene, ep.cfg
    movers = ep.env.unwrapped.movers()
    frame, submit_ms = None, 0.0
    if ep.pview is not None and ep.stressor is None and not policy.requirements.ground_truth:   # the view alone
        obs = ep.pview.observation(spec.instruction, scene, ego, movers, f"{spec.id}@{step}")
        sx, sy = ep.pview.scale
    else:
        frame, sample = _frame_sample(ep, step, ego, speed, movers)
        obs, sx, sy = make_observation(sample, policy)
    clock.lap("render")
    ep.calls += 1
    try:
        answer = _call(policy.submit, cfg.policy_timeout_s, ep.pool, obs)
        if frame is None:
            submit_ms = clock.lap("policy")
            frame = ep.renderer.render(scene, ego, movers, needs=ep.needs)
            clock.lap("render")
        pred = _checked(_call(answer, cfg.policy_timeout_s, ep.pool))
        if sx != 1.0 or sy != 1.0:
            pred = pred.scaled(sx, sy)
    except Exception as exc:
        clock.lap("policy")
        cls = classify_exception(exc)
        ep.errors_by_class[cls] = ep.errors_by_class.get(cls, 0) + 1
        ep.first_failure = ep.first_failure or (cls, f"{type(exc).__name__}: {exc}")
        ep.hard = True
        return False
    failed = meta_error(pred)       # answered (as no-target) but the call failed: counted, scored as is
    if failed is not None:
        ep.errors_by_class[failed] = ep.errors_by_class.get(failed, 0) + 1
        meta = pred.meta or {}
        ep.first_failure = ep.first_failure or (failed, str(meta.get("mllm_error") or meta.get("mllm_status")
                                                            or failed))
    policy_ms = clock.lap("policy") + submit_ms      # the loop's wait for the policy, not the render between
    fields, _ = score(pred, frame.gt_mask, frame.frame_type != "no-target")
    distance = min((r.distance_m for r in frame.present_regions), default=None)
    ep.frames.append(FrameRecord.scored(step, frame.frame_type, fields, pred.exist_prob, distance,
                                        policy_ms, row_polygons(pred.polygons), failed))
    if "server_ms" in (pred.meta or {}):      # a remote policy: the server's own time beside ours
        ep.frames[-1].server_ms = pred.meta["server_ms"]
    clock.lap("scoring")
    ctrl = ep.ctrl
    ctrl.observe(ego, fields["pred_exists"], list(pred.polygons or []), float(pred.exist_prob), depth=frame.depth)
    ep.frames[-1].ctrl = ctrl.phase              # the controller's state after this grounding
    if ctrl.state.goal is not None:
        ep.goal_trace.append([step, round(float(ctrl.state.goal.xy[0]), 3), round(float(ctrl.state.goal.xy[1]), 3)])
    return True


def _frame_sample(ep: _Episode, step: int, ego, speed: float, movers) -> tuple:
    """The scenario's frame and the sample the policy's observation is made
    from (the frame itself, or the policy's view; stress conditions applied)."""
    spec, policy, scene = ep.spec, ep.policy, ep.scene
    frame = ep.renderer.render(scene, ego, movers, needs=ep.needs)
    prgb, pdepth, proad = (frame.rgb, frame.depth, frame.road) if ep.pview is None else \
        ep.pview.render(scene, ego, movers)
    present = frame.present_regions
    gt_polys = [p for r in present for p in r.visible_polygons()] if policy.requirements.ground_truth else []
    sample = EvalSample(f"{spec.id}@{step}", frame.frame_type, spec.family, spec.instruction, prgb,
                        pdepth, proad, frame.gt_mask, gt_polys, spec.camera,
                        min((r.distance_m for r in present), default=None),
                        amodal_polygons(frame) if policy.requirements.ground_truth else None)
    if ep.stressor is not None:     # the policy's copy only: GT, depth and the controller's inputs stay exact
        yaw_rate = _yaw_rate(ep.trajectory, ep.dt)
        sample = ep.stressor.sample(sample, step, Motion(abs(speed), yaw_rate), ep.decoy, phase_m=ego[0])
    return frame, sample


def _control_step(ep: _Episode, step: int, ego, speed: float) -> bool:
    """The controller's action, one env step. False if the simulation raised."""
    action = ep.ctrl.act(ego, speed)
    if ep.commit_step is None and ep.ctrl.state.latched:
        ep.commit_step = step
    ep.clock.lap("control")
    try:
        ep.env.step(action)
    except Exception as exc:
        ep.status, ep.error = "sim_error", f"{type(exc).__name__}: {exc}"
        ep.clock.lap("sim")
        return False
    ep.clock.lap("sim")
    return True


def _stop_outcome(ep: _Episode, step: int) -> str | None:
    """How the episode ended at this step (docs/closed-loop.md), or None if it goes on."""
    v = ep.world.vehicle
    pos = np.array(v.position, dtype=float)
    if v.crashed:
        return "collision"
    if not ep.scene.is_road(pos):
        return "offroad"
    if ep.ctrl.arrived and abs(v.speed) < STOP_SPEED:
        if ep.etype == "no-target":
            return "false_stop"
        if any(r.contains(pos) for r in ep.scene.regions):
            ep.t_goal = (step + 1) * ep.dt
            return "success"
        return "wrong_stop"
    if ep.ctrl.declined and pos[0] > ep.last_x + ep.cfg.pass_margin_m:
        return "declined" if ep.etype == "no-target" else "missed"
    return None


def _finish(ep: _Episode, step: int) -> dict:
    """Close the env and complete the row: status, counts, final state, traces, temporal metrics, timings."""
    scene, clock, row, dt = ep.scene, ep.clock, ep.row, ep.dt
    v = ep.world.vehicle
    pos = np.array(v.position, dtype=float)
    final_d = min((float(np.hypot(*(r.center - pos))) for r in scene.regions), default=None)
    ep.env.close()
    clock.lap("sim")
    status, error, error_class = ep.status, ep.error, None
    if ep.first_failure is not None and status == "ok":
        status, (error_class, error) = "policy_error", ep.first_failure
    row.update({
        "status": status, "error": error, "error_class": error_class,
        "outcome": ep.outcome if status == "ok" or (status == "policy_error" and not ep.hard) else None,
        "policy_calls": ep.calls, "failed_calls": sum(ep.errors_by_class.values()),
        "error_classes": ep.errors_by_class,
        "steps": step + 1, "sim_time_s": round((step + 1) * dt, 3), "time_to_goal_s": ep.t_goal,
        "final_distance_m": None if final_d is None else round(final_d, 3),
        "final_speed_mps": round(float(v.speed), 3), "crashed": bool(v.crashed),
        "target_distance_m": _initial_target_distance(scene),
        "frames": ep.frames, "goal_trace": ep.goal_trace, "trajectory": ep.trajectory,
        "regions": [np.round(r.polygon, 3).tolist() for r in scene.regions], "commit_step": ep.commit_step,
    })
    row.temporal = episode_temporal([f.to_json() for f in ep.frames], ep.trajectory, ep.goal_trace, row.regions,
                                    ep.spec.camera, ep.commit_step, dt, ep.etype == "no-target").to_dict()
    clock.lap("scoring")
    return row.update(clock.fields()).to_json()


def _yaw_rate(trajectory: list, dt: float) -> float:
    """rad/s from the last two recorded headings (0 at the start)."""
    if len(trajectory) < 2:
        return 0.0
    d = trajectory[-1][2] - trajectory[-2][2]
    return float((d + math.pi) % (2 * math.pi) - math.pi) / dt


def _initial_target_distance(scene) -> float | None:
    x, y, _ = scene.ego_start
    ds = [float(math.hypot(r.center[0] - x, r.center[1] - y)) for r in scene.regions]
    return round(min(ds), 3) if ds else None
