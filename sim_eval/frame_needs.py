"""What the closed loop reads of each rendered frame, so the renderer skips
the rest: the policy's declared inputs, the region masks (always exact: the
renderer renders their rows) and the controller's depth rows."""
from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import cv2
import numpy as np

from envs.appearance import Appearance
from envs.render import Needs, Renderer
from envs.spec import CameraSpec
from policies.base import Observation, Requirements
from policies.controller import GoalController
from policies.ground_geometry import obstacle_rows


@lru_cache(maxsize=16)
def nearest_rows(height: int, width: int, h: int, w: int) -> np.ndarray:
    """(height,) uint8, 1 on the rows `cv2.resize(..., (w, h), INTER_NEAREST)`
    of a (height, width) float32 or uint8 image reads (found by resizing row
    numbers, so it is OpenCV's own mapping)."""
    rows = np.arange(height, dtype=np.int64)[:, None].repeat(width, 1)
    read = np.zeros(height, np.uint8)
    read[cv2.resize(rows.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST).astype(np.int64)] = 1
    lo = cv2.resize((rows % 256).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(np.int64)
    hi = cv2.resize((rows // 256).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(np.int64)
    read[hi * 256 + lo] = 1
    read.setflags(write=False)
    return read


def loop_needs(req: Requirements, ctrl: GoalController, height: int, width: int,
               policy_view: bool = False, whole_buffers: bool = False) -> Needs:
    """RGB only if the policy declares it; depth on every row if the policy
    declares it (or anything else that needs whole rows), else only on the
    controller's obstacle rows; never the instance buffer (nobody reads it).
    A policy that asks for another resolution reads depth and road through
    `INTER_NEAREST` (`open_loop.make_observation`): only on the rows that
    samples, the controller's and the regions' (`Needs.read_rows`), unless
    `whole_buffers` (stress conditions read the whole frame).
    With a PolicyView (`policy_view`), the policy's buffers come from it."""
    whole = bool(req.rgb or req.depth or req.road) and not policy_view
    ctrl_rows = obstacle_rows(ctrl.camera, height, width)
    rows = None if whole else ctrl_rows
    read = None
    if whole and not whole_buffers and req.resolution is not None and tuple(req.resolution) != (width, height):
        w, h = (int(v) for v in req.resolution)
        read = (ctrl_rows != 0).astype(np.uint8)
        if req.depth or req.road:
            read |= nearest_rows(height, width, h, w)
    return Needs(rgb=bool(req.rgb) and not policy_view, depth=True, road=True, instance=False, rows=rows,
                 read_rows=read)


class PolicyView:
    """The default (`LoopConfig.render_at_policy_resolution`, `--policy-view
    native`): the policy's declared buffers rendered directly at its declared
    resolution by a second camera (the episode's, drawn one included), as the
    benchmark's samples are, instead of the full frame area-resized (`resized`).
    The ground truth and the controller's depth stay at the scenario's
    resolution; the policy's input pixels differ from the resized ones (edges,
    thin lines), so its answers, and the frame scores, may differ from a
    resized run's. The scene's `appearance` shades it
    as it shades the main frame; `shading` (a stress appearance, applied
    later from depth and road) renders those buffers too."""

    def __init__(self, camera: CameraSpec, req: Requirements, appearance: Appearance | None = None,
                 shading: bool = False):
        w, h = req.resolution
        self.req, self.camera = req, replace(camera, width=int(w), height=int(h))
        self.scale = (camera.width / int(w), camera.height / int(h))   # the policy's pixels -> the scenario's
        # fresh arrays per frame: they go to the policy as they are (no copy), and a policy may keep them
        self.renderer = Renderer(self.camera, reuse_buffers=False,
                                 appearance=appearance)
        shaded = shading or self.renderer.appearance is not None   # shading reads depth and road
        self.needs = Needs(rgb=bool(req.rgb), depth=bool(req.depth) or shaded, road=bool(req.road) or shaded,
                           instance=False, views=False)

    def render(self, scene, ego, movers) -> tuple:
        """(rgb, depth, road) at the policy's resolution (buffers it did not declare are not rendered)."""
        f = self.renderer.render(scene, ego, movers, needs=self.needs)
        return f.rgb, f.depth, f.road

    def observation(self, instruction: str, scene, ego, movers, sample_id: str) -> Observation:
        """The policy's observation from this view alone (what `open_loop.make_observation`
        makes of it, without the scenario's frame: the loop renders that while the policy works)."""
        rgb, depth, road = self.render(scene, ego, movers)
        req = self.req
        return Observation(instruction, rgb if req.rgb else None, self.camera, depth if req.depth else None,
                           road if req.road else None, None, sample_id)


def policy_view(req: Requirements, camera: CameraSpec, enabled: bool, appearance: Appearance | None = None,
                shading: bool = False) -> PolicyView | None:
    """A PolicyView when enabled and the policy asks for another resolution.
    A policy that reads ground truth gets it at the scenario's resolution, as
    with the resized view (`open_loop.make_observation`)."""
    if not enabled or req.resolution is None:
        return None
    if tuple(req.resolution) == (camera.width, camera.height):
        return None
    return PolicyView(camera, req, appearance, shading)
