"""Procedural closed-loop episodes: the episode builders, suite plans and a
scenario file's `generate:` blocks.

Scenes are drawn so that a forward-driving controller can physically reach the
target: the approach to a curbside region is free for 10 m, and the bay on the
near side of a target bay is empty. No-target episodes describe a landmark
that is not there (absent colour / category, wrong side), or is there but
cannot be a target (behind the ego, passing out of view, hidden).

Every builder takes a numpy Generator and returns a spec or None (this draw
does not make one); `draw_spec` retries a builder until one lays out.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from envs.families import get_family
from envs.families.common import try_region
from envs.instructions import Descriptor, matching_landmarks, render_instruction
from envs.layout import curbside_landmark, fits, parking_landmark, random_layout
from envs.scene import polygons_overlap, rect
from envs.spec import CameraSpec, EgoSpec, GenerateSpec, LandmarkSpec, PairSpec, ScenarioSpec, TargetSpec
from envs.vocab import CATEGORIES, COLORS, RELATIONS

CAMERA = CameraSpec()           # 1600x900, the paper's resolution
EGO = EgoSpec(speed_mps=6.0)
MAX_STEPS = 150
S_RANGE = (10.0, 80.0)          # where landmarks are laid out along the road, m
TARGET_DISTANCE_M = (12.0, 75.0)
REACH_BAND_M = 4.0              # a reach episode's target lies within this of its distance
ABSENT_KINDS = ("absent_color", "absent_category", "wrong_side")
NO_TARGET_KINDS = ABSENT_KINDS + ("near_miss", "behind_ego", "passes_out_of_view", "occluded")
TARGET_TRIES = 60
REACH_TRIES = 200
PAIRED_TRIES = 200

Accept = Callable[[ScenarioSpec], bool]


def landmark_side(lm: LandmarkSpec, family: str) -> str:
    """The side of the road (curbside) or of the aisle (parking row 1: right) a landmark is on."""
    return lm.side if family == "curbside" else ("right" if lm.spot[0] == 1 else "left")


# ------------------------------------------------------------ target episodes

def _unique_descriptor(lm: LandmarkSpec, lms, family: str, rng) -> Descriptor | None:
    side = landmark_side(lm, family)
    options = [Descriptor(lm.category, lm.color), Descriptor(lm.category, lm.color, side),
               Descriptor(lm.category), Descriptor(lm.category, None, side)]
    order = rng.permutation(len(options))
    for i in order:
        d = options[int(i)]
        if matching_landmarks(d, lms) == [lm.id]:
            return d
    return None


def approach_clear(family: str, scene_landmarks, region: np.ndarray) -> bool:
    """Whether a forward-driving car can enter the region without cutting into
    a landmark: 10 m free behind a curbside region in its band; for a bay,
    the bay nearer the ego empty."""
    x0, x1 = region[:, 0].min(), region[:, 0].max()
    y0, y1 = region[:, 1].min(), region[:, 1].max()
    if family == "curbside":
        corridor = rect(x0 - 10.0, x0, y0, y1)
    else:
        if (y1 - y0) > (x1 - x0):           # a bay across the aisle
            corridor = rect(x0 - 3.0, x0, y0, y1)
        else:
            corridor = rect(x0 - 6.0, x0, y0, y1)
    return not any(polygons_overlap(corridor, lm.footprint(), margin=0.2) for lm in scene_landmarks)


def valid_targets(spec: ScenarioSpec, ids, relation: str) -> list[TargetSpec] | None:
    """Target specs for `ids` with `relation` if every region is valid and reachable."""
    mod = get_family(spec.family)
    base = mod.build_scene(replace(spec, targets=()))
    out = []
    for lid in ids:
        lm = base.landmark(lid)
        poly = try_region(base, lm, relation, mod.region_polygon)
        if poly is None or not approach_clear(spec.family, base.landmarks, poly):
            return None
        out.append(TargetSpec(relation, lid))
    return out


def shuffled_relations(rng) -> list[str]:
    """The relations in a random order (the order a builder tries them)."""
    rels = list(RELATIONS)
    rng.shuffle(rels)
    return rels


def region_distance(spec: ScenarioSpec) -> float:
    """Distance from the ego start to the nearest target region's centre, m."""
    scene = get_family(spec.family).build_scene(spec)
    x, y, _ = scene.ego_start
    return min(float(np.hypot(r.center[0] - x, r.center[1] - y)) for r in scene.regions)


