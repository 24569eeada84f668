"""The policy interface: what a grounding model declares, receives and returns.

A policy declares the inputs it needs (`Requirements`), receives numpy arrays
(`Observation`) and returns a `Prediction`: existence probability, class
probabilities over (no, single, multi) target, and zero or more polygons in
the pixel coordinates of the observation it was given. Torch, if any, stays
inside `_predict` (stable-baselines3 style: public `predict` takes numpy).
A policy that reads ground truth must say so (`requirements.ground_truth`);
only those get it, and every table marks them.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from envs.spec import CameraSpec

CLASSES = ("no-target", "single-target", "multi-target")


@dataclass(frozen=True)
class Requirements:
    rgb: bool = True
    depth: bool = False
    road: bool = False
    resolution: tuple[int, int] | None = None   # (width, height) the policy wants; None: as rendered
    ground_truth: bool = False


@dataclass(frozen=True)
class GroundTruth:
    """Handed only to policies that declare `ground_truth=True`."""

    exists: bool
    polygons: tuple[np.ndarray, ...]       # visible target polygons, pixels
    mask: np.ndarray | None = None         # union GT mask
    type: str = "no-target"
    amodal_polygons: tuple[np.ndarray, ...] | None = None   # target regions in view, occlusion ignored (closed loop)


@dataclass(frozen=True)
class Observation:
    instruction: str
    rgb: np.ndarray | None                  # H x W x 3 uint8
    camera: CameraSpec                      # intrinsics/mount of this image (resolution matches rgb)
    depth: np.ndarray | None = None         # H x W float32 metres
    road: np.ndarray | None = None          # H x W bool
    ground_truth: GroundTruth | None = None
    sample_id: str = ""

    @property
    def size(self) -> tuple[int, int]:
        return self.camera.width, self.camera.height


@dataclass
class Prediction:
    exist_prob: float
    polygons: list[np.ndarray] = field(default_factory=list)
    class_probs: np.ndarray | None = None   # (3,) over CLASSES
    mask: np.ndarray | None = None          # optional pixel mask (H x W bool), OR-ed with the polygons
    meta: dict = field(default_factory=dict)

    @property
    def exists(self) -> bool:
        return bool(self.exist_prob >= 0.5)

    def scaled(self, sx: float, sy: float) -> "Prediction":
        polys = [np.asarray(p, dtype=np.float64) * np.array([sx, sy]) for p in self.polygons]
        mask = self.mask
        if mask is not None and (sx != 1 or sy != 1):
            import cv2
            h, w = mask.shape
            mask = cv2.resize(mask.astype(np.uint8), (int(round(w * sx)), int(round(h * sy))),
                              interpolation=cv2.INTER_NEAREST).astype(bool)
        return Prediction(self.exist_prob, polys, self.class_probs, mask, dict(self.meta))


class Policy(ABC):
    """Base class: subclasses set `name`, `requirements` and implement `_predict`."""

    name: str = "policy"
    requirements: Requirements = Requirements()

    def reset(self) -> None:
        """Called at the start of every closed-loop episode."""

    def predict(self, obs: Observation) -> Prediction:
        return self._predict(self._visible(obs))

    def submit(self, obs: Observation) -> Callable[[], Prediction]:
        """Start one call; the returned function gives its answer. The closed
        loop renders the frame's ground truth between the two, so a policy that
        answers elsewhere (`remote`) computes while the simulator works. This
        default answers here, in-process; the loop still waits for every answer
        before it steps (lock-step: scores never depend on latency)."""
        pred = self.predict(obs)
        return lambda: pred

    def _visible(self, obs: Observation) -> Observation:
        """The observation without ground truth unless the policy declared it."""
        if self.requirements.ground_truth is False and obs.ground_truth is not None:
            obs = Observation(obs.instruction, obs.rgb, obs.camera, obs.depth, obs.road, None, obs.sample_id)
        return obs

    def predict_batch(self, batch: list[Observation]) -> list[Prediction]:
        return [self.predict(o) for o in batch]

    @abstractmethod
    def _predict(self, obs: Observation) -> Prediction:
        ...

    def describe(self) -> dict:
        return {"name": self.name, "reads_ground_truth": self.requirements.ground_truth}
