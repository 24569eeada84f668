"""Frames for galleries and videos, regenerated (rows store no images).

Closed loop: the loop is deterministic, so an episode's frames are rebuilt by
replaying its recorded `trajectory` poses through `envs.render.Renderer` on the
scene of its ScenarioSpec (from the run's `scenarios.yaml`). With moving
traffic the highway-env world is stepped too, with the ego put back on its
recorded pose before every step, so the other vehicles are where they were.
The predicted polygons come from each frame record's `pred_polygons`.

Open loop: sample images are regenerated from the run's `run.json` source
(an in-memory split is deterministic in split/n/seed/resolution; an exported
dataset is read back), predictions from the row's `pred_polygons`.

Overlays use the paper's colours: prediction green, ground truth red, their
overlap yellow.
"""
from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

from envs.errors import InputError
from envs.families import get_family, make_world
from envs.gym_env import movers_of
from envs.render import Renderer
from sim_eval.draw import GREEN, RED, blend_masks, draw_polygons
from sim_eval.stress.camera import recorded_jitter, row_camera


# --------------------------------------------------------------- pictures

def pred_mask(polygons, height: int, width: int) -> np.ndarray:
    from sim_eval.metrics import rasterize_polygons
    try:
        mask, _ = rasterize_polygons(list(polygons or []), height, width)
    except (TypeError, ValueError):
        mask = np.zeros((height, width), bool)
    return mask


