"""Scenario specification: the typed form of one entry of a scenario file.

Field names are the contract of docs/scenarios.md; tools outside the project
write such files. Optional fields may be added, never renamed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from envs.appearance import Appearance
from envs.config import ConfigError, check_range
from envs.vocab import CATEGORIES, COLORS, PLACES, RELATIONS, SIDES

MAX_GENERATE_COUNT = 10_000   # episodes of one `generate:` block (a suite is run, not stored, so keep it runnable)


def _choice(path: str, name: str, value, allowed) -> None:
    if value is not None and value not in allowed:
        raise ConfigError(f"{path}.{name}" if path else name,
                          f"{value!r} is not allowed; allowed: {', '.join(allowed)}")


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole front camera. Defaults match the paper's 1600x900 frames."""

    width: int = 1600
    height: int = 900
    fov_deg: float = 64.0        # horizontal field of view
    mount_height_m: float = 1.5  # above the ground
    pitch_deg: float = 2.0       # positive looks down
    forward_offset_m: float = 0.5  # ahead of the ego centre
    roll_deg: float = 0.0        # about the optical axis; positive: the camera's right side down
    yaw_deg: float = 0.0         # offset from the ego's heading; positive: turned to the driver's right

    def _validate(self, path: str) -> None:
        check_range(path, "width", self.width, 32, 4096)
        check_range(path, "height", self.height, 32, 4096)
        for name, (lo, hi) in CAMERA_LIMITS.items():
            check_range(path, name, getattr(self, name), lo, hi)
        check_range(path, "forward_offset_m", self.forward_offset_m, -3.0, 3.0)


# the documented limits of the camera's mount and intrinsics (docs/camera.md); camera_jitter ranges stay inside
CAMERA_LIMITS = {"fov_deg": (10.0, 150.0), "mount_height_m": (0.3, 5.0), "pitch_deg": (-30.0, 45.0),
                 "roll_deg": (-30.0, 30.0), "yaw_deg": (-45.0, 45.0)}
# camera_jitter key -> the CameraSpec field it draws
JITTER_FIELDS = {"height_m": "mount_height_m", "pitch_deg": "pitch_deg", "roll_deg": "roll_deg",
                 "yaw_deg": "yaw_deg", "fov_deg": "fov_deg"}


@dataclass(frozen=True)
class CameraJitter:
    """A scenario's `camera_jitter:` block: per-episode ranges `[lo, hi]` of the
    camera's mount and field of view, drawn uniformly from the episode's seed
    (envs.camera.draw_camera). A key left out keeps the scenario camera's value."""

    height_m: tuple[float, float] | None = None
    pitch_deg: tuple[float, float] | None = None
    roll_deg: tuple[float, float] | None = None
    yaw_deg: tuple[float, float] | None = None
    fov_deg: tuple[float, float] | None = None

    def _validate(self, path: str) -> None:
        for key, name in JITTER_FIELDS.items():
            r = getattr(self, key)
            if r is None:
                continue
            lo, hi = CAMERA_LIMITS[name]
            where = f"{path}.{key}" if path else key
            if r[0] > r[1]:
                raise ConfigError(where, f"[{r[0]:g}, {r[1]:g}] is reversed; allowed: [lo, hi] with lo <= hi "
                                         f"within {lo:g} to {hi:g}")
            if r[0] < lo or r[1] > hi:
                raise ConfigError(where, f"[{r[0]:g}, {r[1]:g}] is out of range; allowed: [lo, hi] within "
                                         f"{lo:g} to {hi:g}")

    def ranges(self) -> dict[str, tuple[float, float]]:
        """CameraSpec field -> (lo, hi) of the keys given."""
        return {name: getattr(self, key) for key, name in JITTER_FIELDS.items() if getattr(self, key) is not None}


@dataclass(frozen=True)
class EgoSpec:
    speed_mps: float = 8.0
    lane: int = 0      # curbside: 0 = the ego's driving lane
    s_m: float = 0.0   # start position along the road

    def _validate(self, path: str) -> None:
        check_range(path, "speed_mps", self.speed_mps, 0.0, 30.0)
        check_range(path, "lane", self.lane, 0, 0)
        check_range(path, "s_m", self.s_m, -50.0, 500.0)


@dataclass(frozen=True)
class TrafficSpec:
    count: int = 0
    speed_mps: float = 9.0

    def _validate(self, path: str) -> None:
        check_range(path, "count", self.count, 0, 20)
        check_range(path, "speed_mps", self.speed_mps, 0.0, 30.0)


