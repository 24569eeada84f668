"""Top-down pictures of episodes, in world metres (x along the road, y to the
driver's right, drawn downwards like highway-env's own view).

- `trajectory_png`: matplotlib plot of one episode for one or several runs:
  road surface light grey, landmark footprints dark grey, true target regions
  red, each run's trajectory and its goal estimates (dots; a star for the last one).
- `Minimap`: a fast OpenCV inset for videos, the same colours.
"""
from __future__ import annotations

import io

import numpy as np

REGION_RGB = (230, 40, 40)
LANDMARK_RGB = (110, 110, 110)
ROAD_RGB = (222, 222, 222)
LINESTYLES = ("-", "--", ":", "-.")
RUN_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")


def _hex(rgb) -> str:
    return "#%02x%02x%02x" % tuple(int(c) for c in rgb)


def _window(entries, scene, regions) -> tuple[float, float, float, float]:
    pts = [np.asarray(r, float).reshape(-1, 2) for r in regions]
    for _, row, _ in entries:
        tr = np.asarray([p[:2] for p in row.get("trajectory") or []], float).reshape(-1, 2)
        gt = np.asarray([g[1:3] for g in row.get("goal_trace") or []], float).reshape(-1, 2)
        pts += [tr, gt]
    if scene is not None:
        pts.append(np.asarray([scene.ego_start[:2]], float))
    allp = np.concatenate([p for p in pts if len(p)] or [np.zeros((1, 2))])
    x0, y0 = allp.min(0)
    x1, y1 = allp.max(0)
    x0, x1 = x0 - 8.0, x1 + 8.0
    y0, y1 = y0 - 6.0, y1 + 6.0
    if scene is not None:                   # include the landmarks in the driven stretch
        for lm in scene.landmarks:
            if x0 <= lm.x <= x1:
                y0, y1 = min(y0, lm.y - 3.0), max(y1, lm.y + 3.0)
    return x0, x1, y0, y1


