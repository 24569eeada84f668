"""The family registry: every registered family goes through what a user and
the harness do with it (gym.make of its env id, Gymnasium's check_env, one
closed-loop episode, a small dataset export), so a family registered
incompletely fails here."""
import dataclasses
import json

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env
from highway_env.envs.common.abstract import AbstractEnv

from envs.config import ConfigError
from envs.families import FAMILIES, Family, get_family
from envs.registration import register_envs
from policies.registry import make_policy
from sim_eval.closed_loop import OUTCOMES, LoopConfig, run_episode
from sim_eval.dataset import export_dataset

SMALL = {"width": 320, "height": 180}
ENV_IDS = register_envs()


def check_registered(family: Family) -> None:
    """Every part of a family is there and fits the others."""
    assert FAMILIES.get(family.name) is family, f"{family.name!r} is not in FAMILIES under its name"
    for f in dataclasses.fields(Family):
        assert getattr(family, f.name) is not None, f"{family.name}: {f.name} is missing"
    for name in ("build_scene", "place_landmark", "region_polygon", "ground", "landmark_x"):
        assert callable(getattr(family, name)), f"{family.name}: {name} is not callable"
    assert isinstance(family.has_bays, bool)
    assert family.env_id in ENV_IDS and gym.spec(family.env_id).kwargs["family"] == family.name
    world = family.world_class()
    assert issubclass(world, AbstractEnv) and hasattr(world, "advance"), f"{family.world} is not a scene world"


def test_the_registry_lists_each_family_once_with_its_env_id():
    assert list(FAMILIES) == ["curbside", "parking"]
    assert ENV_IDS == [f.env_id for f in FAMILIES.values()] and len(set(ENV_IDS)) == len(ENV_IDS)
    for family in FAMILIES.values():
        check_registered(family)


@pytest.mark.parametrize("change", [{"world": "envs.highway:NoSuchWorld"}, {"env_id": "sim_eval/Unregistered-v0"},
                                    {"ground": None}, {"name": "roundabout"}])
def test_an_incomplete_family_fails_the_check(change):
    broken = dataclasses.replace(FAMILIES["curbside"], **change)
    with pytest.raises((AssertionError, AttributeError)):
        check_registered(broken)


def test_unknown_family_is_one_line_naming_the_allowed():
    with pytest.raises(ConfigError) as e:
        get_family("roundabout", "scenarios[2]")
    assert str(e.value) == "scenarios[2].family: 'roundabout' is not allowed; allowed: curbside, parking"


@pytest.mark.parametrize("name", list(FAMILIES))
def test_every_family_end_to_end(name, tmp_path):
    family = FAMILIES[name]
    check_registered(family)
    env = gym.make(family.env_id, camera=SMALL)
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=4)
    scenario = env.unwrapped.scenario
    assert scenario.family == name and len(scenario.targets) == 1 and obs["image"].shape == (180, 320, 3)
    assert info["scenario_id"] == scenario.id and "gt_mask" in info
    env.close()

    row = run_episode(scenario, make_policy("oracle"), LoopConfig())   # the env's small camera
    assert row["family"] == name and row["status"] == "ok" and row["outcome"] in OUTCOMES
    assert row["policy_calls"] > 0 and len(row["trajectory"]) == row["steps"]

    out = tmp_path / "export"
    export_dataset(out, "val", n=2, resolution="320x180", family_mix={name: 1.0})
    images = json.loads((out / "annotations.json").read_text())["images"]
    assert len(images) == 2 and {im["family"] for im in images} == {name}
