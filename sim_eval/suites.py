"""Closed-loop suites: deterministic scenario sets shipped as YAML files.

`python -m sim_eval.suites` (re)writes sim_eval/suites/*.yaml from the
builders below; `sim-eval run --suite NAME` loads them like any scenario file.
Scenes are drawn so that a forward-driving controller can physically reach the
target: the approach to a curbside region is free for 10 m, and the bay on the
near side of a target bay is empty. No-target episodes describe a landmark
that is not there (absent colour / category, wrong side), or is there but
cannot be a target (behind the ego, passing out of view, hidden).
"""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from envs.errors import InputError
from envs.config import to_dict
from envs.families import family_module
from envs.families.common import try_region
from envs.instructions import Descriptor, matching_landmarks, render_instruction
from envs.layout import curbside_landmark, fits, parking_landmark, random_layout
from envs.scene import polygons_overlap, rect
from envs.spec import CameraSpec, EgoSpec, LandmarkSpec, ScenarioSpec, TargetSpec
from envs.vocab import CATEGORIES, COLORS, RELATIONS

SUITE_DIR = Path(__file__).parent / "suites"
SUITES = ("smoke", "core", "no-target-stress", "goal-reach", "parking-reach")
DEV_DRAW = 0                    # the shipped files: the dev set, for tuning
TEST_DRAWS = (101, 102, 103)    # the test set: fresh draws, for reporting only (docs/suites.md)
CAMERA = CameraSpec()           # 1600x900, the paper's resolution
EGO = EgoSpec(speed_mps=6.0)


def _descriptor_for(lm: LandmarkSpec, family: str, rng) -> Descriptor:
    side = lm.side if family == "curbside" else ("right" if lm.spot[0] == 1 else "left")
    return Descriptor(lm.category, lm.color if rng.random() < 0.85 else None, side if rng.random() < 0.7 else None)


def _unique_descriptor(lm: LandmarkSpec, lms, family: str, rng) -> Descriptor | None:
    side = lm.side if family == "curbside" else ("right" if lm.spot[0] == 1 else "left")
    options = [Descriptor(lm.category, lm.color), Descriptor(lm.category, lm.color, side),
               Descriptor(lm.category), Descriptor(lm.category, None, side)]
    order = rng.permutation(len(options))
    for i in order:
        d = options[int(i)]
        if matching_landmarks(d, lms) == [lm.id]:
            return d
    return None


def approach_clear(family: str, scene_landmarks, region: np.ndarray, relation: str) -> bool:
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


def _valid_targets(spec: ScenarioSpec, ids, relation: str):
    """Target specs for `ids` with `relation` if every region is valid and reachable."""
    mod = family_module(spec.family)
    base = mod.build_scene(replace(spec, targets=()))
    out = []
    for lid in ids:
        lm = base.landmark(lid)
        poly = try_region(base, lm, relation, mod.region_polygon)
        if poly is None or not approach_clear(spec.family, base.landmarks, poly, relation):
            return None
        out.append(TargetSpec(relation, lid))
    return out


def _relations(family: str, rng) -> list[str]:
    rels = list(RELATIONS)
    rng.shuffle(rels)
    return rels


def _region_distance(spec: ScenarioSpec) -> float:
    scene = family_module(spec.family).build_scene(spec)
    x, y, _ = scene.ego_start
    return min(float(np.hypot(r.center[0] - x, r.center[1] - y)) for r in scene.regions)


