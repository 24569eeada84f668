"""`EvalSample`: what open-loop evaluation (and a closed-loop grounding) needs
of one sample, below the loops and the sample sources that make it."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.spec import CameraSpec


@dataclass
class EvalSample:
    """What evaluation needs of one benchmark sample."""

    id: str
    type: str
    family: str
    instruction: str
    rgb: np.ndarray
    depth: np.ndarray | None
    road: np.ndarray | None
    gt_mask: np.ndarray
    gt_polygons: list[np.ndarray]
    camera: CameraSpec
    distance_m: float | None = None
    gt_amodal_polygons: list[np.ndarray] | None = None   # closed loop: regions in view, occlusion ignored

    @property
    def gt_exists(self) -> bool:
        return self.type != "no-target"
