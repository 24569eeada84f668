"""Scenario files (docs/scenarios.md): good files load, every class of bad file
is rejected with one line naming the file, the field path, the bad value and
what is allowed."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import yaml

from envs.config import ConfigError
from envs.scenario_file import (ScenarioFile, load_scenario_file, load_scenario_files,
                                parse_scenario_dict, validate_files)
from envs.spec import GenerateSpec, ScenarioSpec

EXAMPLES = Path(__file__).resolve().parents[2] / "envs" / "scenarios" / "examples.yaml"

CURB = {
    "id": "curb-behind-red-car",
    "family": "curbside",
    "seed": 3,
    "camera": {"width": 1600, "height": 900},
    "ego": {"speed_mps": 8.0},
    "traffic": {"count": 2, "speed_mps": 9.0},
    "landmarks": [
        {"id": "a", "category": "car", "color": "red", "side": "right", "s_m": 35},
        {"id": "b", "category": "pedestrian", "side": "left", "s_m": 28},
        {"id": "c", "category": "truck", "color": "white", "side": "right", "s_m": 60},
    ],
    "instruction": "Park behind the red car on the right.",
    "targets": [{"relation": "behind", "landmark": "a"}],
    "max_steps": 150,
}
PARK = {
    "id": "park-left-of-white-car",
    "family": "parking",
    "landmarks": [
        {"id": "a", "category": "car", "color": "white", "spot": [1, 4]},
        {"id": "b", "category": "car", "color": "black", "spot": [1, 6]},
    ],
    "instruction": "Park in the spot to the left of the white car.",
    "targets": [{"relation": "left_of", "landmark": "a"}],
}
GENERATE = {"family": "curbside", "count": 100, "seed": 0,
            "mix": {"no-target": 0.3, "single-target": 0.5, "multi-target": 0.2}}


def good_doc() -> dict:
    return {"scenarios": [copy.deepcopy(CURB), copy.deepcopy(PARK)], "generate": copy.deepcopy(GENERATE)}


def write(tmp_path: Path, doc, name: str = "suite.yaml") -> Path:
    path = tmp_path / name
    if isinstance(doc, str):
        path.write_text(doc)
    elif name.endswith(".json"):
        path.write_text(json.dumps(doc, indent=2))
    else:
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def error_of(tmp_path: Path, doc, name: str = "suite.yaml") -> str:
    path = write(tmp_path, doc, name)
    with pytest.raises(ConfigError) as info:
        load_scenario_file(path)
    text = str(info.value)
    assert "\n" not in text and "\r" not in text, text
    assert text.startswith(f"{path}: "), text
    assert info.value.source == str(path)
    assert validate_files([path]) == [text]
    return text


def bad(tmp_path: Path, mutate, name: str = "suite.yaml") -> str:
    doc = good_doc()
    mutate(doc)
    return error_of(tmp_path, doc, name)


def contains(text: str, *parts: str) -> None:
    for part in parts:
        assert part in text, f"{part!r} not in {text!r}"


# ----------------------------------------------------------------- good files

def test_yaml_and_json_load_to_equal_specs(tmp_path):
    from_yaml = load_scenario_file(write(tmp_path, good_doc(), "suite.yaml"))
    from_json = load_scenario_file(write(tmp_path, good_doc(), "suite.json"))
    assert isinstance(from_yaml, ScenarioFile)
    assert from_yaml.scenarios == from_json.scenarios
    assert from_yaml.generate == from_json.generate
    assert from_yaml.path == str(tmp_path / "suite.yaml")
    spec = from_yaml.scenarios[0]
    assert isinstance(spec, ScenarioSpec) and spec.id == "curb-behind-red-car"
    assert spec.landmarks[0].s_m == 35.0 and spec.landmarks[0].color == "red"
    assert spec.targets[0].relation == "behind" and spec.targets[0].landmark == "a"
    assert spec.traffic.count == 2 and spec.max_steps == 150
    assert from_yaml.scenarios[1].landmarks[0].spot == (1, 4)
    assert from_yaml.generate == (GenerateSpec("curbside", 100, 0, GENERATE["mix"]),)
    # an unknown suffix is read as YAML; the in-memory form gives the same specs
    assert load_scenario_file(write(tmp_path, good_doc(), "suite.txt")).scenarios == from_yaml.scenarios
    assert parse_scenario_dict(good_doc()).scenarios == from_yaml.scenarios
    assert validate_files([tmp_path / "suite.yaml", tmp_path / "suite.json"]) == []
    assert [f.path for f in load_scenario_files([tmp_path / "suite.yaml", tmp_path / "suite.json"])] == [
        str(tmp_path / "suite.yaml"), str(tmp_path / "suite.json")]


def test_no_target_scenario_and_generate_forms_are_allowed(tmp_path):
    no_target = dict(copy.deepcopy(CURB), id="none", targets=[], instruction="Stop behind the yellow bus.")
    loaded = load_scenario_file(write(tmp_path, {"scenarios": [no_target]}))
    assert loaded.scenarios[0].targets == () and loaded.generate == ()
    only_gen = load_scenario_file(write(tmp_path, {"generate": [GENERATE, dict(GENERATE, family="parking")]}))
    assert only_gen.scenarios == () and [g.family for g in only_gen.generate] == ["curbside", "parking"]


def test_shipped_examples_load():
    loaded = load_scenario_file(EXAMPLES)
    assert len(loaded.scenarios) >= 4 and len(loaded.generate) >= 1
    first = loaded.scenarios[0]
    assert first.instruction == "Park behind the red car on the right."
    assert [lm.id for lm in first.landmarks] == ["a", "b", "c"]
    counts = {len(s.targets) for s in loaded.scenarios if s.family == "curbside"}
    assert {0, 1} <= counts and max(counts) >= 2
    assert any(s.family == "parking" and len(s.targets) == 1 and s.landmarks[0].spot for s in loaded.scenarios)
    assert validate_files([EXAMPLES]) == []


# ------------------------------------------------------------------ bad files

def test_unknown_field_top_level(tmp_path):
    text = bad(tmp_path, lambda d: d.update(scenarioz=[]))
    contains(text, ": scenarioz: unknown field", "allowed: scenarios, generate")


def test_unknown_field_in_scenario(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][1].update(weather="rain"))
    contains(text, "scenarios[1].weather: unknown field", "allowed: id, family, seed")


def test_unknown_field_in_landmark(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][1].update(colour="red"))
    contains(text, "scenarios[0].landmarks[1].colour: unknown field", "allowed: id, category, color")


def test_unknown_category(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][2].update(category="tractor"))
    contains(text, "scenarios[0].landmarks[2].category", "'tractor'", "allowed: car, truck, bus, van")


def test_unknown_colour(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][0].update(color="purple"))
    contains(text, "scenarios[0].landmarks[0].color", "'purple'", "allowed: red, blue, white")


def test_unknown_relation(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["targets"][0].update(relation="under"))
    contains(text, "scenarios[0].targets[0].relation", "'under'",
             "allowed: behind, in_front_of, left_of, right_of, next_to")


def test_unknown_family(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][1].update(family="roundabout"))
    contains(text, "scenarios[1].family", "'roundabout'", "allowed: curbside, parking")


def test_duplicate_scenario_ids(tmp_path):
    def mutate(d):
        d["scenarios"].append(dict(copy.deepcopy(PARK), id="x"))
        d["scenarios"].append(dict(copy.deepcopy(CURB), id="y"))
        d["scenarios"].append(dict(copy.deepcopy(CURB), id="x"))
    text = bad(tmp_path, mutate)
    contains(text, "scenarios[4].id: duplicate id 'x' (also scenarios[2])")


def test_duplicate_landmark_ids(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][2].update(id="a"))
    contains(text, "scenarios[0].landmarks[2].id", "duplicate landmark id 'a'", "landmarks[0]")


def test_target_naming_a_missing_landmark(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["targets"][0].update(landmark="z"))
    contains(text, "scenarios[0].targets[0].landmark", "'z'", "known: a, b, c")


def test_overlapping_landmarks(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][2].update(s_m=37))
    contains(text, "scenarios[0].landmarks[2]", "'c' overlaps landmark 'a'")


def test_landmark_off_the_road_curbside(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][0].update(s_m=1000))
    contains(text, "scenarios[0].landmarks[0].s_m", "1000", "allowed: -20")
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][0].update(s_m=400))
    contains(text, "scenarios[0].landmarks[0].s_m", "400", "off the road", "allowed: -20 to 300")


def test_landmark_off_the_lot_parking(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][1]["landmarks"][0].update(spot=[1, 99]))
    contains(text, "scenarios[1].landmarks[0].spot[1]", "99", "allowed: 0 to 23")
    text = bad(tmp_path, lambda d: d["scenarios"][1]["landmarks"][0].update(spot=[5, 3]))
    contains(text, "scenarios[1].landmarks[0].spot[0]", "5", "allowed: 0 (left), 1 (right)")


def test_relation_region_off_the_road(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["targets"][0].update(relation="right_of"))
    contains(text, "scenarios[0].targets[0]", "right_of the car on the right would be off the road",
             "allowed for it: behind, in_front_of, next_to, left_of")


def test_region_occupied_by_another_landmark(tmp_path):
    # the cone stands in the parking lane just behind the red car
    cone = {"id": "k", "category": "cone", "side": "right", "s_m": 28}
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"].append(cone))
    contains(text, "scenarios[0].targets[0]", "region behind 'a' is occupied by landmark 'k'")


@pytest.mark.parametrize("where, field, value, expect", [
    ("camera", "width", -5, "scenarios[0].camera.width: -5 is out of range; allowed: 32 to 4096"),
    ("camera", "fov_deg", 500, "scenarios[0].camera.fov_deg: 500.0 is out of range; allowed: 10.0 to 150.0"),
    (None, "max_steps", 0, "scenarios[0].max_steps: 0 is out of range; allowed: 1 to 10000"),
    ("traffic", "count", 1000, "scenarios[0].traffic.count: 1000 is out of range; allowed: 0 to 20"),
])
def test_negative_or_absurd_numbers(tmp_path, where, field, value, expect):
    def mutate(d):
        target = d["scenarios"][0] if where is None else d["scenarios"][0].setdefault(where, {})
        target[field] = value
    contains(bad(tmp_path, mutate), expect)


def test_wrong_types(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0]["landmarks"][0].update(s_m="far"))
    contains(text, "scenarios[0].landmarks[0].s_m", "expected a number", "'far'")
    text = bad(tmp_path, lambda d: d["scenarios"][0].update(landmarks={"a": 1}))
    contains(text, "scenarios[0].landmarks", "expected a list")
    text = error_of(tmp_path, {"scenarios": {"id": "x"}})
    contains(text, ": scenarios: expected a list of scenarios")
    text = error_of(tmp_path, "- just\n- a list\n")
    contains(text, "<root>: expected a mapping", "allowed: scenarios, generate")


def test_mix_not_summing_to_one(tmp_path):
    text = bad(tmp_path, lambda d: d["generate"]["mix"].update({"no-target": 0.5}))
    contains(text, ": generate.mix: shares sum to 1.2", "must sum to 1")
    text = bad(tmp_path, lambda d: d.update(generate=[GENERATE, dict(GENERATE, mix={"single-target": 0.9})]))
    contains(text, ": generate[1].mix: shares sum to 0.9")


def test_generate_with_unknown_family(tmp_path):
    text = bad(tmp_path, lambda d: d["generate"].update(family="highway"))
    contains(text, ": generate.family", "'highway'", "allowed: curbside, parking")


def test_yaml_syntax_error_names_the_line(tmp_path):
    text = error_of(tmp_path, "scenarios:\n  - id: x\n    family: curbside\n   bad: [1, 2\n")
    contains(text, ": line 4: YAML syntax error")
    text = error_of(tmp_path, '{"scenarios": [}', "suite.json")
    contains(text, ": line 1: JSON syntax error", "column 16")


def test_duplicate_keys_are_errors(tmp_path):
    text = error_of(tmp_path, "scenarios:\n  - id: x\n    id: y\n")
    contains(text, ": scenarios[0].id: duplicate key 'id' (lines 2 and 3)")
    text = error_of(tmp_path, '{"generate": {"family": "curbside", "family": "parking", "count": 1}}', "s.json")
    contains(text, ": generate.family: duplicate key")


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError) as info:
        load_scenario_file(path)
    contains(str(info.value), f"{path}: ", "cannot read the file: no such file")
    assert validate_files([EXAMPLES, path]) == [str(info.value)]


def test_empty_instruction(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][1].update(instruction="  "))
    contains(text, "scenarios[1].instruction: '  ' is empty", "1 to 500 characters")
    text = bad(tmp_path, lambda d: d["scenarios"][1].pop("instruction"))
    contains(text, "scenarios[1].instruction: '' is empty")
    text = bad(tmp_path, lambda d: d["scenarios"][1].update(instruction="Park. " * 100))
    contains(text, "scenarios[1].instruction: is 600 characters long; allowed: 1 to 500")


def test_empty_or_contentless_file(tmp_path):
    contains(error_of(tmp_path, ""), "<root>: expected a mapping", "got an empty file")
    contains(error_of(tmp_path, "scenarios: []\n"), ": scenarios: is empty and there is no generate block")


def test_type_label_must_match_targets(tmp_path):
    text = bad(tmp_path, lambda d: d["scenarios"][0].update(type="no-target"))
    contains(text, "scenarios[0].type: 'no-target' does not match 1 target; allowed: single-target")


def test_in_memory_dict_errors_name_the_source():
    doc = good_doc()
    doc["scenarios"][0]["landmarks"][1]["color"] = "pink"
    with pytest.raises(ConfigError) as info:
        parse_scenario_dict(doc, source="api")
    assert str(info.value).startswith("api: scenarios[0].landmarks[1].color: 'pink' is not allowed")
    with pytest.raises(ConfigError, match=r"^<dict>: "):
        parse_scenario_dict([])