def target_episode(family: str, rng, multi: bool, sid: str, seed: int,
                   dist_range=(12.0, 75.0)) -> ScenarioSpec | None:
    lms = random_layout(family, rng, s_range=(10.0, 80.0))
    if not lms:
        return None
    if multi:
        # add a twin of a landmark so a descriptor can match two
        src = lms[int(rng.integers(len(lms)))]
        for _ in range(20):
            twin = (curbside_landmark(rng, f"l{len(lms)}", (10.0, 80.0), category=src.category, color=src.color,
                                      side=src.side, place=src.place)
                    if family == "curbside" else
                    parking_landmark(rng, f"l{len(lms)}", category=src.category, color=src.color,
                                     spot=(src.spot[0], int(rng.integers(24)))))
            if fits(family, twin, lms):
                lms.append(twin)
                break
        side = src.side if family == "curbside" else ("right" if src.spot[0] == 1 else "left")
        cands = [Descriptor(src.category, src.color), Descriptor(src.category, src.color, side)]
        d = cands[int(rng.integers(2))]
        ids = matching_landmarks(d, lms)
        if len(ids) < 2:
            return None
    else:
        lm = lms[int(rng.integers(len(lms)))]
        d = _unique_descriptor(lm, lms, family, rng)
        if d is None:
            return None
        ids = [lm.id]
    base = ScenarioSpec(id=sid, family=family, seed=seed, camera=CAMERA, ego=EGO, landmarks=tuple(lms),
                        instruction="x", max_steps=150)
    for rel in _relations(family, rng):
        tg = _valid_targets(base, ids, rel)
        if tg is None:
            continue
        text = render_instruction(None, rel, d, rng, "base", family)
        spec = replace(base, instruction=text, targets=tuple(tg),
                       type="multi-target" if multi else "single-target")
        dist = _region_distance(spec)
        lo = max(dist_range[0], 25.0) if family == "parking" and rel != "next_to" else max(dist_range[0], 15.0)
        if not (lo <= dist <= dist_range[1]):
            continue
        return spec
    return None


def _absent_descriptor(kind: str, lms, family: str, rng) -> Descriptor | None:
    lm = lms[int(rng.integers(len(lms)))]
    side = lm.side if family == "curbside" else ("right" if lm.spot[0] == 1 else "left")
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


def no_target_episode(family: str, rng, kind: str, sid: str, seed: int) -> ScenarioSpec | None:
    lms = random_layout(family, rng, s_range=(10.0, 80.0))
    if kind in ("absent_color", "absent_category", "wrong_side"):
        d = _absent_descriptor(kind, lms, family, rng)
    elif kind == "near_miss":
        # several landmarks one attribute away from the description
        if family != "curbside":
            family = "curbside"
        lms = random_layout("curbside", rng, n=4, s_range=(10.0, 80.0))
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
                cand = curbside_landmark(rng, f"l{len(lms)}", (10.0, 80.0), **v)
                if fits("curbside", cand, lms):
                    lms.append(cand)
                    break
        if matching_landmarks(d, lms):
            return None
    elif kind in ("behind_ego", "passes_out_of_view", "occluded"):
        family = "curbside"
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
    else:
        raise ValueError(f"unknown no-target kind {kind!r}")
    if d is None:
        return None
    rel = ("behind", "next_to", "in_front_of")[int(rng.integers(3))]
    text = render_instruction(None, rel, d, rng, "base", family)
    return ScenarioSpec(id=sid, family=family, seed=seed, camera=CAMERA, ego=EGO, landmarks=tuple(lms),
                        instruction=text, targets=(), max_steps=150, type="no-target")


def _draw(builder, rng, tries: int = 60, solvable: bool = False):
    """The first spec `builder` makes that lays out (and, with `solvable`, that
    a forward-driving car can see in time: sim_eval.solvability)."""
    for _ in range(tries):
        spec = builder()
        if spec is not None:
            family_module(spec.family).build_scene(spec)   # must lay out
            if solvable and spec.targets:
                from sim_eval.solvability import check_spec
                if not check_spec(spec).solvable:
                    continue
            return spec
    raise RuntimeError("could not draw a scenario")


def _reach(i: int) -> str:
    """Episode i's target distance, cycling over 15-60 m in ten steps."""
    return f"reach:{15 + 45 * (i % 10) / 9:.1f}"


def draw_episode_id(name: str, draw: int, i: int) -> str:
    """`core-007` in the shipped draw 0, `core-d101-007` in draw 101: unique across draws."""
    return f"{name}-{i:03d}" if draw == DEV_DRAW else f"{name}-d{draw}-{i:03d}"