def _add_twin(family: str, rng, lms: list[LandmarkSpec]) -> LandmarkSpec:
    """Add (if one fits in 20 tries) a copy of a random landmark elsewhere; returns the copied one."""
    src = lms[int(rng.integers(len(lms)))]
    for _ in range(20):
        twin = (curbside_landmark(rng, f"l{len(lms)}", S_RANGE, category=src.category, color=src.color,
                                  side=src.side, place=src.place)
                if family == "curbside" else
                parking_landmark(rng, f"l{len(lms)}", category=src.category, color=src.color,
                                 spot=(src.spot[0], int(rng.integers(24)))))
        if fits(family, twin, lms):
            lms.append(twin)
            break
    return src


def _described(family: str, rng, lms: list[LandmarkSpec], multi: bool) -> tuple[Descriptor, list[str]] | None:
    """A description and the ids it matches: exactly one landmark, or (multi) a landmark and its twin."""
    if multi:
        src = _add_twin(family, rng, lms)
        side = landmark_side(src, family)
        cands = [Descriptor(src.category, src.color), Descriptor(src.category, src.color, side)]
        d = cands[int(rng.integers(2))]
        ids = matching_landmarks(d, lms)
        return (d, ids) if len(ids) >= 2 else None
    lm = lms[int(rng.integers(len(lms)))]
    d = _unique_descriptor(lm, lms, family, rng)
    return None if d is None else (d, [lm.id])


def _min_distance(family: str, relation: str, lo: float) -> float:
    """The nearest a target may be: 25 m for a parking bay (not next_to), else 15 m."""
    return max(lo, 25.0) if family == "parking" and relation != "next_to" else max(lo, 15.0)


def target_episode(family: str, rng, multi: bool, sid: str, seed: int,
                   dist_range=TARGET_DISTANCE_M) -> ScenarioSpec | None:
    """A single- (or multi-) target episode whose region lies `dist_range` from the start, or None."""
    lms = random_layout(family, rng, s_range=S_RANGE)
    if not lms:
        return None
    described = _described(family, rng, lms, multi)
    if described is None:
        return None
    d, ids = described
    base = ScenarioSpec(id=sid, family=family, seed=seed, camera=CAMERA, ego=EGO, landmarks=tuple(lms),
                        instruction="x", max_steps=MAX_STEPS)
    for rel in shuffled_relations(rng):
        tg = valid_targets(base, ids, rel)
        if tg is None:
            continue
        text = render_instruction(None, rel, d, rng, "base", family)
        spec = replace(base, instruction=text, targets=tuple(tg),
                       type="multi-target" if multi else "single-target")
        dist = region_distance(spec)
        if not (_min_distance(family, rel, dist_range[0]) <= dist <= dist_range[1]):
            continue
        return spec
    return None


# --------------------------------------------------------- no-target episodes

def _absent_descriptor(kind: str, lms, family: str, rng) -> Descriptor | None:
    lm = lms[int(rng.integers(len(lms)))]
    side = landmark_side(lm, family)
    if kind == "absent_color":
        colors = [c for c in COLORS if c != lm.color]
        d = Descriptor(lm.category, colors[int(rng.integers(len(colors)))])
    elif kind == "absent_category":
        present = {x.category for x in lms}
        cats = [c for c in CATEGORIES if c not in present and c not in ("bus", "truck") or family == "curbside"]
        cats = [c for c in cats if c not in present]
        if not cats:
            return None
        d = Descriptor(cats[int(rng.integers(len(cats)))], lm.color if rng.random() < 0.5 else None)
    else:  # wrong_side
        other = "left" if side == "right" else "right"
        d = Descriptor(lm.category, lm.color, other)
    return d if not matching_landmarks(d, lms) else None


