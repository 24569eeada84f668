"""Closed-loop episodes: ground the instruction, drive there with the goal
controller, and classify how the episode ended (docs/closed-loop.md).

Every `ground_every` control steps the runner renders the camera frame, asks
the policy, scores the answer against that frame's ground truth and updates
the controller. Outcomes: success, wrong_stop, missed, declined, false_stop,
collision, offroad, timeout.
"""
from __future__ import annotations

import concurrent.futures as futures
import math
from dataclasses import dataclass, replace

import numpy as np

from envs.config import ConfigError
from envs.families import family_module
from envs.gym_env import movers_of
from envs.highway import WORLDS
from envs.render import Renderer
from envs.spec import ScenarioSpec
from policies.base import Policy
from policies.controller import ControllerConfig, GoalController
from sim_eval.open_loop import EvalSample, make_observation
from sim_eval.failures import InvalidPrediction, PolicyTimeout, classify_exception, meta_error
from sim_eval.frame_needs import loop_needs, policy_view
from sim_eval.metrics.temporal import episode_temporal
from sim_eval.phase_timing import PhaseClock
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
    render_at_policy_resolution: bool = False   # opt-in, changes the policy's input: frame_needs.PolicyView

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


def _call(policy: Policy, obs, timeout: float, pool):
    """The policy's answer within `timeout` seconds. In the main thread an
    interval timer interrupts a hung call (torch runs at full speed there; in a
    helper thread its CPU kernels ran ~2x slower here); elsewhere a given
    thread pool enforces the timeout."""
    import signal
    import threading
    if pool is None and timeout and threading.current_thread() is threading.main_thread() \
            and hasattr(signal, "setitimer"):
        def _alarm(signum, frame):
            raise PolicyTimeout(f"policy did not answer within {timeout:g} s")
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            return policy.predict(obs)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    if pool is None:
        return policy.predict(obs)
    fut = pool.submit(policy.predict, obs)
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


