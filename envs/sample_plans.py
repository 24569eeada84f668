"""Per sample type, the plan of a sample: descriptors that match exactly the
chosen landmarks (or, for no-target samples, none of them, usually beside a
hard negative), the relation, and the target landmarks."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from envs import fastrng
from envs.instructions import PEOPLE, Descriptor, LandmarkFacts
from envs.sample_layout import _family_category_weights, _Layout, _new_landmark, _one_off, _places_for
from envs.vocab import COLORS, SIDES

NO_TARGET_KINDS = {"absent_color": 0.36, "wrong_side": 0.27, "absent_category": 0.32, "absent_ordinal": 0.05}
NEAR_MISS_SHARE = 0.6        # no-target samples that get explicit near misses
# relations of no-target samples whose near miss has no usable region: about
# the marginal of target samples, so that the relation does not betray the type
RELATION_PRIOR = {"behind": 0.38, "in_front_of": 0.1, "left_of": 0.14, "right_of": 0.14, "next_to": 0.24}
DISTRACTOR_SHARE = 0.6       # target samples that get an explicit one-off distractor
ORDINAL_GAP_M = 3.0


# ---------------------------------------------------------------------------
# descriptors
# ---------------------------------------------------------------------------

_SUBSETS = (  # extra attributes beside the category, with weights
    (("color",), 3.0), (("side",), 2.0), (("color", "side"), 3.0), ((), 0.6), (("place",), 0.8),
    (("color", "place"), 0.8), (("side", "place"), 0.8), (("color", "side", "place"), 0.6),
)


def _subset_order(rng: np.random.Generator, category: str) -> list[tuple[str, ...]]:
    subsets = [s for s, _ in _SUBSETS]
    w = np.array([wt * (0.3 if ("place" in s and category not in PEOPLE + ("cone",)) else 1.0)
                  for s, wt in _SUBSETS])
    order = rng.choice(len(subsets), size=len(subsets), replace=False, p=w / w.sum())
    return [subsets[int(i)] for i in order]


def _descriptor_of(f: LandmarkFacts, attrs: tuple[str, ...]) -> Descriptor:
    return Descriptor(f.category, f.color if "color" in attrs else None, f.side if "side" in attrs else None,
                      f.place if "place" in attrs else None)


def _ordinal_ok(lay: _Layout, idx: list[int]) -> bool:
    """Base matches countable: all predicted visible, ahead, and apart along the road."""
    xs = sorted(lay.facts[i].x for i in idx)
    if any(not lay.visible(i) for i in idx):
        return False
    return all(b - a >= ORDINAL_GAP_M for a, b in zip(xs, xs[1:]))


def _ordinal_descriptor(lay: _Layout, t: int) -> Descriptor | None:
    f = lay.facts[t]
    for attrs in [("side",), ("color", "side"), (), ("color",)]:
        base = _descriptor_of(f, attrs)
        hits = lay.matches(base)
        if len(hits) < 2 or not _ordinal_ok(lay, hits):
            continue
        order = sorted(hits, key=lambda i: (lay.facts[i].x, lay.facts[i].id))
        k = order.index(t) + 1
        if k <= 3:
            return replace(base, ordinal=k)
    return None


def _unique_descriptor(lay: _Layout, rng: np.random.Generator, t: int) -> Descriptor | None:
    if float(rng.random()) < 0.35:
        d = _ordinal_descriptor(lay, t)
        if d is not None:
            return d
    f = lay.facts[t]
    for attrs in _subset_order(rng, f.category):
        d = _descriptor_of(f, attrs)
        if lay.matches(d) == [t]:
            return d
    return _ordinal_descriptor(lay, t)



# ---------------------------------------------------------------------------
# plans per type
# ---------------------------------------------------------------------------

@dataclass
class _Plan:
    descriptor: Descriptor
    relation: str
    targets: list[int]           # layout indices
    no_target_kind: str | None = None


def _plan_single(lay: _Layout, rng: np.random.Generator) -> _Plan | None:
    cands = [i for i in range(len(lay.specs)) if lay.visible(i)]
    rng.shuffle(cands)
    for t in cands[:4]:
        rels = lay.good_relations(t)
        if not rels:
            continue
        rel = fastrng.pick(rng, rels)
        d = _unique_descriptor(lay, rng, t)
        if d is None:
            continue
        if float(rng.random()) < DISTRACTOR_SHARE:
            extra = _one_off(lay, rng, d, lay.facts[t], [lay.region(t, rel)])
            if extra is not None:
                lay.add(*extra[0])
                if lay.matches(d) != [t] or not lay.good(t, rel):
                    lay.pop()
        return _Plan(d, rel, [t])
    return None


_MULTI_SUBSETS = ((("color",), 3.0), (("side",), 2.0), (("color", "side"), 3.0), ((), 1.0),
                  (("side", "place"), 0.7), (("color", "place"), 0.5), (("place",), 0.5))


def _plan_multi(lay: _Layout, rng: np.random.Generator) -> _Plan | None:
    cands = [i for i in range(len(lay.specs)) if lay.visible(i)]
    rng.shuffle(cands)
    subsets = [a for a, _ in _MULTI_SUBSETS]
    w = np.array([wt for _, wt in _MULTI_SUBSETS])
    for t in cands[:3]:
        rels = lay.good_relations(t)
        if not rels:
            continue
        f = lay.facts[t]
        rel = fastrng.pick(rng, rels)
        d = hits = None
        for k in rng.choice(len(subsets), size=len(subsets), replace=False, p=w / w.sum()):
            cand = _descriptor_of(f, subsets[int(k)])
            h = lay.matches(cand)
            if all(lay.visible(i) and lay.good(i, rel) for i in h):
                d, hits = cand, h
                break
        if d is None:
            continue
        want = 2 if float(rng.random()) < 0.75 else 3
        for _ in range(6):
            if len(hits) >= want:
                break
            # a clone: the described attributes, the rest random
            color = d.color or fastrng.pick(rng, COLORS)
            side = d.side or (f.side if rel in ("left_of", "right_of") else fastrng.pick(rng, SIDES))
            dplace = d.place or fastrng.pick(rng, _places_for(lay.family, d.category))
            protect = [lay.region(i, rel) for i in hits]
            spec = _new_landmark(lay, rng, d.category, color, side, dplace, protect, near=f.x)
            if spec is None:
                continue
            lay.add(*spec)
            new = lay.matches(d)
            last = len(lay.specs) - 1
            if new == hits + [last] and lay.visible(last) and all(lay.good(i, rel) for i in new):
                hits = new
            else:
                lay.pop()
        if len(hits) < 2:
            continue
        if float(rng.random()) < DISTRACTOR_SHARE * 0.6:
            extra = _one_off(lay, rng, d, f, [lay.region(i, rel) for i in hits])
            if extra is not None:
                lay.add(*extra[0])
                if lay.matches(d) != hits or not all(lay.good(i, rel) for i in hits):
                    lay.pop()
        return _Plan(d, rel, hits)
    return None


def _relation_for(lay: _Layout, rng: np.random.Generator, i: int | None, side: str | None) -> str:
    """A relation as a target sample would have it (so the relation never
    betrays the type): one valid for the near-miss landmark if any."""
    if i is not None:
        good = lay.good_relations(i)
        if good:
            return fastrng.pick(rng, good)
    opts = dict(RELATION_PRIOR)
    if lay.family == "curbside":
        if side != "left":
            opts.pop("right_of")     # off the road for a right-side landmark
        if side != "right":
            opts.pop("left_of")
    return fastrng.weighted_key(rng, opts)


def _plan_none(lay: _Layout, rng: np.random.Generator) -> _Plan | None:
    kind = fastrng.weighted_key(rng, NO_TARGET_KINDS)
    absent_cat = None
    if kind == "absent_category":
        # drawn as layouts draw categories and removed from the scene if
        # present: every category is described as often as in target samples
        cats, weights = _family_category_weights(lay.family)
        absent_cat = fastrng.weighted_key(rng, dict(zip(cats, weights)))
        if any(f.category == absent_cat for f in lay.facts):
            lay.remove_category(absent_cat)
    vis = [i for i in range(len(lay.specs)) if lay.visible(i)]
    if not vis:
        return None
    # the near miss is drawn like a target (visible, with a usable region), so
    # that categories and relations are described as often in both cases
    n = fastrng.pick(rng, vis)
    if not lay.good_relations(n):
        usable = [i for i in vis if lay.good_relations(i)]
        n = fastrng.pick(rng, usable) if usable else n
    f = lay.facts[n]
    d: Descriptor | None = None
    if kind == "absent_color":
        extra = fastrng.pick(rng, [(), ("side",), ("side",), ("place",)])
        base = _descriptor_of(f, ("color",) + extra)
        colors = [c for c in COLORS if c != f.color]
        rng.shuffle(colors)
        for c in colors:
            cand = replace(base, color=c)
            if not lay.matches(cand):
                d = cand
                break
    elif kind == "wrong_side":
        extra = fastrng.pick(rng, [(), ("color",), ("color",), ("place",)])
        base = _descriptor_of(f, ("side",) + extra)
        cand = replace(base, side="left" if f.side == "right" else "right")
        if not lay.matches(cand):
            d = cand
    elif kind == "absent_category":
        cat = absent_cat
        if all(x.category != cat for x in lay.facts):
            extra = _subset_order(rng, cat)[0]
            cand = _descriptor_of(f, extra)
            place = f.place if "place" in extra and f.place in _places_for(lay.family, cat) else None
            d = Descriptor(cat, cand.color, cand.side, place)
    else:  # absent_ordinal
        for attrs in [("side",), ("color", "side"), (), ("color",)]:
            base = _descriptor_of(f, attrs)
            hits = lay.matches(base)
            if 1 <= len(hits) <= 2 and _ordinal_ok(lay, hits):
                d = replace(base, ordinal=len(hits) + 1)
                break
    if d is None or lay.matches(d):
        return None
    rel = _relation_for(lay, rng, n, d.side)
    # near misses: landmarks one attribute away, the attribute the kind names
    # (so the kind stays true); they also keep the landmark count of no-target
    # frames like that of target frames
    attr = {"absent_color": "color", "wrong_side": "side", "absent_category": "category"}.get(kind)
    if attr is not None and float(rng.random()) < NEAR_MISS_SHARE:
        for _ in range(1 if float(rng.random()) < 0.6 else 2):
            extra = _one_off(lay, rng, d, f, [], attrs=(attr,))
            if extra is not None:
                lay.add(*extra[0])
        if lay.matches(d):
            return None
    return _Plan(d, rel, [], kind)


_PLANNERS: dict[str, Callable] = {"single-target": _plan_single, "multi-target": _plan_multi,
                                  "no-target": _plan_none}
