import json

import pytest

from policies.registry import make_policy
from sim_eval import suites as SU
from sim_eval.cli import main
from sim_eval.closed_loop import LoopConfig
from sim_eval.draws import SuiteRef, draw_of, load_suite, parse_draws, parse_suite
from sim_eval.errors import UserError
from sim_eval.run import load_episodes, run_suite, summarize_episodes
from sim_eval.runid import RunError
from sim_eval.solvability import check_spec

CFG = LoopConfig(camera_width=320, camera_height=180, policy_timeout_s=5.0)
WALL = ("episodes_per_min", "time_split", "policy_ms_per_frame", "io_ms")


@pytest.mark.parametrize("names", [("smoke", "no-target-stress"),
                                   pytest.param(SU.SUITES, marks=pytest.mark.expensive)])
def test_draw_0_is_the_shipped_files_exactly(tmp_path, names):
    written = SU.write_suites(names, tmp_path)
    for p in written:
        assert p.read_text() == (SU.SUITE_DIR / p.name).read_text(), p.name
    assert parse_suite("smoke@0") == parse_suite("smoke") == SuiteRef("smoke", (0,))
    assert parse_suite("smoke@0").label == "smoke"
    assert load_suite(parse_suite("smoke@0")) == load_episodes(SU.suite_path("smoke"))
    assert SU.build_suite("smoke", 0) == load_episodes(SU.suite_path("smoke"))


def test_a_draw_is_deterministic_differs_from_draw_0_and_has_no_unsolvable_episode():
    a, b, zero = SU.build_suite("smoke", 7, limit=6), SU.build_suite("smoke", 7, limit=6), SU.build_suite("smoke", 0)
    assert a == b and len(a) == 6
    assert [s.type for s in a] == [s.type for s in zero[:6]]    # the same plan
    assert all(x.landmarks != y.landmarks for x, y in zip(a, zero))
    other = SU.build_suite("smoke", 8, limit=6)
    ids = [s.id for s in a + zero + other]
    assert len(set(ids)) == len(ids) and len({s.seed for s in a + zero + other}) == len(ids)
    assert [draw_of(s.id) for s in a] == [7] * len(a) and draw_of(zero[0].id) == 0
    assert all(check_spec(s).solvable is not False for s in a)
    assert SU.build_suite("smoke", 7, limit=3) == a[:3]


def test_draw_arguments():
    assert parse_draws("1-3,7") == (1, 2, 3, 7) and parse_draws("test") == SU.TEST_DRAWS
    assert parse_suite("core@test") == SuiteRef("core", SU.TEST_DRAWS)
    assert parse_suite("core", "2,1").label == "core@1,2"
    for bad in [("core@x", None), ("core@3", "4"), ("envs/scenarios/examples.yaml", "1"), ("core@5-2", None)]:
        with pytest.raises(UserError):
            parse_suite(*bad)


def test_cli_draw_errors_are_one_line_exit_2(tmp_path, capsys):
    assert main(["run", "--suite", "smoke@x", "--policy", "oracle", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "smoke@" in err[0]


def test_resume_refuses_another_draw(tmp_path):
    run_suite(SU.build_suite("smoke", 7, limit=1), make_policy("oracle"), tmp_path, cfg=CFG, quiet=True,
              suite="smoke@7")
    with pytest.raises(RunError, match="suite differs"):
        run_suite(SU.build_suite("smoke", 8, limit=1), make_policy("oracle"), tmp_path, resume=True, cfg=CFG,
                  quiet=True, suite="smoke@8")


def _drop_wall(s):
    return {k: v for k, v in s.items() if k not in WALL}


def test_draws_aggregate_equals_pooling_the_single_draw_runs(tmp_path):
    oracle = make_policy("oracle")
    ref = parse_suite("smoke", "7,8")
    multi = run_suite(load_suite(ref, 2), oracle, tmp_path / "multi", cfg=CFG, quiet=True, suite=ref.label)
    singles, rows = [], []
    for d in (7, 8):
        r = parse_suite(f"smoke@{d}")
        singles.append(run_suite(load_suite(r, 2), oracle, tmp_path / str(d), cfg=CFG, quiet=True, suite=r.label))
        rows += [json.loads(line) for line in (tmp_path / str(d) / "results.jsonl").read_text().splitlines()]
    assert multi["n"] == 4 and "by_draw" not in singles[0]
    assert _drop_wall(summarize_episodes(rows)) == _drop_wall(multi)
    for d, single in zip(("7", "8"), singles):
        assert multi["by_draw"][d]["goal_reach_rate"] == single["goal_reach_rate"]
        assert multi["by_draw"][d]["n"] == single["n"] == 2
    mean = multi["mean_over_draws"]
    assert mean["collision_rate"] == sum(s["collision_rate"] for s in singles) / 2
