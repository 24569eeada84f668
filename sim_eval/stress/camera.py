"""The camera of one closed-loop episode: the scenario's `camera_jitter:`
ranges, or the `camera_mount:S` stress condition's (severity scaling them
around the scenario's camera), drawn from the episode's seed (open loop: the
same ranges around the split's camera, drawn from each generated sample's
scenario seed; `sample_jitter`). The episode then
runs with that camera throughout: the renderer (so the GT regions, depth and
road), the controller's back-projection and the metrics all use the true,
jittered camera; the policy receives it in its observation, as a calibrated
real camera would report it."""
from __future__ import annotations

from dataclasses import replace

from envs.camera import draw_camera
from envs.spec import CAMERA_LIMITS, CameraJitter, CameraSpec, ScenarioSpec
from sim_eval.stress.conditions import Stress, parse_stress

# half-width of each range per severity step (severity S: base +- S x step), clipped to the camera's limits
MOUNT_STEP = {"height_m": 0.1, "pitch_deg": 1.0, "roll_deg": 1.0, "yaw_deg": 1.5, "fov_deg": 3.0}
_BASE = {"height_m": "mount_height_m", "pitch_deg": "pitch_deg", "roll_deg": "roll_deg", "yaw_deg": "yaw_deg",
         "fov_deg": "fov_deg"}


def mount_jitter(severity: int, base: CameraSpec) -> CameraJitter:
    """camera_mount:S as camera_jitter ranges around `base`."""
    kw = {}
    for key, step in MOUNT_STEP.items():
        name = _BASE[key]
        lo, hi = CAMERA_LIMITS[name]
        v = getattr(base, name)
        kw[key] = (round(max(lo, v - severity * step), 4), round(min(hi, v + severity * step), 4))
    return CameraJitter(**kw)


def episode_jitter(spec: ScenarioSpec, stress=()) -> CameraJitter | None:
    """The ranges this episode draws from: camera_mount's if given (it replaces
    the scenario's block), else the scenario's `camera_jitter:`, else None."""
    st = stress if isinstance(stress, Stress) else parse_stress(list(stress))
    sev = st.severity("camera_mount")
    return mount_jitter(sev, spec.camera) if sev is not None else spec.camera_jitter


def episode_camera(spec: ScenarioSpec, stress=(), row=None) -> ScenarioSpec:
    """`spec` with this episode's camera drawn (the same spec if nothing
    varies); when drawn, `row` (a dict or an EpisodeRow, if given) records it as `camera`."""
    jitter = episode_jitter(spec, stress)
    if jitter is None:
        return spec
    spec = replace(spec, camera=draw_camera(spec.camera, jitter, spec.seed))
    if row is not None:
        row.update({"camera": camera_record(spec)})   # a dict or an EpisodeRow
    return spec


def sample_jitter(stress, base: CameraSpec) -> CameraJitter | None:
    """The ranges open-loop samples are drawn from under `stress` (camera_mount:S around the split's camera `base`), or None."""
    st = stress if isinstance(stress, Stress) else parse_stress(list(stress))
    sev = st.severity("camera_mount")
    return mount_jitter(sev, base) if sev is not None else None


def recorded_jitter(camera: dict) -> CameraJitter:
    """Ranges that draw exactly a row's recorded `camera` (lo = hi): a sample regenerated as it was seen."""
    keys = {v: k for k, v in _BASE.items()}
    return CameraJitter(**{keys[k]: (float(v), float(v)) for k, v in camera.items() if k in keys})


def camera_record(spec: ScenarioSpec) -> dict:
    """The drawn mount and FOV, for the episode's row (`camera`)."""
    return camera_values(spec.camera)


def camera_values(c: CameraSpec) -> dict:
    """The mount and FOV of a camera, as rows record them (`camera`)."""
    return {"mount_height_m": c.mount_height_m, "pitch_deg": c.pitch_deg, "roll_deg": c.roll_deg,
            "yaw_deg": c.yaw_deg, "fov_deg": c.fov_deg}


def row_camera(spec: ScenarioSpec, row: dict) -> CameraSpec:
    """The camera an episode ran with: the scenario's, with the drawn mount and
    FOV its row records (`camera`), for re-rendering its frames."""
    drawn = row.get("camera") if isinstance(row, dict) else None
    if not isinstance(drawn, dict):
        return spec.camera
    return replace(spec.camera, **{k: float(v) for k, v in drawn.items() if k in _BASE.values()})
