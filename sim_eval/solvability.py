"""Solvability of a target episode: can any policy be credited with it?

A closed-loop episode is scored against per-frame ground truth (a region is
*present* when its landmark's box is at least half inside the image and its
visible mask covers at least 0.1% of it: envs/render.py). A target region
that is never present along the approach (hidden by its own landmark, behind
the start, out of view) cannot be stopped in by a policy that answers from
what it sees. The check drives the ego's nominal approach (straight ahead in
its lane from its start pose, poses every `step_m`) and asks for a frame with
a present region at least a braking distance (start speed, the controller's
deceleration) before that region's far edge.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.families import get_family
from envs.render import PRESENT_MASK_FRACTION, Needs, Renderer
from envs.spec import CameraSpec, ScenarioSpec
from policies.controller import ControllerConfig

STEP_M = 1.0
MAX_APPROACH_M = 250.0
PROBE_BEFORE_M = 6.0     # first pose tried: this far before the last pose in time (a region is present there in
                         # 219 of the 224 target episodes of core, parking-reach and goal-reach)


@dataclass(frozen=True)
class Solvability:
    """Whether an episode's target can be seen in time; None for a no-target episode."""

    solvable: bool | None
    reason: str = ""
    seen_after_m: float | None = None    # distance driven at the pose found with a region present in time
    braking_m: float | None = None

    def as_row(self) -> dict:
        return {"solvable": self.solvable, "solvable_reason": self.reason or None}


def braking_distance(speed_mps: float, decel_mps2: float | None = None) -> float:
    a = ControllerConfig().decel_mps2 if decel_mps2 is None else decel_mps2
    return float(speed_mps) ** 2 / (2.0 * a)


def check_scene(scene, camera: CameraSpec, speed_mps: float, decel_mps2: float | None = None,
                step_m: float = STEP_M, renderer: Renderer | None = None) -> Solvability:
    """The nominal-approach check on a built scene (see the module doc). Only
    presence is read, so only the target regions' rows are rendered; `renderer`
    (of `camera`) may be the episode's own, to reuse its buffers."""
    if not scene.regions:
        return Solvability(None, "")
    x0, y0, h = scene.ego_start
    heading = np.array([np.cos(h), np.sin(h)])
    start = np.array([x0, y0])
    brake = braking_distance(speed_mps, decel_mps2)
    far = {r.index: float(((np.asarray(r.polygon) - start) @ heading).max()) for r in scene.regions}
    last = min(max(far.values()) - brake, MAX_APPROACH_M)
    if last < 0:
        return Solvability(False, f"every target region ends behind the start or within the braking distance "
                                  f"({brake:.1f} m)", None, brake)
    renderer = renderer or Renderer(camera, reuse_buffers=True)
    # presence reads the region masks (their rows are always rendered) and the landmarks' boxes: nothing else
    presence_only = Needs(rgb=False, depth=False, road=True, instance=False, rows=np.zeros(camera.height, np.uint8))
    poses = np.arange(0.0, last + 1e-9, step_m)
    for s in _probe_order(poses, last - PROBE_BEFORE_M):
        x, y = start + s * heading
        frame = renderer.render(scene, (float(x), float(y), float(h)), needs=presence_only)
        if any(r.present and s + brake <= far[r.index] for r in frame.regions):
            return Solvability(True, "", float(s), brake)
    return Solvability(False, f"no target region is present in any frame of the approach up to "
                              f"{brake:.1f} m (braking distance) before it", None, brake)


def _probe_order(poses: np.ndarray, likely: float) -> list[float]:
    """The approach's poses, the one nearest `likely` first, then the rest in
    order: the answer (is a region present in time at any pose?) does not
    depend on the order, and the likely pose usually settles it in one frame
    instead of the ~15 an in-order scan renders before a far target is present."""
    if not len(poses):
        return []
    k = int(np.argmin(np.abs(poses - likely)))
    return [float(poses[k])] + [float(p) for i, p in enumerate(poses) if i != k]


def row_fields(scene, camera: CameraSpec, speed_mps: float, renderer: Renderer | None = None) -> dict:
    """`solvable` and `solvable_reason` for a run's row; a check that fails leaves `solvable` null."""
    try:
        return check_scene(scene, camera, speed_mps, renderer=renderer).as_row()
    except Exception as exc:  # noqa: BLE001 - the episode still runs; the row says why there is no answer
        return {"solvable": None, "solvable_reason": f"check failed: {type(exc).__name__}: {exc}"}


def check_spec(spec: ScenarioSpec, camera: CameraSpec | None = None) -> Solvability:
    """`check_scene` of a scenario (at its own camera unless `camera` is given)."""
    if not spec.targets:
        return Solvability(None, "")
    scene = get_family(spec.family).build_scene(spec)
    return check_scene(scene, camera or spec.camera, spec.ego.speed_mps)


def check_specs(specs, camera: CameraSpec | None = None) -> list[str]:
    """One warning line per unsolvable target episode (for `sim-eval validate`)."""
    out = []
    for spec in specs:
        res = check_spec(spec, camera)
        if res.solvable is False:
            out.append(f"{spec.id}: not solvable: {res.reason}")
    return out


def file_warnings(paths) -> list[str]:
    """`FILE: ID: not solvable: why` for each unsolvable scripted episode of
    the (valid) scenario files (`generate:` blocks are drawn at run time; each
    run records `solvable` per episode)."""
    from envs.config import ConfigError
    from envs.scenario_file import load_scenario_file
    out = []
    for p in paths:
        try:
            sf = load_scenario_file(str(p))
        except ConfigError:
            continue                       # reported as an error by validate_files
        out += [f"{p}: {line}" for line in check_specs(sf.scenarios)]
    return out


def amodal_polygons(frame, min_fraction: float = PRESENT_MASK_FRACTION) -> list[np.ndarray]:
    """Amodal image polygons of the target regions in view (occlusion ignored), for `oracle-amodal`."""
    size = frame.road.size
    return [np.asarray(r.image_polygon, dtype=np.float64) for r in frame.regions
            if len(r.image_polygon) >= 3 and int(r.mask_amodal.sum()) >= min_fraction * size]
