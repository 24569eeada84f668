"""Stress augmentation of GENNAV training samples (issue 22 item 6).

The backbone is frozen and its features are cached per stored sample, so the
augmentation is per sample: sample `index` gets one condition drawn from
(seed, index) — a `1 - share` of them stay clean — and the store (and so the
cached features) holds the stressed RGB. The conditions are those of
`sim-eval stress` (sim_eval.stress), applied by the same `Stressor`: the
pixel corruptions at severities 1-5 and the scene appearances (dusk, night,
fog, rain, sun glare, shaded from the sample's depth and road buffers) at
severities 1-5. GT, depth and road are never touched. Not in the pool:
`camera_crash` (a black frame whose label says a target is there teaches
guessing), the temporal conditions (no frame history in a store), and the
instruction perturbations (text augmentation is its own switch).

Here rather than in policies/gennav/ because it applies sim_eval.stress, and
policies do not import the harness."""
from __future__ import annotations

import dataclasses
from typing import Iterable, Iterator

import numpy as np

from sim_eval.stress.apply import Stressor
from sim_eval.stress.conditions import APPEARANCE, PIXEL, SEVERITIES, Condition, Stress
from sim_eval.stress.corruptions import seed_of

POOL_VERSION = 1       # part of the store key: bump when the pool or its drawing changes
POOLS = {
    "sensor": tuple(Condition(n, s) for n in PIXEL for s in SEVERITIES),
    "appearance": tuple(Condition(n, s) for n in APPEARANCE for s in SEVERITIES),
}
POOLS["default"] = POOLS["sensor"] + POOLS["appearance"]
CLEAN = "clean"


def condition_for(index: int, aug) -> Condition | None:
    """The condition of training sample `index` under `aug` (an AugmentStressConfig); None: clean."""
    if aug is None or seed_of("augment-stress", aug.seed, index, "share") / 2.0 ** 32 >= aug.share:
        return None
    pool = POOLS[aug.conditions]
    return pool[seed_of("augment-stress", aug.seed, index, "condition") % len(pool)]


def augment_rgb(rgb: np.ndarray, depth: np.ndarray, road: np.ndarray | None, index: int, aug,
                fov_deg: float = 64.0) -> tuple[np.ndarray, str]:
    """(the RGB sample `index` is stored with, its condition label); rgb, depth, road unmodified."""
    cond = condition_for(index, aug)
    if cond is None:
        return rgb, CLEAN
    stressor = Stressor(Stress((cond,)), f"augment|{aug.seed}|{index}", fov_deg)
    return stressor.frame(rgb, 0, None, None, depth, road), str(cond)


def augment_samples(samples: Iterable, aug, labels: list | None = None) -> Iterator:
    """The samples (envs.samples.Sample or dicts with rgb, depth, road) in order,
    the i-th with its stressed RGB; `labels` (if given) collects each condition."""
    for i, s in enumerate(samples):
        if isinstance(s, dict):
            cam = s.get("annotation", {}).get("camera") or {}
            rgb, label = augment_rgb(s["rgb"], s["depth"], s.get("road"), i, aug, cam.get("fov_deg", 64.0))
            s = s if rgb is s["rgb"] else {**s, "rgb": rgb}
        else:
            rgb, label = augment_rgb(s.rgb, s.depth, s.road, i, aug, s.scenario.camera.fov_deg)
            s = s if rgb is s.rgb else dataclasses.replace(s, rgb=rgb)
        if labels is not None:
            labels.append(label)
        yield s


def store_key_part(aug) -> dict:
    """What the store key adds for `aug` ({} when off, so clean stores keep their keys)."""
    if aug is None:
        return {}
    return {"augment_stress": {"share": aug.share, "conditions": aug.conditions, "seed": aug.seed,
                               "pool": POOL_VERSION}}