def overlay(rgb: np.ndarray, gt_mask: np.ndarray | None, gt_polygons, pred_polygons,
            width: int | None = None) -> np.ndarray:
    """The frame with GT red, prediction green, overlap yellow (masks tinted,
    outlines drawn), optionally scaled to `width` pixels first."""
    H, W = rgb.shape[:2]
    s = 1.0 if not width or width >= W else width / W
    if s != 1.0:
        w, h = int(round(W * s)), int(round(H * s))
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        if gt_mask is not None:
            gt_mask = cv2.resize(gt_mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        H, W = h, w
    scale = lambda polys: [np.asarray(p, np.float64).reshape(-1, 2) * s for p in (polys or [])]  # noqa: E731
    gt_p, pr_p = scale(gt_polygons), scale(pred_polygons)
    pm = pred_mask(pr_p, H, W)
    img = blend_masks(rgb, gt=gt_mask if gt_mask is not None else np.zeros((H, W), bool), pred=pm)
    th = 1 if W < 700 else 2
    img = draw_polygons(img, gt_p, RED, th)
    img = draw_polygons(img, pr_p, GREEN, th)
    return img


def data_uri(img: np.ndarray, fmt: str = "jpeg", quality: int = 85) -> str:
    """A base64 data: URI of an RGB image (JPEG for camera frames, PNG for plots)."""
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("could not encode image")
    return f"data:image/{fmt};base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def png_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


# --------------------------------------------------------------- closed loop

def gallery_frame(row: dict) -> dict | None:
    """The frame record to show for an episode: of those where a target is in
    view, the one where target and prediction cover the most pixels (the
    clearest picture); else the middle frame."""
    frames = row.get("frames") or []
    if not frames:
        return None
    present = [f for f in frames if f.get("gt_type") != "no-target"]
    if present:
        return max(present, key=lambda f: (f.get("union") or 0, -abs(frames.index(f) - len(frames) // 2)))
    return frames[len(frames) // 2]


def failure_frame(row: dict) -> dict | None:
    """The frame that shows what went wrong: for a miss, a frame with the
    target in view (declined there); for a wrong or false stop, the last frame
    that said "present"; otherwise the last grounding."""
    frames = row.get("frames") or []
    if not frames:
        return None
    if row.get("outcome") == "missed":
        return gallery_frame(row)
    if row.get("outcome") in ("wrong_stop", "false_stop"):
        said = [f for f in frames if f.get("pred_exists")]
        if said:
            return said[-1]
    return frames[-1]


def _set_ego(world, pose) -> None:
    v = world.vehicle
    v.position = np.array([float(pose[0]), float(pose[1])])
    v.heading = float(pose[2])
    if len(pose) > 3:
        v.speed = float(pose[3])


class EpisodeReplay:
    """Re-renders an episode's camera frames from its recorded trajectory."""

    def __init__(self, spec, row: dict):
        self.spec, self.row = spec, row
        self.scene = get_family(spec.family).build_scene(spec)
        self.renderer = Renderer(row_camera(spec, row), appearance=getattr(spec, "appearance", None))   # as drawn
        self.trajectory = row.get("trajectory") or []

    def frames(self, steps=None) -> Iterator[tuple[int, object]]:
        """(step, Frame) for the control `steps` (sorted; None: every step)."""
        n = len(self.trajectory)
        want = range(n) if steps is None else sorted({int(s) for s in steps if 0 <= int(s) < n})
        world = None
        try:
            if self.spec.traffic.count > 0:
                world = make_world(self.spec, self.scene)
            done = 0                                    # world steps taken so far
            for k in want:
                movers = ()
                if world is not None:
                    while done < k:
                        _set_ego(world, self.trajectory[done])
                        world.advance(np.zeros(2, np.float32))
                        done += 1
                    movers = movers_of(world)
                pose = tuple(float(v) for v in self.trajectory[k][:3])
                yield k, self.renderer.render(self.scene, pose, movers)
        finally:
            if world is not None:
                world.close()


def frame_gt_polygons(frame) -> list[np.ndarray]:
    return [p for r in frame.present_regions for p in r.visible_polygons()]


def score_text(rec: dict, sep: str = ", ") -> str:
    """'GT single-target, pred present (TP), IoU 0.63': a frame record's scores."""
    pred = "present" if rec.get("pred_exists") else "absent"
    oc = rec.get("outcome")
    text = f"GT {rec.get('gt_type')}{sep}pred {pred}" + (f" ({oc})" if oc else "")
    iou = rec.get("iou")
    if oc == "TP" and isinstance(iou, (int, float)):
        text += f"{sep}IoU {iou:.2f}"
    return text


def frame_caption(rec: dict) -> str:
    return f"step {rec.get('step')}: {score_text(rec)}"


@dataclass
class Picture:
    uri: str
    caption: str
    error: str | None = None


def closed_loop_pictures(spec, row: dict, records: list[dict], width: int = 480) -> dict[int, Picture]:
    """{step: Picture} for the given frame records of one episode."""
    steps = {int(r["step"]): r for r in records if r is not None}
    out = {}
    if not steps:
        return out
    replay = EpisodeReplay(spec, row)
    for k, frame in replay.frames(steps):
        rec = steps[k]
        img = overlay(frame.rgb, frame.gt_mask, frame_gt_polygons(frame), rec.get("pred_polygons") or [], width)
        out[k] = Picture(data_uri(img), frame_caption(rec))
    return out


# --------------------------------------------------------------- open loop

class SampleSource:
    """Regenerates open-loop samples from a run.json `source`."""

    def __init__(self, source: dict):
        self.source = dict(source or {})
        self._ds = None
        self._index: dict[str, int] | None = None
        if not (self.source.get("data") or self.source.get("split")):
            raise InputError("run.json names no sample source (--data or --split)")

    def _dataset(self):
        if self._ds is None:
            from sim_eval.dataset import InMemorySplit, load_dataset
            if self.source.get("data"):
                self._ds = load_dataset(self.source["data"])
                self._index = {rec.get("sample_id"): i for i, rec in enumerate(self._ds.records())}
            else:
                self._ds = InMemorySplit(self.source["split"], n=self.source.get("n"),
                                         seed=int(self.source.get("seed") or 0),
                                         resolution=self.source.get("resolution"))
        return self._ds

    def item(self, sample_id: str, camera: dict | None = None) -> dict:
        """The sample (`camera`: a row's drawn camera under camera_mount, seen through it)."""
        ds = self._dataset()
        if self._index is not None:
            if sample_id not in self._index:
                raise KeyError(f"sample {sample_id} is not in {self.source['data']}")
            return ds[self._index[sample_id]]
        base = str(sample_id).split("@", 1)[0]     # row ids of generated splits: SAMPLE_ID@seedK
        try:
            i = int(base.rsplit("-", 1)[1])
        except (IndexError, ValueError):
            raise KeyError(f"sample id {sample_id!r} does not name an index of split {self.source['split']}") from None
        if isinstance(camera, dict):
            from sim_eval.dataset import InMemorySplit
            ds = InMemorySplit(ds.split, n=ds.n, seed=ds.seed, resolution=self.source.get("resolution"),
                               jitter=recorded_jitter(camera))
        item = ds[i]
        if item["id"] != base:
            raise KeyError(f"sample {sample_id}: regenerated {item['id']} instead")
        return item


def open_loop_picture(source: SampleSource, row: dict, width: int = 480) -> Picture:
    item = source.item(row["id"], row.get("camera"))
    gt = np.asarray(item["gt_mask"], bool)
    img = overlay(item["image"], gt, item.get("polygons") or [], row.get("pred_polygons") or [], width)
    iou = row.get("iou")
    cap = f"{row.get('type')}: {row.get('outcome')}, IoU {iou:.2f}" if isinstance(iou, (int, float)) else ""
    return Picture(data_uri(img), cap)