def trajectory_png(entries: list[tuple[str, dict, str]], scene=None, title: str = "",
                   width_in: float = 9.0, dpi: int = 90) -> bytes:
    """PNG of one episode. `entries`: (label, row, colour) per run."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as MplPolygon

    regions = []
    if scene is not None:
        regions = [r.polygon for r in scene.regions]
    else:
        for _, row, _ in entries:
            if row.get("regions"):
                regions = row["regions"]
                break
    x0, x1, y0, y1 = _window(entries, scene, regions)
    aspect = max(0.18, min(1.2, (y1 - y0) / max(x1 - x0, 1e-6)))
    fig = Figure(figsize=(width_in, max(2.0, (width_in - 2.6) * aspect + 1.0)), dpi=dpi)
    ax = fig.add_subplot(1, 1, 1)
    if scene is not None:
        for g in scene.ground:
            if g.road and g.kind != "marking":
                ax.add_patch(MplPolygon(g.polygon, closed=True, fc=_hex(ROAD_RGB), ec="none", zorder=0))
        for lm in scene.landmarks:
            if x0 - 5 <= lm.x <= x1 + 5:
                ax.add_patch(MplPolygon(lm.footprint(), closed=True, fc=_hex(LANDMARK_RGB), ec="#333333",
                                        lw=0.6, zorder=2))
                if lm.length >= 2.5:
                    ax.text(lm.x, lm.y, f"{lm.id}", fontsize=6, ha="center", va="center", color="white", zorder=3,
                            clip_on=True)
    for k, poly in enumerate(regions):
        ax.add_patch(MplPolygon(np.asarray(poly, float), closed=True, fc=_hex(REGION_RGB) + "55",
                                ec=_hex(REGION_RGB), lw=1.2, zorder=1,
                                label="true target region" if k == 0 else None))
    for j, (label, row, color) in enumerate(entries):
        tr = np.asarray([p[:2] for p in row.get("trajectory") or []], float).reshape(-1, 2)
        if len(tr):   # later runs thinner and dashed, so identical paths stay visible
            ax.plot(tr[:, 0], tr[:, 1], LINESTYLES[j % len(LINESTYLES)], color=color, lw=max(1.0, 3.0 - 0.7 * j),
                    zorder=4,
                    label=f"{label}: {row.get('outcome') or row.get('status')}")
            ax.plot(tr[0, 0], tr[0, 1], "o", color=color, ms=4, zorder=5)
            end = "X" if row.get("outcome") in ("collision", "offroad") else "s"
            ax.plot(tr[-1, 0], tr[-1, 1], end, color=color, ms=6, mec="black", mew=0.6, zorder=6)
        gt = np.asarray([g[1:3] for g in row.get("goal_trace") or []], float).reshape(-1, 2)
        if len(gt):
            ax.scatter(gt[:, 0], gt[:, 1], s=10, c=[color], alpha=0.55, zorder=5, linewidths=0,
                       label=f"{label}: goal estimates")
            ax.scatter(gt[-1:, 0], gt[-1:, 1], s=90, marker="*", c=[color], edgecolors="black", linewidths=0.6,
                       zorder=7)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)                  # y to the driver's right points down, like highway-env
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x along the road (m)", fontsize=8)
    ax.set_ylabel("y (m), right = down", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3, alpha=0.5)
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


class Minimap:
    """A small top-down picture of an episode for video insets (OpenCV)."""

    def __init__(self, scene, row: dict, size: tuple[int, int] = (300, 150), span_m: float = 70.0):
        self.scene, self.row = scene, row
        self.w, self.h = size
        self.scale = self.w / span_m           # px per metre
        self.traj = np.asarray([p[:3] for p in row.get("trajectory") or []], float).reshape(-1, 3)
        self.goals = row.get("goal_trace") or []

    def _px(self, xy, cx, cy) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        u = (xy[:, 0] - cx) * self.scale + self.w * 0.3
        v = (xy[:, 1] - cy) * self.scale + self.h * 0.5
        return np.stack([u, v], 1)

    def draw(self, step: int) -> np.ndarray:
        import cv2
        img = np.full((self.h, self.w, 3), (70, 90, 60), np.uint8)
        if not len(self.traj):
            return img
        step = min(max(step, 0), len(self.traj) - 1)
        cx, cy, h = self.traj[step]

        def poly(p, color, fill=True, th=1):
            q = np.round(self._px(p, cx, cy) * 8).astype(np.int32).reshape(-1, 1, 2)
            if fill:
                cv2.fillPoly(img, [q], color, cv2.LINE_AA, shift=3)
            else:
                cv2.polylines(img, [q], True, color, th, cv2.LINE_AA, shift=3)
        if self.scene is not None:
            for g in self.scene.ground:
                if g.road and g.kind != "marking":
                    poly(g.polygon, ROAD_RGB)
            for lm in self.scene.landmarks:
                poly(lm.footprint(), LANDMARK_RGB)
            regions = [r.polygon for r in self.scene.regions]
        else:
            regions = self.row.get("regions") or []
        for r in regions:
            poly(r, REGION_RGB, fill=False, th=2)
        path = self._px(self.traj[:step + 1, :2], cx, cy)
        if len(path) > 1:
            cv2.polylines(img, [np.round(path * 8).astype(np.int32).reshape(-1, 1, 2)], False, (40, 110, 230), 2,
                          cv2.LINE_AA, shift=3)
        goals = [g for g in self.goals if g[0] <= step]
        if goals:
            gx = self._px([goals[-1][1:3]], cx, cy)[0]
            cv2.drawMarker(img, (int(gx[0]), int(gx[1])), (250, 220, 40), cv2.MARKER_STAR, 12, 2)
        from envs.scene import oriented_rect
        poly(oriented_rect(cx, cy, h, 4.5, 1.9), (40, 210, 60))
        cv2.rectangle(img, (0, 0), (self.w - 1, self.h - 1), (255, 255, 255), 1)
        return img