def run_episode(spec: ScenarioSpec, policy: Policy, cfg: LoopConfig = LoopConfig(), pool=None) -> dict:
    """One episode; returns its row (never raises for policy or simulation faults)."""
    clock = PhaseClock()
    etype = scenario_type(spec)
    row = {"id": spec.id, "family": spec.family, "type": etype, "instruction": spec.instruction,
           "seed": spec.seed, "policy": policy.name, "reads_ground_truth": bool(policy.requirements.ground_truth),
           "stress": list(cfg.stress)}
    if spec.pair is not None:
        row["pair"] = {"id": spec.pair.id, "role": spec.pair.role}
    if cfg.camera_width and cfg.camera_height:
        spec = replace(spec, camera=replace(spec.camera, width=cfg.camera_width, height=cfg.camera_height))
    spec = episode_camera(spec, cfg.stress, row)   # camera_jitter / camera_mount: the episode's true camera
    try:
        family = family_module(spec.family)
        scene = family.build_scene(spec)
        world = WORLDS[spec.family](scene, np.random.default_rng([spec.seed, 11]))
        world.reset(seed=int(spec.seed))
        clock.lap("sim")
        renderer = Renderer(spec.camera, reuse_buffers=True, appearance=spec.appearance)
        row.update(row_fields(scene, spec.camera, spec.ego.speed_mps, renderer))   # sim_eval.solvability
        clock.lap("render")
    except Exception as exc:
        clock.lap("sim")
        return {**row, "status": "sim_error", "error": f"{type(exc).__name__}: {exc}", "outcome": None,
                "frames": [], **clock.fields()}
    dt = 1.0 / world.config["policy_frequency"]
    ctrl = GoalController(spec.camera, cfg.controller, dt)
    ctrl.reset(lane_y=scene.ego_start[1], road_heading=scene.road_heading, bays=family.HAS_BAYS)
    policy.reset()
    stressor = Stressor(cfg.stress, spec.id, spec.camera.fov_deg) if cfg.stress else None
    decoy = decoy_frame_fn(spec) if stressor is not None and stressor.stress.has("shuffled_image") else None
    if stressor is not None and stressor.instruction(spec.instruction) != spec.instruction:
        row["policy_instruction"] = stressor.instruction(spec.instruction)
    pview = policy_view(policy.requirements, spec.camera, cfg.render_at_policy_resolution)
    needs = loop_needs(policy.requirements, ctrl, spec.camera.height, spec.camera.width, pview is not None)
    clock.lap("control")
    frames = []
    goal_trace = []
    trajectory = []
    outcome = None
    status, error = "ok", None
    calls, errors_by_class = 0, {}      # policy calls made, failed ones by reason class
    first_failure = None                # (class, message) of the first failed call
    hard = False                        # a call raised: the episode ended there
    last_x = max([lm.x for lm in scene.landmarks] + [r.center[0] for r in scene.regions] + [scene.ego_start[0]])
    t_goal = None
    commit_step = None                  # the control step the controller committed (latched)
    step = 0
    for step in range(spec.max_steps):
        clock.lap("sim")                # the outcome checks of the last step
        v = world.vehicle
        ego = (float(v.position[0]), float(v.position[1]), float(v.heading))
        speed = float(v.speed)
        trajectory.append([round(ego[0], 3), round(ego[1], 3), round(ego[2], 4), round(speed, 3)])
        if step % cfg.ground_every == 0 and not ctrl.state.latched:
            movers = movers_of(world)
            frame = renderer.render(scene, ego, movers, needs=needs)
            prgb, pdepth, proad = (frame.rgb, frame.depth, frame.road) if pview is None else \
                pview.render(scene, ego, movers)
            present = frame.present_regions
            gt_polys = [p for r in present for p in r.visible_polygons()]
            sample = EvalSample(f"{spec.id}@{step}", frame.frame_type, spec.family, spec.instruction, prgb,
                                pdepth, proad, frame.gt_mask, gt_polys, spec.camera,
                                min((r.distance_m for r in present), default=None),
                                amodal_polygons(frame) if policy.requirements.ground_truth else None)
            if stressor is not None:     # the policy's copy only: GT, depth and the controller's inputs stay exact
                yaw_rate = _yaw_rate(trajectory, dt)
                sample = stressor.sample(sample, step, Motion(abs(speed), yaw_rate), decoy, phase_m=ego[0])
            obs, sx, sy = make_observation(sample, policy)
            clock.lap("render")
            calls += 1
            try:
                pred = _checked(_call(policy, obs, cfg.policy_timeout_s, pool))
                if sx != 1.0 or sy != 1.0:
                    pred = pred.scaled(sx, sy)
            except Exception as exc:
                clock.lap("policy")
                cls = classify_exception(exc)
                errors_by_class[cls] = errors_by_class.get(cls, 0) + 1
                first_failure = first_failure or (cls, f"{type(exc).__name__}: {exc}")
                hard = True
                break
            failed = meta_error(pred)       # answered (as no-target) but the call failed: counted, scored as is
            if failed is not None:
                errors_by_class[failed] = errors_by_class.get(failed, 0) + 1
                meta = pred.meta or {}
                first_failure = first_failure or (failed, str(meta.get("mllm_error") or meta.get("mllm_status")
                                                              or failed))
            policy_ms = clock.lap("policy")
            fields, _ = score(pred, frame.gt_mask, frame.frame_type != "no-target")
            frames.append({"step": step, "gt_type": frame.frame_type, "pred_exists": fields["pred_exists"],
                           "exist_prob": round(float(pred.exist_prob), 4),
                           "iou": round(fields["iou"], 5), "intersection": fields["intersection"],
                           "union": fields["union"], "outcome": fields["outcome"], "invalid": fields["invalid"],
                           "distance_m": sample.distance_m, "ms": round(policy_ms, 3),
                           "pred_polygons": row_polygons(pred.polygons), "error": failed})
            if "server_ms" in (pred.meta or {}):      # a remote policy: the server's own time beside ours
                frames[-1]["server_ms"] = pred.meta["server_ms"]
            clock.lap("scoring")
            ctrl.observe(ego, fields["pred_exists"], list(pred.polygons or []), float(pred.exist_prob),
                         depth=frame.depth)
            frames[-1]["ctrl"] = ctrl.phase              # the controller's state after this grounding
            if ctrl.state.goal is not None:
                goal_trace.append([step, round(float(ctrl.state.goal.xy[0]), 3), round(float(ctrl.state.goal.xy[1]), 3)])
        action = ctrl.act(ego, speed)
        if commit_step is None and ctrl.state.latched:
            commit_step = step
        clock.lap("control")
        try:
            world.advance(action)
        except Exception as exc:
            status, error = "sim_error", f"{type(exc).__name__}: {exc}"
            clock.lap("sim")
            break
        clock.lap("sim")
        v = world.vehicle
        pos = np.array(v.position, dtype=float)
        if v.crashed:
            outcome = "collision"
            break
        if not scene.is_road(pos):
            outcome = "offroad"
            break
        if ctrl.arrived and abs(v.speed) < STOP_SPEED:
            inside = any(r.contains(pos) for r in scene.regions)
            if etype == "no-target":
                outcome = "false_stop"
            else:
                outcome = "success" if inside else "wrong_stop"
                if inside:
                    t_goal = (step + 1) * dt
            break
        if ctrl.declined and pos[0] > last_x + cfg.pass_margin_m:
            outcome = "declined" if etype == "no-target" else "missed"
            break
    else:
        if ctrl.declined:
            outcome = "declined" if etype == "no-target" else "missed"
        else:
            outcome = "timeout"
    v = world.vehicle
    pos = np.array(v.position, dtype=float)
    final_d = min((float(np.hypot(*(r.center - pos))) for r in scene.regions), default=None)
    world.close()
    clock.lap("sim")
    error_class = None
    if first_failure is not None and status == "ok":
        status, (error_class, error) = "policy_error", first_failure
    row.update({
        "status": status, "error": error, "error_class": error_class,
        "outcome": outcome if status == "ok" or (status == "policy_error" and not hard) else None,
        "policy_calls": calls, "failed_calls": sum(errors_by_class.values()), "error_classes": errors_by_class,
        "steps": step + 1, "sim_time_s": round((step + 1) * dt, 3), "time_to_goal_s": t_goal,
        "final_distance_m": None if final_d is None else round(final_d, 3),
        "final_speed_mps": round(float(v.speed), 3), "crashed": bool(v.crashed),
        "target_distance_m": _initial_target_distance(scene),
        "frames": frames, "goal_trace": goal_trace, "trajectory": trajectory,
        "regions": [np.round(r.polygon, 3).tolist() for r in scene.regions], "commit_step": commit_step,
    })
    row["temporal"] = episode_temporal(frames, trajectory, goal_trace, row["regions"], spec.camera, commit_step,
                                       dt, etype == "no-target").to_dict()
    clock.lap("scoring")
    row.update(clock.fields())
    return row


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
