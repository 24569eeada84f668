"""Random landmark layouts for each scene family, drawn from a numpy Generator.

Used by procedural scenarios (`generate:` blocks, the benchmark, the default
Gymnasium reset). Layouts are always valid: no overlaps, everything on its
allowed place."""
from __future__ import annotations

import numpy as np

from envs import fastrng

from envs.families import curbside, parking
from envs.scene import polygons_overlap
from envs.spec import LandmarkSpec
from envs.vocab import COLORS

CURB_CATEGORIES = ("car", "van", "truck", "bus", "pedestrian", "cyclist", "cone")
CURB_WEIGHTS = np.array([0.30, 0.10, 0.08, 0.06, 0.22, 0.12, 0.12])
PARK_CATEGORIES = ("car", "van", "pedestrian", "cyclist", "cone")
PARK_WEIGHTS = np.array([0.62, 0.15, 0.1, 0.05, 0.08])


_CDFS: dict[bytes, np.ndarray] = {}


def _choice(rng: np.random.Generator, items, weights=None):
    if weights is None:
        return items[int(rng.integers(len(items)))]
    key = weights.tobytes()
    cum = _CDFS.get(key)
    if cum is None:
        cum = _CDFS[key] = fastrng.cdf(weights)
    return items[fastrng.weighted_index(rng, weights, cum)]


def curbside_landmark(rng: np.random.Generator, lid: str, s_range=(10.0, 85.0), **fixed) -> LandmarkSpec:
    cat = fixed.get("category") or _choice(rng, CURB_CATEGORIES, CURB_WEIGHTS)
    place = fixed.get("place") or _choice(rng, curbside.PLACES_FOR[cat])
    return LandmarkSpec(
        id=lid, category=cat, color=fixed.get("color") or _choice(rng, COLORS),
        side=fixed.get("side") or _choice(rng, ("left", "right")),
        s_m=float(round(fixed.get("s_m") if fixed.get("s_m") is not None else fastrng.uniform(rng, *s_range), 1)),
        place=place if place != "lane" or cat in ("pedestrian", "cyclist") else None,
    )


def parking_landmark(rng: np.random.Generator, lid: str, **fixed) -> LandmarkSpec:
    cat = fixed.get("category") or _choice(rng, PARK_CATEGORIES, PARK_WEIGHTS)
    spot = fixed.get("spot") or (int(rng.integers(2)), int(rng.integers(parking.N_SPOTS)))
    return LandmarkSpec(id=lid, category=cat, color=fixed.get("color") or _choice(rng, COLORS), spot=tuple(spot))


def fits(family: str, new: LandmarkSpec, existing: list[LandmarkSpec], margin: float = 0.8) -> bool:
    """Whether `new` can join `existing` without overlapping any of them."""
    mod = curbside if family == "curbside" else parking
    if family == "parking" and any(e.spot == new.spot for e in existing):
        return False
    try:
        a = mod.place_landmark(0, new, "")
    except ValueError:
        return False
    for i, e in enumerate(existing):
        b = mod.place_landmark(i, e, "")
        if polygons_overlap(a.footprint(), b.footprint(), margin=margin):
            return False
    return True


def random_layout(family: str, rng: np.random.Generator, n: int | None = None,
                  s_range=(10.0, 85.0)) -> list[LandmarkSpec]:
    """`n` random landmarks (default 4-9 curbside, 6-16 parking) that fit together."""
    if n is None:
        n = int(rng.integers(4, 10)) if family == "curbside" else int(rng.integers(6, 17))
    out: list[LandmarkSpec] = []
    tries = 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        lid = f"l{len(out)}"
        cand = (curbside_landmark(rng, lid, s_range) if family == "curbside" else parking_landmark(rng, lid))
        if fits(family, cand, out):
            out.append(cand)
    return out
