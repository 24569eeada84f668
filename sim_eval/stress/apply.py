"""Applying a run's stress conditions to what the policy receives: the frame
and the instruction of one open-loop sample or one closed-loop episode.

`Stressor` is made per sample / episode (key = its id) and keeps the frame
history the temporal conditions need. Order: the source frame is chosen first
(text_only: grey; shuffled_image: another sample's or episode's; rolling
latency: the frame k groundings old), then the pixel corruptions in the order
given, then camera_crash (black) and frame_lost (the last delivered frame
again). GT is never touched: only copies reach the policy."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from envs.appearance import apply_appearance
from sim_eval.errors import UserError
from sim_eval.stress import corruptions as C
from sim_eval.stress.conditions import PIXEL, TEMPORAL, Stress, appearance_of, parse_stress
from sim_eval.stress.text import perturb_instruction

GREY = 128
CRASH_P = (0.1, 0.2, 0.3, 0.4, 0.5)      # share of the frames that are black
LOST_P = (0.1, 0.2, 0.3, 0.4, 0.5)       # share of the frames that repeat the last delivered one
STATIC = ("lens_dirt",)                  # seeded per episode, not per step (dirt stays on the lens)


@dataclass(frozen=True)
class Motion:
    """The ego's motion when the frame was taken (for motion blur)."""

    speed_mps: float = C.OPEN_LOOP_MOTION[0]
    yaw_rate: float = C.OPEN_LOOP_MOTION[1]


def check_open_loop(stress: Stress, data: str | None = None) -> None:
    """Temporal conditions need a frame history, camera_mount a scene to render again: a UserError in open
    loop (camera_mount is allowed on samples generated in memory, not on an exported dataset `data`)."""
    if stress.temporal:
        raise UserError(f"--stress {stress.temporal[0]}: needs a frame history; allowed in closed loop only "
                        "(sim-eval run)")
    if stress.has("camera_mount") and data is not None:
        raise UserError(f"--stress camera_mount: --data {data} holds images rendered at one camera and a new mount "
                        "needs the scene rendered again; allowed with --split NAME --n N (generated in memory) "
                        "or in closed loop (sim-eval run)")


class Stressor:
    """The conditions applied to one sample's or episode's observations."""

    def __init__(self, stress: Stress | tuple | list, key: str, fov_deg: float = 64.0):
        self.stress = parse_stress(list(stress)) if not isinstance(stress, Stress) else stress
        self.key = str(key)
        self.fov_deg = fov_deg
        lat = self.stress.severity("rolling_latency")
        self._history: deque = deque(maxlen=(lat or 0) + 1)   # clean frames, newest last
        self._last: np.ndarray | None = None                 # the last frame delivered
        self.appearance = appearance_of(self.stress)         # scene appearance (shaded from depth), or None

    def instruction(self, text: str) -> str:
        """The instruction as the policy hears it (seeded by the key: said once per episode)."""
        out = text
        for c in self.stress.conditions:
            if c.kind == "instruction":
                out = perturb_instruction(out, c.name, c.severity, C.seed_of(self.key, c.name))
        return out

    def frame(self, rgb: np.ndarray, step: int = 0, motion: Motion | None = None,
              other: Callable[[], np.ndarray] | None = None, depth: np.ndarray | None = None,
              road: np.ndarray | None = None, phase_m: float = 0.0) -> np.ndarray:
        """The frame the policy receives at `step` (rgb is never modified).
        `other` gives another sample's/episode's frame (shuffled_image);
        `depth`, `road` (read only) and `phase_m` (the ego's x: where the
        street lamps are) shade the scene appearance."""
        s = self.stress
        if not any(c.kind in ("sensor", "control", "appearance") for c in s.conditions):
            return rgb                        # clean, or only the instruction / the camera (camera_mount) vary
        if self.appearance is not None:       # the scene itself: before the sensor sees it
            if depth is None:
                raise UserError(f"--stress {s.label}: scene appearance needs the depth buffer; these samples have none")
            rgb = apply_appearance(rgb, depth, road, self.appearance, self.fov_deg, C.seed_of(self.key, step, "rain"),
                                   phase_m)
        if s.temporal:
            self._history.append(rgb.copy())
        img, fresh = rgb, False          # fresh: a new array no one else holds
        if s.has("text_only"):
            img, fresh = np.full_like(rgb, GREY), True
        elif s.has("shuffled_image"):
            if other is None:
                raise UserError("--stress shuffled_image: no other frame to show here")
            img = _fit(other(), rgb.shape)
        elif s.has("rolling_latency"):
            img = self._history[0]                     # k groundings old (the oldest kept; at the start, older)
        motion = motion or Motion()
        for c in s.conditions:
            if c.name not in PIXEL:
                continue
            seed = C.seed_of(self.key, c.name) if c.name in STATIC else C.seed_of(self.key, step, c.name)
            if c.name == "motion_blur":
                img = C.motion_blur(img, c.severity, seed, motion.speed_mps, motion.yaw_rate, self.fov_deg)
            else:
                img = C.PIXEL_FUNCTIONS[c.name](img, c.severity, seed)
            fresh = True
        if s.has("camera_crash") and _u(self.key, step, "camera_crash") < CRASH_P[s.severity("camera_crash") - 1]:
            img, fresh = np.zeros_like(rgb), True
        if s.has("frame_lost") and self._last is not None \
                and _u(self.key, step, "frame_lost") < LOST_P[s.severity("frame_lost") - 1]:
            img, fresh = self._last, False
        if "frame_lost" in s.temporal:
            self._last = img if not fresh else img.copy()
        return img if fresh else img.copy()

    def sample(self, sample, step: int = 0, motion: Motion | None = None, other=None, phase_m: float = 0.0):
        """An EvalSample with the stressed frame and instruction (GT fields shared, untouched)."""
        if not self.stress:
            return sample
        return replace(sample, rgb=self.frame(sample.rgb, step, motion, other, sample.depth, sample.road, phase_m),
                       instruction=self.instruction(sample.instruction))


def _u(key: str, step: int, name: str) -> float:
    """A uniform in [0, 1) from (key, step, name), the same at every severity (so the frames hit nest)."""
    return C.seed_of(key, step, name, "u") / 2.0 ** 32


def _fit(img: np.ndarray, shape) -> np.ndarray:
    if img.shape == tuple(shape):
        return img
    import cv2
    return cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)


__all__ = ["Motion", "Stressor", "check_open_loop", "TEMPORAL"]
