import numpy as np
import yaml

from envs.families import get_family
from envs.scenario_file import plain_scenario
from sim_eval import suites as SU
from sim_eval.run import load_episodes


def test_a_shipped_suite_is_what_its_builder_makes():
    shipped = yaml.safe_load((SU.SUITE_DIR / "smoke.yaml").read_text())["scenarios"]
    assert [plain_scenario(s) for s in SU.build_suite("smoke")] == shipped


def test_parking_reach_is_one_target_per_episode_in_the_lot_at_15_to_60_m():
    specs = load_episodes(SU.suite_path("parking-reach"))
    assert len(specs) == 100 and len({s.id for s in specs}) == 100
    assert all(s.family == "parking" and len(s.targets) == 1 for s in specs)
    scenes = [get_family("parking").build_scene(s) for s in specs]
    d = np.array([np.hypot(*(sc.regions[0].center - np.asarray(sc.ego_start[:2]))) for sc in scenes])
    assert d.min() >= 10.0 and d.max() <= 65.0 and (d > 45).sum() >= 15 and (d < 30).sum() >= 15
    # bays across the aisle and regions along it both occur
    depth = [np.ptp(sc.regions[0].polygon[:, 1]) for sc in scenes]
    assert sum(x > 4.2 for x in depth) >= 20 and sum(x < 4.2 for x in depth) >= 20
