"""Hostile files fail fast (issue #18): alias bombs, deep nesting, huge
generate counts; YAML 1.2 numbers are numbers."""
import time

import pytest

from envs.config import ConfigError, from_dict
from envs.safeload import LimitError, safe_json, safe_yaml
from envs.scenario_file import load_scenario_file
from envs.spec import MAX_GENERATE_COUNT
from policies.controller import ControllerConfig
from sim_eval.cli import main


def alias_bomb() -> str:
    lines = ['a0: &a0 ["x", "x", "x", "x", "x", "x", "x", "x", "x"]']
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\nscenarios: *a9\n"


def test_alias_bomb_fails_fast_in_validate_and_run(tmp_path, capsys):
    f = tmp_path / "bomb.yaml"
    f.write_text(alias_bomb())
    t = time.perf_counter()
    assert main(["validate", str(f)]) == 2
    assert main(["run", "--suite", str(f), "--policy", "oracle", "--out", str(tmp_path / "r")]) == 2
    assert time.perf_counter() - t < 1.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("aliases are expanded" in e for e in err)


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_deep_nesting_in_a_scenario_file_is_one_line(tmp_path, capsys, suffix):
    f = tmp_path / f"deep{suffix}"
    f.write_text('{"scenarios": ' + "[" * 100_000 + "]" * 100_000 + "}")
    t = time.perf_counter()
    assert main(["validate", str(f)]) == 2
    assert time.perf_counter() - t < 1.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nested" in err[0] and "Traceback" not in err[0]


def test_deep_row_given_to_report_is_skipped_not_a_recursion_error(tmp_path):
    from sim_eval.report.runs import load_run
    (tmp_path / "results.jsonl").write_text("[" * 100_000 + "]" * 100_000 + "\n")
    run = load_run(tmp_path)
    assert run.rows == [] and "refused" in run.skipped[0]


def test_deep_json_and_yaml_raise_limit_errors():
    with pytest.raises(LimitError):
        safe_json("[" * 100 + "]" * 100)
    with pytest.raises(LimitError):
        safe_yaml("[" * 100 + "]" * 100)
    assert safe_json('{"a": [1, {"b": 2}]}') == {"a": [1, {"b": 2}]}


def test_yaml_1_2_numbers_are_numbers():
    assert safe_yaml("a: 1e308\nb: 3.5e1\nc: -2E-3\nd: '1e3'\ne: 1.5\n") == \
        {"a": 1e308, "b": 35.0, "c": -0.002, "d": "1e3", "e": 1.5}


def test_huge_generate_count_is_one_line_and_large_ones_expand_lazily(tmp_path):
    f = tmp_path / "g.yaml"
    f.write_text("generate: {family: curbside, count: 50000, seed: 1}\n")
    with pytest.raises(ConfigError, match=f"count: 50000 is out of range; allowed: 1 to {MAX_GENERATE_COUNT}"):
        load_scenario_file(f)
    f.write_text(f"generate: {{family: curbside, count: {MAX_GENERATE_COUNT}, seed: 1}}\n")
    from envs.scenario_file import load_episodes
    t = time.perf_counter()
    specs = load_episodes(f, 2)
    assert len(specs) == 2 and time.perf_counter() - t < 1.0
    assert [s.id for s in specs] == [s.id for s in load_episodes(f, 3)[:2]]   # the same first episodes


def test_absurd_numbers_in_configs_are_rejected_with_the_range():
    with pytest.raises(ConfigError, match="cruise_speed_mps: 1e\\+308 is out of range"):
        from_dict(ControllerConfig, {"cruise_speed_mps": 1e308})
    with pytest.raises(ConfigError, match="allowed: at most 40"):
        from_dict(ControllerConfig, {"cruise_speed_mps": 41.0})