def _near_miss(rng) -> tuple[Descriptor, list[LandmarkSpec]] | None:
    """Curbside: several landmarks one attribute away from the description, none matching it."""
    lms = random_layout("curbside", rng, n=4, s_range=S_RANGE)
    cat = ("car", "van", "pedestrian")[int(rng.integers(3))]
    color = COLORS[int(rng.integers(len(COLORS)))]
    side = ("left", "right")[int(rng.integers(2))]
    d = Descriptor(cat, color, side)
    others = [c for c in COLORS if c != color]
    variants = [dict(category=cat, color=others[int(rng.integers(len(others)))], side=side),
                dict(category=cat, color=color, side="left" if side == "right" else "right"),
                dict(category="van" if cat == "car" else ("car" if cat == "van" else "cyclist"),
                     color=color, side=side)]
    for v in variants:
        for _ in range(20):
            cand = curbside_landmark(rng, f"l{len(lms)}", S_RANGE, **v)
            if fits("curbside", cand, lms):
                lms.append(cand)
                break
    return None if matching_landmarks(d, lms) else (d, lms)


def _present_but_no_target(kind: str, rng) -> tuple[Descriptor, list[LandmarkSpec]] | None:
    """Curbside: the described landmark is there but behind the ego, passing out of view or hidden by a bus."""
    lms = random_layout("curbside", rng, n=4, s_range=(25.0, 80.0))
    cat = ("car", "pedestrian", "van")[int(rng.integers(3))] if kind != "occluded" else "cone"
    color = COLORS[int(rng.integers(len(COLORS)))]
    side = ("left", "right")[int(rng.integers(2))]
    if kind == "behind_ego":
        s = float(rng.uniform(-15.0, -7.0))
    elif kind == "passes_out_of_view":
        s = float(rng.uniform(4.0, 7.0))
    else:
        s = None
    if kind == "occluded":
        bus_s = float(rng.uniform(30, 60))
        bus = LandmarkSpec("occluder", "bus", COLORS[int(rng.integers(len(COLORS)))], side, bus_s)
        lms = [x for x in lms if x.side != side or abs(x.s_m - bus_s) > 14]
        lms.append(bus)
        hidden = LandmarkSpec("hidden", "cone", color, side, bus_s + 6.8, place="lane")
        if not fits("curbside", hidden, lms):
            return None
        lms.append(hidden)
    else:
        lm = LandmarkSpec("described", cat, color, side, s)
        if not fits("curbside", lm, lms):
            return None
        lms.append(lm)
    d = Descriptor(cat, color, side)
    if matching_landmarks(d, lms) != [lms[-1].id]:    # another landmark fits the words: it would be a target
        return None
    return d, lms


def no_target_episode(family: str, rng, kind: str, sid: str, seed: int) -> ScenarioSpec | None:
    """A no-target episode of `kind` (NO_TARGET_KINDS; all but the absent kinds are curbside), or None."""
    lms = random_layout(family, rng, s_range=S_RANGE)     # drawn for every kind (the shipped draws depend on it)
    if kind in ABSENT_KINDS:
        d = _absent_descriptor(kind, lms, family, rng)
    elif kind in NO_TARGET_KINDS:
        family = "curbside"
        made = _near_miss(rng) if kind == "near_miss" else _present_but_no_target(kind, rng)
        if made is None:
            return None
        d, lms = made
    else:
        raise ValueError(f"unknown no-target kind {kind!r}; allowed: {', '.join(NO_TARGET_KINDS)}")
    if d is None:
        return None
    rel = ("behind", "next_to", "in_front_of")[int(rng.integers(3))]
    text = render_instruction(None, rel, d, rng, "base", family)
    return ScenarioSpec(id=sid, family=family, seed=seed, camera=CAMERA, ego=EGO, landmarks=tuple(lms),
                        instruction=text, targets=(), max_steps=MAX_STEPS, type="no-target")


# ------------------------------------------------------- paired counterfactuals

PAIRED_DISTANCE_M = (15.0, 75.0)


