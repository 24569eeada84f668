"""The paired suite: twins share the scene and differ only in the instruction; paired metrics."""
from dataclasses import replace

import pytest

from envs.families import get_family
from envs.spec import PairSpec
from sim_eval.metrics.paired import paired_summary
from sim_eval.run import load_episodes, summarize_episodes
from sim_eval.suite_paired import build_paired
from sim_eval.suites import SUITE_DIR, suite_path, write_suites


@pytest.fixture(scope="module")
def paired():
    return load_episodes(suite_path("paired"))


def test_the_shipped_paired_suite_is_what_its_builder_makes(tmp_path):
    (p,) = write_suites(["paired"], tmp_path, build=build_paired, module="sim_eval.suite_paired")
    assert p.read_bytes() == (SUITE_DIR / "paired.yaml").read_bytes()


def test_twins_share_the_scene_exactly_and_differ_only_in_the_instruction(paired):
    groups = {}
    for s in paired:
        groups.setdefault(s.pair.id, {})[s.pair.role] = s
    assert len(groups) == 24 and all(set(g) == {"target", "attribute", "relation"} for g in groups.values())
    for g in groups.values():
        t, a, r = g["target"], g["attribute"], g["relation"]
        same = lambda s: replace(s, id="", instruction="", targets=(), type=None, pair=None)  # noqa: E731
        assert same(t) == same(a) == same(r)
        assert len({t.instruction, a.instruction, r.instruction}) == 3
        assert a.targets == () and a.type == "no-target"
        assert [x.landmark for x in r.targets] == [x.landmark for x in t.targets]
        assert r.targets[0].relation != t.targets[0].relation
        # the attribute twin changes only the landmark's colour word: same length in words, one word apart
        tw, aw = t.instruction.split(), a.instruction.split()
        assert len(tw) == len(aw) and sum(x != y for x, y in zip(tw, aw)) == 1
        scene = get_family(t.family).build_scene(t)
        assert len(scene.regions) == 1


def row(pid, role, typ, outcome):
    return {"id": f"{pid}-{role}", "type": typ, "outcome": outcome, "pair": {"id": pid, "role": role}}


def test_a_pair_counts_only_when_both_are_correct():
    rows = [row("a", "target", "single-target", "success"), row("a", "attribute", "no-target", "declined"),
            row("a", "relation", "single-target", "wrong_stop"),
            row("b", "target", "single-target", "success"), row("b", "attribute", "no-target", "false_stop"),
            row("b", "relation", "single-target", "success"),
            {"id": "x", "type": "single-target", "outcome": "success"}]
    s = paired_summary(rows)
    assert s["groups"] == 2
    assert s["attribute"] == {"pairs": 2, "both_correct_rate": 50.0, "target_correct_rate": 100.0,
                              "twin_correct_rate": 50.0}
    assert s["relation"]["both_correct_rate"] == 50.0 and s["all_correct_rate"] == 0.0
    always_stop = [row("c", "target", "single-target", "success"), row("c", "attribute", "no-target", "false_stop")]
    assert paired_summary(always_stop)["attribute"]["both_correct_rate"] == 0.0


def test_the_oracle_answers_a_paired_group_correctly_and_rows_carry_the_pair(paired):
    from policies.registry import make_policy
    from sim_eval.closed_loop import LoopConfig, run_episode
    cfg = LoopConfig(camera_width=320, camera_height=180)
    rows = [run_episode(s, make_policy("oracle"), cfg) for s in paired[:3]]
    assert [r["pair"] for r in rows] == [{"id": "paired-000", "role": x} for x in ("target", "attribute", "relation")]
    assert summarize_episodes(rows)["paired"]["all_correct_rate"] == 100.0


def test_pair_role_is_checked():
    from envs.config import ConfigError, from_dict
    with pytest.raises(ConfigError, match="role"):
        from_dict(PairSpec, {"id": "p", "role": "sibling"})
