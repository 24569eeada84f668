"""Landmark Distribution Patchification (LDPM).

`fit_patches(boxes, n, aspect)` places `n` patch rectangles where the training
set's landmark boxes are dense: a weighted k-means (k = n) over box centres
(small, i.e. distant, landmarks weigh more: they are the ones a low-resolution
global view loses), then each patch is the window of the given aspect ratio
(w/h in pixels of the frame) that covers the central 90% of its cluster,
clipped to the image. Rectangles are in normalised image coordinates
(x0, y0, x1, y1) in [0, 1]; they are stored in the model (a buffer) and thus in
its checkpoint.

`crop_patches(image, rects, size)` cuts them from a (higher-resolution) frame
and resizes each to `size` (w, h). `paste(features, rects, grid_hw)` integrates
the per-patch feature maps back into the global stride-16 grid (h_ldp):
bilinear sampling of each patch map at the grid cells it covers, averaged
where patches overlap, zero outside every patch.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

# Before fitting: two windows over the horizon band (where distant landmarks sit).
DEFAULT_RECTS = np.array([[0.0, 0.30, 0.55, 0.70], [0.45, 0.30, 1.0, 0.70]], np.float32)


def default_rects(n: int) -> np.ndarray:
    if n == 2:
        return DEFAULT_RECTS.copy()
    xs = np.linspace(0, 1, n + 1)
    pad = 0.05
    return np.array([[max(0, a - pad), 0.3, min(1, b + pad), 0.7] for a, b in zip(xs[:-1], xs[1:])], np.float32)


def fit_patches(boxes: np.ndarray, n: int, aspect: float, image_aspect: float = 16 / 9,
                seed: int = 0, iters: int = 30) -> np.ndarray:
    """Patch rectangles (n, 4) from landmark boxes (N, 4) normalised x0, y0, x1, y1.

    `aspect` is the patch's w/h in pixels, `image_aspect` the frame's W/H."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    b = np.clip(b, 0.0, 1.0)
    b = b[(b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])]
    if len(b) < n:
        return default_rects(n)
    c = np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], 1)
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    w = 1.0 / np.sqrt(area + 1e-4)
    rng = np.random.default_rng(seed)
    # k-means++ init on x (landmarks spread left/right along the road), weighted
    cent = c[rng.choice(len(c), 1, p=w / w.sum())]
    while len(cent) < n:
        d = np.min(((c[:, None] - cent[None]) ** 2).sum(-1), 1) * w
        cent = np.vstack([cent, c[rng.choice(len(c), 1, p=d / d.sum())]])
    for _ in range(iters):
        lab = np.argmin(((c[:, None] - cent[None]) ** 2).sum(-1), 1)
        for k in range(n):
            m = lab == k
            if m.any():
                cent[k] = (c[m] * w[m, None]).sum(0) / w[m].sum()
    lab = np.argmin(((c[:, None] - cent[None]) ** 2).sum(-1), 1)
    rects = []
    for k in range(n):
        m = lab == k
        if not m.any():
            rects.append(default_rects(n)[k])
            continue
        x0, x1 = np.quantile(b[m, 0], 0.05), np.quantile(b[m, 2], 0.95)
        y0, y1 = np.quantile(b[m, 1], 0.05), np.quantile(b[m, 3], 0.95)
        cw, ch = max(x1 - x0, 0.1), max(y1 - y0, 0.05)
        # grow the short side to the patch aspect (in pixels)
        if cw * image_aspect / ch > aspect:
            ch = cw * image_aspect / aspect
        else:
            cw = ch * aspect / image_aspect
        cw, ch = min(cw, 1.0), min(ch, 1.0)
        cx = float(np.clip((x0 + x1) / 2, cw / 2, 1 - cw / 2))
        cy = float(np.clip((y0 + y1) / 2, ch / 2, 1 - ch / 2))
        rects.append([cx - cw / 2, cy - ch / 2, cx + cw / 2, cy + ch / 2])
    rects = np.array(rects, np.float32)
    return rects[np.argsort(rects[:, 0] + rects[:, 2])]   # left to right: deterministic order


def crop_patches(image: np.ndarray, rects: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(K, h, w, 3) uint8 crops of `image` (H, W, 3) at normalised `rects`, resized to size=(w, h)."""
    H, W = image.shape[:2]
    out = np.empty((len(rects), size[1], size[0], 3), np.uint8)
    for k, (x0, y0, x1, y1) in enumerate(np.asarray(rects, np.float64)):
        a, b = int(np.floor(x0 * W)), int(np.ceil(x1 * W))
        c, d = int(np.floor(y0 * H)), int(np.ceil(y1 * H))
        a, c = max(a, 0), max(c, 0)
        b, d = min(max(b, a + 1), W), min(max(d, c + 1), H)
        out[k] = cv2.resize(image[c:d, a:b], size, interpolation=cv2.INTER_AREA)
    return out


def paste(feats: torch.Tensor, rects: torch.Tensor, grid_hw: tuple[int, int]) -> torch.Tensor:
    """Integrate patch features (B, K, C, hp, wp) into the global grid (B, C, h, w)."""
    B, K, C, hp, wp = feats.shape
    h, w = grid_hw
    ys = (torch.arange(h, dtype=feats.dtype, device=feats.device) + 0.5) / h
    xs = (torch.arange(w, dtype=feats.dtype, device=feats.device) + 0.5) / w
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    out = feats.new_zeros(B, C, h, w)
    cnt = feats.new_zeros(1, 1, h, w)
    for k in range(K):
        x0, y0, x1, y1 = rects[k]
        u = (gx - x0) / (x1 - x0) * 2 - 1
        v = (gy - y0) / (y1 - y0) * 2 - 1
        inside = ((u.abs() <= 1) & (v.abs() <= 1)).to(feats.dtype)[None, None]
        grid = torch.stack([u, v], -1)[None].expand(B, h, w, 2)
        out = out + F.grid_sample(feats[:, k], grid, mode="bilinear", padding_mode="zeros",
                                  align_corners=False) * inside
        cnt = cnt + inside
    return out / cnt.clamp(min=1)
