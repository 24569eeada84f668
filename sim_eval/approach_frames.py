"""Training frames from the closed loop: what GENNAV sees while the ego drives
toward a target (far and near, the target half out of view, the ego turning
into a bay) or past every landmark of a no-target scene, frame after frame.

`approach_samples(cfg)` drives episodes of train-only suite draws
(`cfg.draw_start`, +1, ...; see policies.gennav.config.ApproachConfig) with
the oracle in the harness's own closed loop (closed_loop.run_episode, the
same renderer, controller and per-frame ground truth as `sim-eval run`). A
recording policy stands in for the oracle: it is handed each grounding frame
exactly as GENNAV would be (640x360 from the loop's native view, depth,
road) plus the frame's ground truth (at the scenario's resolution), keeps
the frame with probability `cfg.keep` (seeded by the frame id), or always
when `cfg.mine_with`'s model gets it wrong, and answers with the oracle's
polygons. A kept frame becomes a training
sample in the store format (policies.gennav.data.build_store): the frame's
type, and for each target region present in it (its visible mask overlaps
its amodal polygon) the amodal polygon clipped to the image.

`prepare_approach_stores` builds the mixed training store (the open-loop
samples, then the approach frames) and the open-loop validation store, cached
like sim_eval.gennav.prepare_stores.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import zlib
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from envs.config import to_dict
from envs.render import PRESENT_MASK_FRACTION
from envs.samples import generate_split, generator_fingerprint, ordered_map
from policies.base import Observation, Policy, Prediction, Requirements
from policies.baselines import OraclePolicy
from policies.gennav.config import MIN_APPROACH_DRAW
from policies.gennav.data import Store, build_store, fit_rects_from_samples
from policies.registry import make_policy
from sim_eval.closed_loop import LoopConfig, run_episode
from sim_eval.errors import UserError
from sim_eval.gennav import DEFAULT_CACHE
from sim_eval.suites import TEST_DRAWS, build_suite

FRAME_SIZE = (640, 360)     # what GENNAV is handed (its Requirements.resolution)
FIT_N = 2000                # LDPM rectangles: fitted on the first open-loop samples, as prepare_split_stores


def kept(frame_id: str, keep: float, seed: int) -> bool:
    """Whether the frame `frame_id` is kept (seeded, independent of order and workers)."""
    return bool(np.random.default_rng([seed, zlib.crc32(frame_id.encode())]).random() < keep)


def _clip_convex(poly: np.ndarray, W: int, H: int) -> np.ndarray:
    """A convex pixel polygon clipped to the image [0, W] x [0, H]."""
    box = np.array([[0, 0], [W, 0], [W, H], [0, H]], np.float32)
    area, inter = cv2.intersectConvexConvex(np.asarray(poly, np.float32), box)
    return np.zeros((0, 2)) if inter is None or area <= 0 else inter.reshape(-1, 2).astype(np.float64)


def present_targets(gt, scale: tuple[float, float], shape: tuple[int, int]) -> list[dict] | None:
    """Target records (amodal polygon in the `shape` frame, visible area, distance
    placeholder) of the regions present in a frame, from its ground truth at the
    rendered resolution; None when they cannot be told apart consistently with
    the frame's type (the frame is then skipped)."""
    if gt.type == "no-target":
        return []
    Hr, Wr = gt.mask.shape
    min_px = PRESENT_MASK_FRACTION * Hr * Wr
    found = []
    for poly in gt.amodal_polygons or ():
        p = np.asarray(poly, np.float64)
        if len(p) < 3:
            continue
        m = np.zeros((Hr, Wr), np.uint8)
        cv2.fillPoly(m, [np.round(p).astype(np.int32)], 1)
        overlap = int(np.count_nonzero(m.astype(bool) & gt.mask))
        if overlap >= min_px:
            found.append((overlap, p))
    found.sort(key=lambda t: -t[0])
    if gt.type == "single-target":
        found = found[:1]
    if not found or (gt.type == "multi-target" and len(found) < 2):
        return None
    sx, sy = scale
    h, w = shape
    out = []
    for overlap, p in found:
        q = _clip_convex(p * np.array([sx, sy]), w, h)
        if len(q) < 3:
            return None
        out.append({"amodal_polygon": q.tolist(), "area": overlap, "distance_m": float("nan")})
    return out