def paired_scene(family: str, rng, sid: str, seed: int) -> list[ScenarioSpec] | None:
    """[target, attribute twin, relation twin] of one scene, or None if this draw
    does not make them: the twins share everything but the instruction (and the
    targets it implies); the attribute twin changes the landmark's colour to one
    no landmark of that kind has (a no-target episode), the relation twin names
    another relation to the same landmark."""
    lms = random_layout(family, rng, s_range=S_RANGE)
    if not lms:
        return None
    lm = lms[int(rng.integers(len(lms)))]
    if lm.color is None:
        return None
    cands = [Descriptor(lm.category, lm.color), Descriptor(lm.category, lm.color, landmark_side(lm, family))]
    d = next((c for c in (cands[i] for i in rng.permutation(2)) if matching_landmarks(c, lms) == [lm.id]), None)
    if d is None:
        return None
    absent = [c for c in COLORS if c != lm.color and not matching_landmarks(replace(d, color=c), lms)]
    if not absent:
        return None
    d_absent = replace(d, color=absent[int(rng.integers(len(absent)))])
    base = ScenarioSpec(id=sid, family=family, seed=seed, camera=CAMERA, ego=EGO, landmarks=tuple(lms),
                        instruction="x", max_steps=MAX_STEPS)
    rels = []
    for rel in shuffled_relations(rng):
        tg = valid_targets(base, [lm.id], rel)
        if tg is not None:
            dist = region_distance(replace(base, targets=tuple(tg)))
            if _min_distance(family, rel, PAIRED_DISTANCE_M[0]) <= dist <= PAIRED_DISTANCE_M[1]:
                rels.append((rel, tg))
        if len(rels) == 2:
            break
    if len(rels) < 2:
        return None
    (rel, tg), (rel2, tg2) = rels
    text_seed = int(rng.integers(2**31))     # one phrasing draw for all three: the texts differ only in the slot

    def text(relation: str, desc: Descriptor) -> str:
        return render_instruction(None, relation, desc, np.random.default_rng(text_seed), "base", family)

    target = replace(base, id=f"{sid}-target", instruction=text(rel, d), targets=tuple(tg), type="single-target",
                     pair=PairSpec(sid, "target"))
    attribute = replace(base, id=f"{sid}-attribute", instruction=text(rel, d_absent), targets=(), type="no-target",
                        pair=PairSpec(sid, "attribute"))
    relation = replace(base, id=f"{sid}-relation", instruction=text(rel2, d), targets=tuple(tg2),
                       type="single-target", pair=PairSpec(sid, "relation"))
    return [target, attribute, relation]


def paired_episodes(name: str, scenes: int, seed: int, tries: int = PAIRED_TRIES) -> list[ScenarioSpec]:
    """`scenes` paired scenes (curbside and parking 2:1), three episodes each, deterministic in `seed`."""
    out: list[ScenarioSpec] = []
    for i in range(scenes):
        fam = "parking" if i % 3 == 2 else "curbside"
        rng = np.random.default_rng([seed, i])
        for _ in range(tries):
            group = paired_scene(fam, rng, f"{name}-{i:03d}", int(seed * 1000 + i))
            if group is not None:
                for spec in group:
                    get_family(spec.family).build_scene(spec)   # must lay out
                out += group
                break
        else:
            raise RuntimeError("could not draw a paired scene")
    return out


# ------------------------------------------------------------------ drawing

def draw_spec(builder: Callable[[], ScenarioSpec | None], tries: int = TARGET_TRIES,
              accept: Accept | None = None) -> ScenarioSpec:
    """The first spec `builder` makes that lays out and that `accept` (when
    given) passes; each refused spec costs a try."""
    for _ in range(tries):
        spec = builder()
        if spec is not None:
            get_family(spec.family).build_scene(spec)   # must lay out
            if accept is not None and not accept(spec):
                continue
            return spec
    raise RuntimeError("could not draw a scenario")


@dataclass(frozen=True)
class PlannedEpisode:
    """One episode of a suite plan: a family and what to draw there."""

    family: str
    type: str                        # single-target, multi-target or no-target
    no_target_kind: str | None = None  # a NO_TARGET_KINDS entry (id gets it as a suffix); None: ABSENT_KINDS by index
    reach_m: float | None = None     # a single target REACH_BAND_M around this distance


