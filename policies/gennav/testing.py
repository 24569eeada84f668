"""Tiny GENNAV configurations and synthetic samples for tests and smoke runs
(no renderer, no pretrained weights): a grey road scene with one or two
coloured boxes; the instruction names a colour and a side; the target is a
quad on the road in front of the named box, or none."""
from __future__ import annotations

import numpy as np

from policies.gennav.config import GennavConfig, config_from_dict

COLORS = {"red": (220, 30, 30), "blue": (30, 60, 220)}


def tiny_config(model: dict | None = None, train: dict | None = None) -> GennavConfig:
    m = {"backbone": {"kind": "smallcnn", "widths": [8, 8, 16, 16]},
         "text": {"kind": "hash", "dim": 32, "n_queries": 2},
         "ldpm": {"enabled": True, "n_patches": 2, "patch_size": [32, 16], "source_width": 128},
         "input_size": [64, 32], "dim": 16, "n_slots": 2, "n_vertices": 4, "dropout": 0.0}
    t = {"epochs": 2, "batch_size": 4, "lr": 3e-3, "warmup_epochs": 0.0, "val_every": 1}

    def merge(a, b):
        out = dict(a)
        for k, v in (b or {}).items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        return out
    return config_from_dict({"model": merge(m, model), "train": merge(t, train)})


def synthetic_sample(i: int, W: int = 128, H: int = 64, seed: int = 0) -> dict:
    rng = np.random.default_rng([seed, i])
    rgb = np.full((H, W, 3), (130, 160, 200), np.uint8)
    rgb[H // 2:] = (90, 90, 95)
    road = np.zeros((H, W), bool)
    road[H // 2:] = True
    depth = np.full((H, W), np.inf, np.float32)
    rows = np.arange(H // 2, H)
    depth[H // 2:] = (200.0 / (rows - H // 2 + 1))[:, None]
    boxes = []
    present = {}
    for side in ("left", "right"):
        if rng.random() < 0.7:
            color = str(rng.choice(list(COLORS)))
            x0 = int(rng.integers(4, W // 2 - 24)) + (W // 2 if side == "right" else 0)
            y0 = int(rng.integers(H // 2 - 8, H // 2 + 4))
            rgb[y0:y0 + 10, x0:x0 + 16] = COLORS[color]
            boxes.append([x0, y0, x0 + 16, y0 + 10])
            present[(color, side)] = (x0, y0)
    color, side = str(rng.choice(list(COLORS))), str(rng.choice(["left", "right"]))
    targets = []
    gt = np.zeros((H, W), bool)
    if (color, side) in present:
        x0, y0 = present[(color, side)]
        quad = np.array([[x0, y0 + 12], [x0 + 16, y0 + 12], [x0 + 18, y0 + 20], [x0 - 2, y0 + 20]], np.float64)
        gt[y0 + 12:y0 + 20, max(0, x0 - 2):x0 + 18] = True
        gt &= road
        targets.append({"amodal_polygon": quad.tolist(), "polygon": quad.tolist(), "area": int(gt.sum()),
                        "landmark_distance_m": 10.0 + i % 40, "distance_m": 12.0})
    ann = {"sample_id": f"syn-{i:04d}", "type": "single-target" if targets else "no-target",
           "instruction": f"Stop in front of the {color} car on the {side}.", "width": W, "height": H,
           "targets": targets, "family": "curbside",
           "landmarks": [{"box2d": b, "in_view": True} for b in boxes]}
    return {"rgb": rgb, "depth": depth, "road": road, "gt_mask": gt, "annotation": ann}


def synthetic_store(root, n: int, cfg: GennavConfig, seed: int = 0):
    from policies.gennav.data import build_store
    from policies.gennav.ldpm import fit_patches
    items = [synthetic_sample(i, seed=seed) for i in range(n)]
    boxes = [[b[0] / 128, b[1] / 64, b[2] / 128, b[3] / 64] for s in items for b in
             [lm["box2d"] for lm in s["annotation"]["landmarks"]]]
    pw, ph = cfg.model.ldpm.patch_size
    rects = fit_patches(np.array(boxes), cfg.model.ldpm.n_patches, pw / ph, 2.0)
    return build_store(root, iter(items), n, cfg.model, rects, seed, progress=False)
