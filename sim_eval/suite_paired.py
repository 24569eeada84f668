"""The `paired` suite: paired counterfactual episodes (issue #23).

From each scene three episodes that share everything but the instruction (and
the targets it implies): the target episode; its no-target twin, whose
instruction changes one attribute of the described landmark (its colour, to
one no landmark of that kind has); and a twin with another relation to the
same landmark. Each carries `pair: {id, role}`; the paired metrics
(`sim_eval.metrics.paired`) count the groups a policy answers all correctly.

`python -m sim_eval.suite_paired` (re)writes sim_eval/suites/paired.yaml.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from envs.families import get_family
from envs.instructions import Descriptor, matching_landmarks, render_instruction
from envs.layout import random_layout
from envs.spec import PairSpec, ScenarioSpec
from envs.vocab import COLORS
from sim_eval.suites import CAMERA, EGO, _region_distance, _relations, _valid_targets, write_suites

NAME = "paired"
SCENES = 24
SUITE_SEED = 23
DIST_RANGE = (15.0, 75.0)


def _side(lm, family: str) -> str:
    return lm.side if family == "curbside" else ("right" if lm.spot[0] == 1 else "left")


def _reachable(spec: ScenarioSpec, relation: str) -> bool:
    lo = 25.0 if spec.family == "parking" and relation != "next_to" else DIST_RANGE[0]
    return lo <= _region_distance(spec) <= DIST_RANGE[1]


def paired_scene(family: str, rng, sid: str, seed: int) -> list[ScenarioSpec] | None:
    """[target, attribute twin, relation twin] of one scene, or None if this draw does not make them."""
    lms = random_layout(family, rng, s_range=(10.0, 80.0))
    if not lms:
        return None
    lm = lms[int(rng.integers(len(lms)))]
    if lm.color is None:
        return None
    cands = [Descriptor(lm.category, lm.color), Descriptor(lm.category, lm.color, _side(lm, family))]
    d = next((c for c in (cands[i] for i in rng.permutation(2)) if matching_landmarks(c, lms) == [lm.id]), None)
    if d is None:
        return None
    absent = [c for c in COLORS if c != lm.color and not matching_landmarks(replace(d, color=c), lms)]
    if not absent:
        return None
    d_absent = replace(d, color=absent[int(rng.integers(len(absent)))])
    base = ScenarioSpec(id=sid, family=family, seed=seed, camera=CAMERA, ego=EGO, landmarks=tuple(lms),
                        instruction="x", max_steps=150)
    rels = []
    for rel in _relations(family, rng):
        tg = _valid_targets(base, [lm.id], rel)
        if tg is not None and _reachable(replace(base, targets=tuple(tg)), rel):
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


def build_paired(name: str = NAME, scenes: int = SCENES) -> list[ScenarioSpec]:
    """The paired suite: `scenes` scenes (curbside and parking 2:1), three episodes each."""
    if name != NAME:
        raise ValueError(f"unknown suite {name!r}; this builder makes {NAME!r}")
    out: list[ScenarioSpec] = []
    for i in range(scenes):
        fam = "parking" if i % 3 == 2 else "curbside"
        rng = np.random.default_rng([SUITE_SEED, i])
        out += _draw_group(lambda: paired_scene(fam, rng, f"{NAME}-{i:03d}", int(SUITE_SEED * 1000 + i)))
    return out


def _draw_group(builder, tries: int = 200):
    for _ in range(tries):
        group = builder()
        if group is not None:
            for spec in group:
                get_family(spec.family).build_scene(spec)   # must lay out
            return group
    raise RuntimeError("could not draw a paired scene")


if __name__ == "__main__":
    for p in write_suites([NAME], build=build_paired, module="sim_eval.suite_paired"):
        print(p)