def draw_planned(item: PlannedEpisode, index: int, rng, sid: str, seed: int,
                 accept: Accept | None = None) -> ScenarioSpec:
    """Episode `index` of a plan; `accept` applies to target episodes."""
    fam = item.family
    if item.reach_m is not None:
        d = item.reach_m
        band = (d - REACH_BAND_M, d + REACH_BAND_M)
        return draw_spec(lambda: target_episode(fam, rng, False, sid, seed, band), REACH_TRIES, accept)
    if item.type == "no-target":
        kind = item.no_target_kind or ABSENT_KINDS[index % len(ABSENT_KINDS)]
        spec = draw_spec(lambda: no_target_episode(fam, rng, kind, sid, seed))
        return spec if item.no_target_kind is None else replace(spec, id=f"{sid}-{kind}")
    return draw_spec(lambda: target_episode(fam, rng, item.type == "multi-target", sid, seed), accept=accept)


# -------------------------------------------------------------------- plans

_SMOKE = (("curbside", "single-target"), ("parking", "single-target"), ("curbside", "no-target"),
          ("curbside", "multi-target"), ("parking", "no-target"), ("curbside", "single-target"),
          ("parking", "multi-target"), ("curbside", "no-target"), ("curbside", "single-target"),
          ("parking", "single-target"))


def smoke_plan(n: int) -> tuple[PlannedEpisode, ...]:
    """A hand-mixed plan of both families and all three types (cycling after 10)."""
    return tuple(PlannedEpisode(*_SMOKE[i % len(_SMOKE)]) for i in range(n))


def mixed_plan(n: int) -> tuple[PlannedEpisode, ...]:
    """Curbside and parking 3:2; no-, single- and multi-target 3:5:2 (spread by a stride of 7919)."""
    out = []
    for i in range(n):
        r = (i * 7919) % 10
        out.append(PlannedEpisode("curbside" if i % 5 < 3 else "parking",
                                  "no-target" if r < 3 else ("single-target" if r < 8 else "multi-target")))
    return tuple(out)


def _reach_m(i: int) -> float:
    """Episode i's target distance, cycling over 15-60 m in ten steps (to 0.1 m)."""
    return float(f"{15 + 45 * (i % 10) / 9:.1f}")


def reach_plan(n: int) -> tuple[PlannedEpisode, ...]:
    """One target at 15-60 m, curbside and parking 2:1."""
    return tuple(PlannedEpisode("curbside" if i % 3 else "parking", "single-target", reach_m=_reach_m(i))
                 for i in range(n))


def parking_reach_plan(n: int) -> tuple[PlannedEpisode, ...]:
    """The parking lot alone: one target at 15-60 m, bays across the aisle and targets along it."""
    return tuple(PlannedEpisode("parking", "single-target", reach_m=_reach_m(i)) for i in range(n))


def no_target_kinds_plan(n: int) -> tuple[PlannedEpisode, ...]:
    """Every no-target kind in turn, curbside and parking 2:1 (kinds other than the absent ones are curbside)."""
    return tuple(PlannedEpisode("curbside" if i % 3 else "parking", "no-target",
                                no_target_kind=NO_TARGET_KINDS[i % len(NO_TARGET_KINDS)]) for i in range(n))


PLANS: dict[str, Callable[[int], tuple[PlannedEpisode, ...]]] = {
    "smoke": smoke_plan, "mixed": mixed_plan, "reach": reach_plan, "parking-reach": parking_reach_plan,
    "no-target-kinds": no_target_kinds_plan,
}


# ------------------------------------------------------------ generate: blocks

def expand_generate(block: GenerateSpec, index: int, limit: int | None = None) -> list[ScenarioSpec]:
    """Scenarios of a scenario file's `generate:` block (the `index`-th),
    deterministic in its seed; only the first `limit` are drawn (the same as
    the first `limit` of all of them)."""
    rng_types = np.random.default_rng([block.seed, 99])
    types = list(block.mix)
    p = np.array([block.mix[t] for t in types], dtype=float)
    out = []
    for i in range(block.count if limit is None else min(limit, block.count)):
        typ = types[int(rng_types.choice(len(types), p=p / p.sum()))]
        rng = np.random.default_rng([block.seed, index, i])
        spec = draw_planned(PlannedEpisode(block.family, typ), i, rng, f"gen{index}-{i:04d}",
                            int(block.seed * 100_000 + i))
        out.append(replace(spec, camera=block.camera, traffic=block.traffic, max_steps=block.max_steps))
    return out
