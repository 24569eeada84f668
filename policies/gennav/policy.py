"""`GennavPolicy`: a GENNAV checkpoint behind the numpy `Policy` interface.

Takes any frame size (resizing is done inside: the global view at the model's
`input_size`, LDPM patches cut from the frame scaled to `ldpm.source_width`)
and returns polygons in the observation's pixel coordinates.

Decoding rule: exist_prob = 1 - p(no-target), remapped so that the model's
`exist_threshold` (tuned on validation) maps to 0.5. If exist_prob >= 0.5 the slots
with presence >= 0.5 are kept (at least the best one); if p(multi) > p(single)
at least two are kept, otherwise only the best one. With `clip_to_road` (and a
road mask in the observation) each polygon is intersected with the road mask
(target regions are drivable surface) and returned as the outer contours of
the result; a polygon whose intersection is empty is kept as is. The pixel
decoder (ablation iv) returns its thresholded mask and its contours.

Instruction embeddings are memoised per instruction (closed-loop episodes ask
the same instruction every step).
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import torch

from policies.base import CLASSES, Observation, Policy, Prediction, Requirements
from policies.gennav.checkpoint import CheckpointError, load_checkpoint
from policies.gennav.data import preprocess, to_batch
from policies.gennav.text import TextCache, make_text_encoder, pad_tokens

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints"


def default_checkpoint(name: str) -> Path:
    return CHECKPOINT_DIR / f"{name}.pt"


def calibrated_exist_prob(class_probs: np.ndarray, threshold: float = 0.5) -> float:
    """1 - p(no-target), remapped piecewise-linearly so that `threshold` becomes 0.5
    (the harness says "exists" at exist_prob >= 0.5)."""
    p = float(1.0 - class_probs[0])
    t = float(threshold)
    return 0.5 * p / t if p < t else 0.5 + 0.5 * (p - t) / (1 - t)


def select_slots(class_probs: np.ndarray, presence: np.ndarray, threshold: float = 0.5) -> list[int]:
    """Slot indices to output for one sample (see module docstring)."""
    if calibrated_exist_prob(class_probs, threshold) < 0.5:
        return []
    order = list(np.argsort(-presence))
    k = max(1, int((presence >= 0.5).sum()))
    k = max(k, 2) if class_probs[2] > class_probs[1] else 1
    return order[:min(k, len(order))]


def clip_polygon_to_mask(poly: np.ndarray, road: np.ndarray) -> list[np.ndarray]:
    H, W = road.shape
    m = np.zeros((H, W), np.uint8)
    pts = np.round(np.asarray(poly, np.float64) * 16).astype(np.int64)
    if not np.all(np.abs(pts) < 2**28):
        return [poly]
    cv2.fillPoly(m, [pts.astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    m &= road.astype(np.uint8)
    if not m.any():
        return [poly]
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = [c.reshape(-1, 2).astype(np.float64) + 0.5 for c in cs if len(c) >= 3]
    return out or [poly]


class GennavPolicy(Policy):
    name = "gennav"

    def __init__(self, checkpoint: str | Path | None = None, preset: str = "gennav", threads: int | None = None,
                 clip_to_road: bool | None = None, backbone_path: str | None = None, text_path: str | None = None,
                 model=None, cfg=None, text_cache: TextCache | None = None, exist_threshold: float | None = None):
        if threads:
            torch.set_num_threads(int(threads))
        self.name = preset
        overrides = {}
        if clip_to_road is not None:
            overrides["clip_to_road"] = bool(clip_to_road)
        if exist_threshold is not None:
            overrides["exist_threshold"] = float(exist_threshold)
        if backbone_path:
            overrides["backbone_path"] = backbone_path
        if text_path:
            overrides["text_path"] = text_path
        if model is None:
            path = Path(checkpoint) if checkpoint else default_checkpoint(preset)
            model, cfg, self.meta = load_checkpoint(path, model_overrides=overrides or None)
            self.checkpoint = str(path)
        else:
            self.meta, self.checkpoint = {}, None
        self.model, self.cfg = model.eval(), cfg
        m = cfg.model
        # trained on 640x360 frames (LDPM patches are placed in that frame): the
        # harness resizes bigger frames and maps the polygons back
        self.requirements = Requirements(rgb=True, depth=m.depth_on, road=m.road_on or m.clip_to_road,
                                         resolution=(640, 360))
        self.text = text_cache or TextCache(make_text_encoder(m.text))
        self._rng = np.random.default_rng(0)

    def describe(self) -> dict:
        d = super().describe()
        d.update(checkpoint=self.checkpoint, preset=self.name)
        return d

    # -- inference ---------------------------------------------------------
    def _text_batch(self, instructions: list[str]) -> dict:
        items = self.text.get_many(instructions)
        s, t, m = pad_tokens(items, self.cfg.model.text.max_tokens)
        return {"sent": torch.from_numpy(s), "tokens": torch.from_numpy(t), "tmask": torch.from_numpy(m)}

    def _forward(self, batch: list[Observation]) -> dict:
        m = self.cfg.model
        rects = self.model.ldpm_rects.numpy() if m.ldpm.enabled else None
        prepped = []
        for o in batch:
            if o.rgb is None:
                raise ValueError("GENNAV needs an RGB frame")
            prepped.append(preprocess(m, o.rgb, o.depth, o.road, rects, self._rng))
        b = to_batch(m, prepped)
        b.update(self._text_batch([o.instruction for o in batch]))
        with torch.inference_mode():
            out = self.model(b)
        return {k: v.float().numpy() for k, v in out.items()}

    def _decode(self, out: dict, i: int, obs: Observation) -> Prediction:
        m = self.cfg.model
        W, H = obs.rgb.shape[1], obs.rgb.shape[0]
        lg = out["exist_logits"][i]
        p = np.exp(lg - lg.max())
        p = p / p.sum()
        exist_prob = calibrated_exist_prob(p, m.exist_threshold)
        road = obs.road if (m.clip_to_road and obs.road is not None) else None
        meta = {"class": CLASSES[int(np.argmax(p))]}
        if m.decoder == "pixel":
            if exist_prob < 0.5:
                return Prediction(exist_prob, [], p, None, meta)
            ml = out["mask_logits"][i, 0]
            mask = cv2.resize((ml > 0).astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST)
            if road is not None:
                mask &= road.astype(np.uint8)
            cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            polys = [c.reshape(-1, 2).astype(np.float64) + 0.5 for c in cs if len(c) >= 3]
            return Prediction(exist_prob, polys, p, mask.astype(bool), meta)
        pres = 1 / (1 + np.exp(-out["presence_logits"][i]))
        slots = select_slots(p, pres, m.exist_threshold)
        polys = []
        for s in slots:
            poly = out["vertices"][i, s].astype(np.float64) * np.array([W, H])
            polys.extend(clip_polygon_to_mask(poly, road) if road is not None else [poly])
        meta["presence"] = [round(float(x), 3) for x in pres]
        return Prediction(exist_prob, polys, p, None, meta)

    def _predict(self, obs: Observation) -> Prediction:
        out = self._forward([obs])
        return self._decode(out, 0, obs)

    def predict_batch(self, batch: list[Observation]) -> list[Prediction]:
        if not batch:
            return []
        clean = [o if self.requirements.ground_truth or o.ground_truth is None else
                 Observation(o.instruction, o.rgb, o.camera, o.depth, o.road, None, o.sample_id) for o in batch]
        out = self._forward(clean)
        return [self._decode(out, i, o) for i, o in enumerate(clean)]


def make_gennav(checkpoint: str | None = None, preset: str = "gennav", **kw) -> GennavPolicy:
    """Registry factory: `gennav` / `gennav-paper` with their shipped checkpoints by default."""
    try:
        return GennavPolicy(checkpoint=checkpoint, preset=preset, **kw)
    except CheckpointError:
        raise
    except TypeError:
        raise


def bench_model(policy: GennavPolicy, n: int = 20, threads: int = 2, width: int = 640, height: int = 360,
                seed: int = 0) -> dict:
    """ms per sample at batch 1 and batch 32 on synthetic frames (text embedding cached;
    the uncached text encoding time is reported separately), parameter counts. The
    means are the headline figures; the medians over calls (`*_p50`) are also given
    because a machine's speed can drift during a run (cores shared with other work)."""
    from envs.spec import CameraSpec
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    cam = CameraSpec(width=width, height=height)
    obs = [Observation("Park behind the red car on the right.", rng.integers(0, 255, (height, width, 3), np.uint8),
                       cam, np.full((height, width), 20.0, np.float32), rng.random((height, width)) > 0.5)
           for _ in range(32)]
    policy.predict(obs[0])
    policy.predict_batch(obs[:4])
    calls = []
    for i in range(n):
        t = time.perf_counter()
        policy.predict(obs[i % 32])
        calls.append((time.perf_counter() - t) * 1000)
    b1 = float(np.mean(calls))
    batches = []
    for _ in range(3):
        t = time.perf_counter()
        policy.predict_batch(obs)
        batches.append((time.perf_counter() - t) * 1000 / 32)
    b32 = float(np.mean(batches))
    t = time.perf_counter()
    policy.text.encoder.encode(["Stop right behind the second blue van on the left side."])
    text_ms = (time.perf_counter() - t) * 1000
    params = sum(p.numel() for p in policy.model.parameters())
    trainable = sum(p.numel() for n_, p in policy.model.named_parameters() if not n_.startswith("backbone.")
                    or not policy.model.frozen_backbone())
    return {"policy": policy.name, "ms_per_sample_batch1": round(b1, 2), "ms_per_sample_batch32": round(b32, 2),
            "ms_per_sample_batch1_p50": round(float(np.median(calls)), 2),
            "ms_per_sample_batch32_p50": round(float(np.median(batches)), 2),
            "text_encode_ms_uncached": round(text_ms, 2), "params": int(params), "trained_params": int(trainable),
            "threads": threads, "frame": [width, height], "checkpoint": policy.checkpoint}
