"""What the closed loop reads of each rendered frame, so the renderer skips
the rest: the policy's declared inputs, the region masks (always exact: the
renderer renders their rows) and the controller's depth rows."""
from __future__ import annotations

from envs.render import Needs
from policies.base import Requirements
from policies.controller import GoalController
from policies.ground_geometry import obstacle_rows


def loop_needs(req: Requirements, ctrl: GoalController, height: int, width: int) -> Needs:
    """RGB only if the policy declares it; depth on every row if the policy
    declares it (or anything else that needs whole rows), else only on the
    controller's obstacle rows; never the instance buffer (nobody reads it)."""
    whole = bool(req.rgb or req.depth or req.road)
    rows = None if whole else obstacle_rows(ctrl.camera, height, width)
    return Needs(rgb=bool(req.rgb), depth=True, road=True, instance=False, rows=rows)