class ApproachRecorder(Policy):
    """The oracle, driving; each frame it is shown is kept as a training sample
    (see module docstring) when `kept` says so."""

    name = "approach-recorder"
    requirements = Requirements(rgb=True, depth=True, road=True, resolution=FRAME_SIZE, ground_truth=True)

    def __init__(self, spec, keep: float, seed: int, miner: Policy | None = None):
        self.spec, self.keep, self.seed, self.miner = spec, keep, seed, miner
        self.oracle = OraclePolicy()
        self.samples: list[dict] = []
        self.skipped = 0

    def _predict(self, obs: Observation) -> Prediction:
        gt = obs.ground_truth
        Hr, Wr = gt.mask.shape
        sx, sy = obs.camera.width / Wr, obs.camera.height / Hr     # rendered -> the frame handed over
        mined = self.miner is not None and self.miner.predict(obs).exists != gt.exists   # its GT is stripped
        if mined or kept(obs.sample_id, self.keep, self.seed):
            s = self._sample(obs, (sx, sy))
            if s is None:
                self.skipped += 1
            else:
                s["annotation"]["mined"] = bool(mined)
                self.samples.append(s)
        return self.oracle.predict(obs).scaled(sx, sy)   # the loop maps the answer back by 1/sx, 1/sy

    def _sample(self, obs: Observation, scale) -> dict | None:
        gt, spec = obs.ground_truth, self.spec
        h, w = obs.rgb.shape[:2]
        targets = present_targets(gt, scale, (h, w))
        if targets is None:
            return None
        mask = cv2.resize(gt.mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        for t, poly in zip(targets, _target_masks(targets, h, w)):
            d = obs.depth[poly & mask & np.isfinite(obs.depth)]
            t["distance_m"] = float(np.median(d)) if d.size else float("nan")   # along the rays, metres
        ann = {"sample_id": obs.sample_id, "type": gt.type, "family": spec.family, "instruction": obs.instruction,
               "no_target_kind": getattr(spec, "no_target_kind", None), "width": w, "height": h,
               "targets": targets, "landmarks": [], "source": "approach"}
        return {"rgb": obs.rgb.copy(), "depth": obs.depth.copy(), "road": obs.road.copy(), "gt_mask": mask,
                "annotation": ann}


def _target_masks(targets: list[dict], h: int, w: int) -> list[np.ndarray]:
    out = []
    for t in targets:
        m = np.zeros((h, w), np.uint8)
        cv2.fillPoly(m, [np.round(np.asarray(t["amodal_polygon"])).astype(np.int32)], 1)
        out.append(m.astype(bool))
    return out


@lru_cache(maxsize=2)
def _miner(checkpoint: str) -> Policy:
    """The mining model, built once per process (workers build their own)."""
    return make_policy("gennav", checkpoint=checkpoint)


def episode_samples(job) -> list[dict]:
    """The kept frames of one episode (spec, keep, seed[, mine_with]), in step order."""
    spec, keep, seed, *mine = job
    rec = ApproachRecorder(spec, keep, seed, _miner(mine[0]) if mine and mine[0] else None)
    row = run_episode(spec, rec, LoopConfig())
    for s in rec.samples:
        s["annotation"]["episode_outcome"] = row.get("outcome")
    return rec.samples


def approach_samples(cfg, workers: int = 1) -> Iterator[dict]:
    """Training samples (dicts: rgb, depth, road, gt_mask, annotation) from the
    closed-loop episodes of each suite of `cfg.suites` at draw `cfg.draw_start`,
    then at the next draw, ... (module docstring); endless, deterministic in `cfg`."""
    for draw in itertools.count(cfg.draw_start):
        if draw in TEST_DRAWS or draw < MIN_APPROACH_DRAW:
            raise UserError(f"approach frames: draw {draw}; allowed: train-only draws >= {MIN_APPROACH_DRAW}")
        for name in cfg.suites:
            jobs = ((spec, cfg.keep, cfg.seed, cfg.mine_with) for spec in build_suite(name, draw))
            for samples in ordered_map(episode_samples, jobs, workers, chunksize=1):
                yield from samples


def approach_key(cfg) -> dict:
    """What the approach frames depend on (a store's cache key)."""
    key = {"approach": to_dict(cfg), "generator": generator_fingerprint(), "view": "native"}
    if cfg.mine_with:                        # the miner's weights, not its path (checked when the frames are made)
        if not Path(cfg.mine_with).is_file():
            raise UserError(f"data.approach.mine_with: {cfg.mine_with!r} is not a file; "
                            f"allowed: a GENNAV checkpoint path, or null")
        key["miner_sha256"] = hashlib.sha256(Path(cfg.mine_with).read_bytes()).hexdigest()
    return key


def prepare_approach_stores(gcfg, n: int, val_n: int = 1000, seed: int = 0, workers: int = 2, cache=None,
                            progress: bool = True) -> tuple[Store, Store]:
    """(train store, val store) for `sim-eval train --split train --n N --approach-n M`:
    the training store holds open-loop train samples 0..N-1 (seed `seed`) and then
    M = `gcfg.data.approach.n` approach frames; the validation store is the
    open-loop val split, as without approach frames. Built once, reused from the cache."""
    ap = gcfg.data.approach
    m = gcfg.model
    key = {"split": "train", "n": n, "val_n": val_n, "seed": seed, "input": list(m.input_size),
           "patch": list(m.ldpm.patch_size), "k": m.ldpm.n_patches, "slots": m.n_slots, "nv": m.n_vertices,
           **approach_key(ap)}
    root = Path(cache or DEFAULT_CACHE) / f"mix-{hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]}"
    if (root / "train" / "meta.json").exists() and (root / "val" / "meta.json").exists():
        return Store(root / "train"), Store(root / "val")
    gen = generate_split("train", n, seed=seed, workers=workers)
    head = list(itertools.islice(gen, min(FIT_N, n)))
    rects = fit_rects_from_samples(head, m)
    items = itertools.chain(head, gen, itertools.islice(approach_samples(ap, workers), ap.n))
    tr = build_store(root / "train", items, n + ap.n, m, rects, seed, progress)
    (root / "train" / "mix.json").write_text(json.dumps({"open_loop": n, "approach_frames": ap.n,
                                                         "approach_share": ap.n / (n + ap.n), "key": key}))
    va = build_store(root / "val", generate_split("val", val_n, seed=seed, workers=workers), val_n, m, rects, seed,
                     progress)
    return tr, va
