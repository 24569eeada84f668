"""Gymnasium environment: the front-camera grounding world.

Observation: {"image": H x W x 3 uint8 camera frame, "instruction": text}.
Action: continuous [acceleration, steering] in [-1, 1] (highway-env's
ContinuousAction scaling). `info` carries the full ground truth of the frame
(depth, road mask, instances, landmark table, target regions and masks) and
the ego state. Reset takes `options={"scenario": ScenarioSpec | dict}`; without
one, a random single-target scene is drawn from the seed. Frames are rendered
with the scenario's camera and appearance.

`observe=False` makes reset and step return only the instruction and only the
ego state in `info`: for a caller that renders what it reads itself with
`render_frame(needs)` (the closed-loop harness steps this env that way, so it
measures what `gym.make` gives).
"""
from __future__ import annotations

import string
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.errors import InputError
from envs.config import from_dict
from envs.families import get_family, make_world
from envs.layout import random_layout
from envs.render import ALL, Frame, Mover, Needs, Renderer
from envs.scene import Scene
from envs.spec import CameraSpec, ScenarioSpec, TargetSpec

INSTRUCTION_CHARSET = string.ascii_letters + string.digits + " .,;:'!?-()/&"
MAX_INSTRUCTION = 500


def default_scenario(family: str, seed: int, camera: CameraSpec) -> ScenarioSpec:
    """A random single-target scenario: a random layout and one landmark's region."""
    rng = np.random.default_rng([seed, 7])
    build_scene = get_family(family).build_scene
    for _ in range(100):
        lms = random_layout(family, rng)
        order = rng.permutation(len(lms))
        for i in order:
            lm = lms[int(i)]
            for rel in ("behind", "next_to", "in_front_of"):
                spec = ScenarioSpec(id=f"{family}-{seed}", family=family, seed=seed, camera=camera,
                                    landmarks=tuple(lms), targets=(TargetSpec(rel, lm.id),),
                                    instruction=f"Stop {rel.replace('_', ' ')} the {lm.color} {lm.category}.")
                try:
                    build_scene(spec, "")
                    return spec
                except ValueError:
                    continue
    raise RuntimeError("could not draw a valid default scenario")


def frame_info(frame: Frame) -> dict[str, Any]:
    """The ground truth of one frame as plain data (arrays stay numpy)."""
    return {
        "depth": frame.depth, "road": frame.road, "instance": frame.instance,
        "landmarks": [lm.to_dict() for lm in frame.landmarks],
        "regions": [{"index": r.index, "relation": r.relation, "landmark_id": r.landmark_id,
                     "world_polygon": r.world_polygon, "image_polygon": r.image_polygon,
                     "mask_amodal": r.mask_amodal, "mask_visible": r.mask_visible,
                     "visible_px": r.visible_px, "present": r.present, "distance_m": r.distance_m}
                    for r in frame.regions],
        "gt_mask": frame.gt_mask, "frame_type": frame.frame_type,
        "intrinsics": frame.intrinsics.matrix(), "camera_pose": frame.pose.to_dict(),
    }


class GroundingDriveEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, family: str = "curbside", camera: CameraSpec | dict | None = None,
                 render_mode: str | None = "rgb_array", max_steps: int | None = None, observe: bool = True,
                 reuse_frame_buffers: bool = False):
        """`observe`: render the observation and the info's ground truth at
        every reset and step (False: see the module docstring).
        `reuse_frame_buffers`: every frame's arrays live in the same buffers,
        overwritten by the next render (envs.render.Renderer)."""
        get_family(family)  # validates the name
        self.family = family
        self.camera_spec = camera if isinstance(camera, CameraSpec) else from_dict(CameraSpec, camera or {}, "camera")
        self.render_mode = render_mode
        self.max_steps = max_steps
        self.observe = bool(observe)
        self.reuse_frame_buffers = bool(reuse_frame_buffers)
        H, W = self.camera_spec.height, self.camera_spec.width
        text = spaces.Text(MAX_INSTRUCTION, min_length=0, charset=INSTRUCTION_CHARSET)
        self.observation_space = spaces.Dict(
            {"image": spaces.Box(0, 255, (H, W, 3), np.uint8), "instruction": text} if self.observe
            else {"instruction": text})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._renderer: Renderer | None = None
        self.scenario: ScenarioSpec | None = None
        self.scene: Scene | None = None
        self.world = None
        self._frame: Frame | None = None
        self._steps = 0

    # -- gymnasium API ----------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"scenario"}
        if unknown:
            raise InputError(f"unknown reset option {sorted(unknown)[0]!r}; allowed: scenario")
        scenario = options.get("scenario")
        path = ""               # where a layout error points: into the dict given, if one was
        if scenario is None:
            s = int(self.np_random.integers(2**31 - 1))
            scenario = default_scenario(self.family, s, self.camera_spec)
        elif not isinstance(scenario, ScenarioSpec):
            path = "scenario"
            scenario = from_dict(ScenarioSpec, scenario, path)
        if scenario.family != self.family:
            raise InputError(f"scenario {scenario.id!r} is of family {scenario.family!r}; this env is {self.family!r}")
        if scenario.camera != self.camera_spec:
            scenario = replace(scenario, camera=self.camera_spec)
        self.close()
        self.scenario = scenario
        self.scene = get_family(self.family).build_scene(scenario, path)
        self.world = make_world(scenario, self.scene, render_mode="rgb_array")
        self._renderer = Renderer(scenario.camera, reuse_buffers=self.reuse_frame_buffers,
                                  appearance=scenario.appearance)
        self._frame = None
        self._steps = 0
        return self._observe(), self._info()

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self.world.advance(action)
        self._steps += 1
        obs = self._observe()
        terminated = bool(self.world.vehicle.crashed)
        limit = self.max_steps if self.max_steps is not None else self.scenario.max_steps
        truncated = self._steps >= limit
        return obs, 0.0, terminated, truncated, self._info()

    def render(self):
        if self._frame is None:
            return None if self.world is None else self.render_frame().rgb
        return self._frame.rgb

    def close(self):
        if self.world is not None:
            self.world.close()
        self.world = None

    # -- helpers ----------------------------------------------------------
    @property
    def renderer(self) -> Renderer | None:
        """The renderer of the current scenario (its camera and appearance)."""
        return self._renderer

    @property
    def frame(self) -> Frame | None:
        """The last rendered Frame (all ground truth as objects)."""
        return self._frame

    def ego_state(self) -> tuple[float, float, float, float]:
        v = self.world.vehicle
        return float(v.position[0]), float(v.position[1]), float(v.heading), float(v.speed)

    def movers(self) -> list[Mover]:
        return movers_of(self.world)

    def render_frame(self, needs: Needs = ALL) -> Frame:
        """The camera frame now; `needs` says which buffers the caller reads."""
        x, y, h, _ = self.ego_state()
        return self._renderer.render(self.scene, (x, y, h), self.movers(), needs=needs)

    def _observe(self):
        if not self.observe:
            return {"instruction": self.scenario.instruction}
        self._frame = self.render_frame()
        return {"image": self._frame.rgb, "instruction": self.scenario.instruction}

    def _info(self) -> dict:
        x, y, h, v = self.ego_state()
        info = frame_info(self._frame) if self.observe else {}
        info.update({"ego": {"x": x, "y": y, "heading": h, "speed": v},
                     "crashed": bool(self.world.vehicle.crashed), "scenario_id": self.scenario.id})
        return info

    def __getstate__(self):
        state = self.__dict__.copy()
        if self.world is not None and getattr(self.world, "viewer", None) is not None:
            self.world.close()
        return state


def movers_of(world) -> list[Mover]:
    out = []
    for v in world.road.vehicles:
        if v is world.vehicle:
            continue
        out.append(Mover(float(v.position[0]), float(v.position[1]), float(v.heading), "car",
                         getattr(v, "traffic_color", "silver")))
    return out
