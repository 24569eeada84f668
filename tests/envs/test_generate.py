"""Procedural episodes (envs.generate), suite draws (envs.draws) and a scenario
file's `generate:` blocks expanded by envs.scenario_file.load_episodes."""
from __future__ import annotations

import numpy as np
import pytest

from envs import generate as G
from envs.draws import DEV_DRAW, draw_episode_id, draw_of, draw_suite
from envs.families import get_family
from envs.instructions import matching_landmarks, parse_instruction
from envs.scenario_file import load_episodes, load_scenario_file, plain_scenario, scenario_file_text
from envs.spec import CameraSpec, GenerateSpec, TrafficSpec


def _drawn(builder, n: int, seed: int = 0):
    """The first `n` specs `builder(rng, i)` makes (skipping this draw's Nones)."""
    out = []
    for i in range(200):
        spec = builder(np.random.default_rng([seed, i]), i)
        if spec is not None:
            out.append(spec)
        if len(out) == n:
            return out
    raise AssertionError("the builder made too few episodes")


@pytest.mark.parametrize("family", ["curbside", "parking"])
@pytest.mark.parametrize("multi", [False, True])
def test_a_target_episode_describes_its_targets_at_a_reachable_distance(family, multi):
    for spec in _drawn(lambda rng, i: G.target_episode(family, rng, multi, f"t{i}", i), 4):
        _, d = parse_instruction(spec.instruction)
        ids = matching_landmarks(d, spec.landmarks)
        assert sorted(ids) == sorted(t.landmark for t in spec.targets)
        assert (len(ids) >= 2) == multi and spec.type == ("multi-target" if multi else "single-target")
        lo = 25.0 if family == "parking" and spec.targets[0].relation != "next_to" else 15.0
        assert lo <= G.region_distance(spec) <= G.TARGET_DISTANCE_M[1]
        scene = get_family(family).build_scene(spec)
        assert all(G.approach_clear(family, scene.landmarks, r.polygon) for r in scene.regions)


def test_a_reach_band_puts_the_target_within_4_m():
    for spec in _drawn(lambda rng, i: G.target_episode("curbside", rng, False, f"r{i}", i, (36.0, 44.0)), 3):
        assert 36.0 <= G.region_distance(spec) <= 44.0


@pytest.mark.parametrize("kind", G.NO_TARGET_KINDS)
def test_every_no_target_kind_has_no_target_and_no_visible_match(kind):
    for spec in _drawn(lambda rng, i: G.no_target_episode("curbside", rng, kind, f"n{i}", i), 2):
        assert spec.targets == () and spec.type == "no-target"
        _, d = parse_instruction(spec.instruction)
        matches = matching_landmarks(d, spec.landmarks)
        if kind in G.ABSENT_KINDS or kind == "near_miss":
            assert matches == []
        else:      # there, but behind the ego, passing out of view or hidden (other landmarks are not
            # checked: no-target-stress-006-occluded has a second matching cone)
            assert {"behind_ego": "described", "passes_out_of_view": "described", "occluded": "hidden"}[kind] in matches


def test_an_unknown_no_target_kind_names_the_allowed_ones():
    with pytest.raises(ValueError, match="allowed: absent_color"):
        G.no_target_episode("curbside", np.random.default_rng(0), "nowhere", "x", 0)


def test_draw_spec_retries_until_accepted_and_gives_up_after_its_tries():
    made = _drawn(lambda rng, i: G.target_episode("curbside", rng, False, f"a{i}", i), 3)
    it = iter([None] + made)
    assert G.draw_spec(lambda: next(it), accept=lambda s: s.id != made[0].id) == made[1]
    with pytest.raises(RuntimeError, match="could not draw"):
        G.draw_spec(lambda: None, tries=3)
    with pytest.raises(RuntimeError):
        G.draw_spec(lambda: made[0], tries=3, accept=lambda s: False)


def test_paired_scenes_are_three_twins_of_one_scene():
    eps = G.paired_episodes("p", 3, 5)
    assert [s.id for s in eps[:3]] == ["p-000-target", "p-000-attribute", "p-000-relation"]
    assert [s.family for s in eps[::3]] == ["curbside", "curbside", "parking"]
    for i in range(0, len(eps), 3):
        t, a, r = eps[i:i + 3]
        assert t.landmarks == a.landmarks == r.landmarks and len({t.instruction, a.instruction, r.instruction}) == 3
        assert a.targets == () and [x.landmark for x in r.targets] == [x.landmark for x in t.targets]
        assert r.targets[0].relation != t.targets[0].relation
    assert G.paired_episodes("p", 3, 5) == eps


def test_the_plans():
    assert len(G.smoke_plan(10)) == 10 and G.smoke_plan(12)[10] == G.smoke_plan(10)[0]
    mixed = G.mixed_plan(120)
    assert [sum(p.type == t for p in mixed) for t in ("no-target", "single-target", "multi-target")] == [36, 60, 24]
    assert sum(p.family == "curbside" for p in mixed) == 72
    assert [p.reach_m for p in G.reach_plan(10)] == [15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0]
    assert {p.family for p in G.parking_reach_plan(20)} == {"parking"}
    assert [p.no_target_kind for p in G.no_target_kinds_plan(7)] == list(G.NO_TARGET_KINDS)
    assert set(G.PLANS) == {"smoke", "mixed", "reach", "parking-reach", "no-target-kinds"}