@dataclass(frozen=True)
class LandmarkSpec:
    """A landmark. Curbside: `side` + `s_m` (+ optional `place`); parking: `spot`."""

    id: str
    category: str
    color: str | None = None
    side: str | None = None
    s_m: float | None = None
    spot: tuple[int, int] | None = None   # parking: [row, index]; row 0 left, 1 right
    place: str | None = None               # curbside: lane | curb | sidewalk
    heading: Literal["with", "against"] | None = None  # vehicles: facing with/against ego travel

    def _validate(self, path: str) -> None:
        _choice(path, "category", self.category, CATEGORIES)
        _choice(path, "color", self.color, COLORS)
        _choice(path, "side", self.side, SIDES)
        _choice(path, "place", self.place, PLACES)
        check_range(path, "s_m", self.s_m, -100.0, 1000.0)  # absurd; families check the road
        if not self.id:
            raise ConfigError(f"{path}.id", "must be a non-empty string")


@dataclass(frozen=True)
class TargetSpec:
    relation: str
    landmark: str

    def _validate(self, path: str) -> None:
        _choice(path, "relation", self.relation, RELATIONS)


PAIR_ROLES = ("target", "attribute", "relation")


@dataclass(frozen=True)
class PairSpec:
    """Paired counterfactual episodes: the group (one scene) and this episode's role in it:
    the target episode, its no-target twin with one landmark attribute changed, or its twin
    with another relation to the same landmark."""

    id: str
    role: str = "target"

    def _validate(self, path: str) -> None:
        _choice(path, "role", self.role, PAIR_ROLES)
        if not self.id:
            raise ConfigError(f"{path}.id", "must be a non-empty string")


@dataclass(frozen=True)
class ScenarioSpec:
    id: str
    family: str      # a registered family (checked where it is used: envs.families.get_family)
    seed: int = 0
    camera: CameraSpec = field(default_factory=CameraSpec)
    ego: EgoSpec = field(default_factory=EgoSpec)
    traffic: TrafficSpec = field(default_factory=TrafficSpec)
    landmarks: tuple[LandmarkSpec, ...] = ()
    instruction: str = ""
    targets: tuple[TargetSpec, ...] = ()
    max_steps: int = 150
    type: str | None = None  # optional label: no-target | single-target | multi-target
    pair: PairSpec | None = None  # optional: paired counterfactual episodes (sim_eval.metrics.paired)
    appearance: Appearance | None = None   # time of day, fog, rain, glare (envs.appearance); None: clear day
    camera_jitter: CameraJitter | None = None   # per-episode camera mount / FOV ranges (envs.camera.draw_camera)

    def _validate(self, path: str) -> None:
        check_range(path, "max_steps", self.max_steps, 1, 10000)
        check_range(path, "seed", self.seed, 0, 2**32 - 1)
        _choice(path, "type", self.type, ("no-target", "single-target", "multi-target"))
        if not self.id:
            raise ConfigError(f"{path}.id", "must be a non-empty string")

    def landmark(self, landmark_id: str) -> LandmarkSpec:
        for lm in self.landmarks:
            if lm.id == landmark_id:
                return lm
        raise KeyError(landmark_id)


@dataclass(frozen=True)
class GenerateSpec:
    family: str      # a registered family (checked where it is used: envs.families.get_family)
    count: int
    seed: int = 0
    mix: dict[str, float] = field(
        default_factory=lambda: {"no-target": 0.3, "single-target": 0.5, "multi-target": 0.2}
    )
    camera: CameraSpec = field(default_factory=CameraSpec)
    traffic: TrafficSpec = field(default_factory=TrafficSpec)
    max_steps: int = 150

    def _validate(self, path: str) -> None:
        check_range(path, "count", self.count, 1, MAX_GENERATE_COUNT)
        allowed = ("no-target", "single-target", "multi-target")
        for key, value in self.mix.items():
            if key not in allowed:
                raise ConfigError(f"{path}.mix.{key}", f"unknown sample type; allowed: {', '.join(allowed)}")
            if not (0.0 <= value <= 1.0):
                raise ConfigError(f"{path}.mix.{key}", f"{value!r} is out of range; allowed: 0 to 1")
        total = sum(self.mix.values())
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(f"{path}.mix", f"shares sum to {total:g}; they must sum to 1")
