"""Pictures of frames: ground-truth and prediction overlays, landmark boxes,
and the paper's colours (prediction green, ground truth red, overlap yellow)."""
from __future__ import annotations

import cv2
import numpy as np

RED = (230, 40, 40)
GREEN = (40, 210, 60)
YELLOW = (250, 220, 40)
BOX = (255, 255, 255)


def blend_masks(rgb: np.ndarray, gt: np.ndarray | None = None, pred: np.ndarray | None = None,
                alpha: float = 0.45) -> np.ndarray:
    """Tint GT red, prediction green and their overlap yellow."""
    out = rgb.astype(np.float32).copy()
    layers = []
    if gt is not None and pred is not None:
        layers = [(gt & ~pred, RED), (pred & ~gt, GREEN), (gt & pred, YELLOW)]
    elif gt is not None:
        layers = [(gt, RED)]
    elif pred is not None:
        layers = [(pred, GREEN)]
    for mask, color in layers:
        if mask is not None and mask.any():
            out[mask] = (1 - alpha) * out[mask] + alpha * np.array(color, np.float32)
    return out.clip(0, 255).astype(np.uint8)


def draw_polygons(rgb: np.ndarray, polygons, color, thickness: int = 2) -> np.ndarray:
    out = rgb.copy()
    for p in polygons:
        p = np.asarray(p, dtype=np.float64)
        if len(p) >= 2 and np.isfinite(p).all():
            cv2.polylines(out, [np.round(p).astype(np.int32).reshape(-1, 1, 2)], True, color, thickness,
                          cv2.LINE_AA)
    return out


def overlay_ground_truth(frame) -> np.ndarray:
    """The camera frame with present GT regions (red) and landmark boxes."""
    img = blend_masks(frame.rgb, gt=frame.gt_mask)
    for r in frame.present_regions:
        img = draw_polygons(img, [r.image_polygon], RED, 2)
    scale = max(1.0, frame.rgb.shape[1] / 1600) * 0.45
    for lm in frame.landmarks:
        if lm.box2d is None or lm.visible_px == 0:
            continue
        x0, y0, x1, y1 = (int(round(v)) for v in lm.box2d)
        cv2.rectangle(img, (x0, y0), (x1, y1), BOX, 1)
        cv2.putText(img, f"{lm.id} {lm.color or ''} {lm.category}".replace("  ", " "), (x0, max(12, y0 - 4)),
                    cv2.FONT_HERSHEY_SIMPLEX, scale, BOX, 1, cv2.LINE_AA)
    return img


def side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Put `right` beside `left`, scaled to the same height."""
    h = left.shape[0]
    w = int(round(right.shape[1] * h / right.shape[0]))
    right = cv2.resize(right, (w, h), interpolation=cv2.INTER_AREA)
    return np.concatenate([left, right], axis=1)


def save_png(path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write image {path}")