def build_suite(name: str, draw: int = DEV_DRAW, limit: int | None = None) -> list[ScenarioSpec]:
    """Suite `name`, draw `draw` (0: the shipped file's episodes; any other
    draw: fresh episodes from the same plan, deterministic in the draw, none
    unsolvable); only the first `limit` episodes when given."""
    if isinstance(draw, bool) or not isinstance(draw, int) or draw < 0:
        raise ValueError(f"draw {draw!r}: must be a non-negative integer")
    out: list[ScenarioSpec] = []
    if name == "smoke":
        plan = [("curbside", "single-target"), ("parking", "single-target"), ("curbside", "no-target"),
                ("curbside", "multi-target"), ("parking", "no-target"), ("curbside", "single-target"),
                ("parking", "multi-target"), ("curbside", "no-target"), ("curbside", "single-target"),
                ("parking", "single-target")]
    elif name == "core":
        plan = []
        for i in range(120):
            fam = "curbside" if i % 5 < 3 else "parking"
            r = (i * 7919) % 10
            typ = "no-target" if r < 3 else ("single-target" if r < 8 else "multi-target")
            plan.append((fam, typ))
    elif name == "goal-reach":
        plan = [("curbside" if i % 3 else "parking", _reach(i)) for i in range(40)]
    elif name == "parking-reach":     # the parking lot alone: bays across the aisle and targets along it
        plan = [("parking", _reach(i)) for i in range(100)]
    elif name == "no-target-stress":
        kinds = ["absent_color", "absent_category", "wrong_side", "near_miss", "behind_ego",
                 "passes_out_of_view", "occluded"]
        plan = [("curbside" if i % 3 else "parking", f"nt:{kinds[i % len(kinds)]}") for i in range(42)]
    else:
        raise InputError(f"unknown suite {name!r}; known: {', '.join(SUITES)}")
    suite_seed = {"smoke": 1, "core": 2, "goal-reach": 3, "no-target-stress": 4, "parking-reach": 5}[name]
    fresh = draw != DEV_DRAW
    for i, (fam, typ) in enumerate(plan[:limit]):
        rng = np.random.default_rng([suite_seed, i] if not fresh else [suite_seed, i, draw])
        sid = draw_episode_id(name, draw, i)
        seed = int(draw * 10_000 + suite_seed * 1000 + i)
        if typ == "single-target" or typ == "multi-target":
            spec = _draw(lambda: target_episode(fam, rng, typ == "multi-target", sid, seed), rng, solvable=fresh)
        elif typ == "no-target":
            kind = ("absent_color", "absent_category", "wrong_side")[i % 3]
            spec = _draw(lambda: no_target_episode(fam, rng, kind, sid, seed), rng)
        elif typ.startswith("reach:"):
            d = float(typ.split(":")[1])
            spec = _draw(lambda: target_episode(fam, rng, False, sid, seed, (d - 4.0, d + 4.0)), rng, 200,
                         solvable=fresh)
        else:
            kind = typ.split(":")[1]
            spec = _draw(lambda: no_target_episode(fam, rng, kind, sid, seed), rng)
            spec = replace(spec, id=f"{sid}-{kind}")
        out.append(spec)
    return out


def _plain(spec: ScenarioSpec) -> dict:
    d = to_dict(spec)
    if d.get("pair") is None:
        d.pop("pair", None)
    d["camera"] = {k: v for k, v in d["camera"].items() if v != getattr(CameraSpec(), k)}
    if not d["camera"]:
        del d["camera"]
    d["traffic"] = {k: v for k, v in d["traffic"].items()}
    if d["traffic"] == {"count": 0, "speed_mps": 9.0}:
        del d["traffic"]
    for lm in d["landmarks"]:
        for k in [k for k, v in lm.items() if v is None]:
            del lm[k]
    if d.get("appearance") is None:      # clear day: no appearance block
        d.pop("appearance", None)
    if d.get("camera_jitter") is None:   # a fixed camera: no camera_jitter block
        d.pop("camera_jitter", None)
    return d


def write_suites(names=SUITES, directory: Path = SUITE_DIR, build=None, module: str = "sim_eval.suites") -> list[Path]:
    """Write each named suite (built by `build`, default `build_suite`) as directory/NAME.yaml."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in names:
        specs = (build or build_suite)(name)
        path = directory / f"{name}.yaml"
        header = (f"# sim-eval closed-loop suite '{name}': {len(specs)} episodes.\n"
                  f"# Generated by `python -m {module}`; edit the builders, not this file.\n")
        path.write_text(header + yaml.safe_dump({"scenarios": [_plain(s) for s in specs]}, sort_keys=False,
                                                width=120))
        paths.append(path)
    return paths


def suite_path(name_or_file: str) -> Path:
    p = Path(name_or_file)
    if p.suffix in (".yaml", ".yml", ".json"):
        return p
    shipped = sorted(p.stem for p in SUITE_DIR.glob("*.yaml"))
    if name_or_file not in shipped:
        raise InputError(f"unknown suite {name_or_file!r}; known: {', '.join(shipped)} (or a scenario file path)")
    return SUITE_DIR / f"{name_or_file}.yaml"


if __name__ == "__main__":
    for p in write_suites(sys.argv[1:] or SUITES):
        print(p)