def test_a_draw_is_deterministic_its_ids_carry_it_and_limit_is_a_prefix():
    plan = G.smoke_plan(4)
    a, b = draw_suite("s", plan, 1, draw=7), draw_suite("s", plan, 1, draw=7)
    zero = draw_suite("s", plan, 1)
    assert a == b and [s.type for s in a] == [s.type for s in zero]
    assert [s.id for s in zero] == [f"s-{i:03d}" for i in range(4)] and [draw_of(s.id) for s in a] == [7] * 4
    assert draw_suite("s", plan, 1, draw=7, limit=2) == a[:2]
    assert all(x.landmarks != y.landmarks for x, y in zip(a, zero))
    assert draw_suite("s", plan, 2) != zero                   # the seed matters
    for bad in (-1, True, 1.5):
        with pytest.raises(ValueError, match="non-negative integer"):
            draw_suite("s", plan, 1, draw=bad)


def test_a_draw_keeps_only_accepted_target_episodes():
    seen = []
    plan = (G.PlannedEpisode("curbside", "single-target"), G.PlannedEpisode("curbside", "no-target"))
    draw_suite("s", plan, 1, draw=3, accept=lambda s: seen.append(s.id) or True)
    assert seen == ["s-d3-000"]                             # no-target episodes have nothing to check
    with pytest.raises(RuntimeError):
        draw_suite("s", plan[:1], 1, draw=3, accept=lambda s: False)


def test_episode_ids_and_draws_round_trip():
    assert draw_episode_id("core", DEV_DRAW, 7) == "core-007" and draw_of("core-007") == DEV_DRAW
    assert draw_episode_id("core", 101, 7) == "core-d101-007" and draw_of("core-d101-007") == 101
    assert draw_of("no-target-stress-d4-003-occluded") == 4


def test_a_generate_block_follows_its_mix_settings_and_seed(tmp_path):
    block = GenerateSpec("parking", 6, seed=5, mix={"no-target": 1.0}, camera=CameraSpec(width=320, height=180),
                         traffic=TrafficSpec(count=2), max_steps=90)
    specs = G.expand_generate(block, 0)
    assert len(specs) == 6 and {s.type for s in specs} == {"no-target"}
    assert all(s.camera == block.camera and s.traffic == block.traffic and s.max_steps == 90 for s in specs)
    assert [s.id for s in specs] == [f"gen0-{i:04d}" for i in range(6)]
    assert G.expand_generate(block, 0, limit=2) == specs[:2] and G.expand_generate(block, 0) == specs
    assert G.expand_generate(block, 1) != specs                # the block's index is part of its seed


def test_load_episodes_is_scripted_then_generated_and_episodes_cuts_across(tmp_path):
    scripted = _drawn(lambda rng, i: G.target_episode("curbside", rng, False, f"s{i}", i), 2)
    f = tmp_path / "mixed.yaml"
    f.write_text(scenario_file_text(scripted, "# two scripted\n")
                 + "generate: [{family: curbside, count: 3, seed: 1}, {family: parking, count: 2, seed: 2}]\n")
    all_ = load_episodes(f)
    assert all_[:2] == scripted and [s.id for s in all_[2:]] == ["gen0-0000", "gen0-0001", "gen0-0002",
                                                                  "gen1-0000", "gen1-0001"]
    assert load_episodes(f, 4) == all_[:4] and load_episodes(f, 1) == all_[:1]


def test_a_written_scenario_file_loads_back_the_same_episodes(tmp_path):
    specs = draw_suite("w", G.smoke_plan(5), 9)
    f = tmp_path / "w.yaml"
    f.write_text(scenario_file_text(specs, "# header\n"))
    assert f.read_text().startswith("# header\nscenarios:\n")
    assert list(load_scenario_file(f).scenarios) == specs
    plain = plain_scenario(specs[0])
    assert "camera" not in plain and "traffic" not in plain and "appearance" not in plain and "pair" not in plain
    assert "camera" in plain_scenario(G.expand_generate(GenerateSpec("curbside", 1, camera=CameraSpec(width=320)),
                                                        0)[0])


@pytest.mark.parametrize("kind", ["behind_ego", "passes_out_of_view", "occluded"])
def test_a_present_but_no_target_episode_has_no_other_landmark_that_fits_its_words(kind):
    """The described landmark is out of reach (behind, passing, hidden); no other
    landmark may fit the description, or the episode would have a target."""
    made = 0
    for i in range(150):
        out = G._present_but_no_target(kind, np.random.default_rng([7, i]))
        if out is not None:
            d, lms = out
            assert matching_landmarks(d, lms) == [lms[-1].id], (kind, i)
            made += 1
    assert made > 50
