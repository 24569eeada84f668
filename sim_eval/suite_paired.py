"""The `paired` suite: paired counterfactual episodes (issue #23).

From each scene three episodes that share everything but the instruction (and
the targets it implies): the target episode; its no-target twin, whose
instruction changes one attribute of the described landmark (its colour, to
one no landmark of that kind has); and a twin with another relation to the
same landmark (envs.generate.paired_scene). Each carries `pair: {id, role}`;
the paired metrics (`sim_eval.metrics.paired`) count the groups a policy
answers all correctly.

`python -m sim_eval.suite_paired` (re)writes sim_eval/suites/paired.yaml.
"""
from __future__ import annotations

from envs.generate import paired_episodes
from envs.spec import ScenarioSpec
from sim_eval.suites import write_suites

NAME = "paired"
SCENES = 24
SUITE_SEED = 23


def build_paired(name: str = NAME, scenes: int = SCENES) -> list[ScenarioSpec]:
    """The paired suite: `scenes` scenes (curbside and parking 2:1), three episodes each."""
    if name != NAME:
        raise ValueError(f"unknown suite {name!r}; this builder makes {NAME!r}")
    return paired_episodes(NAME, scenes, SUITE_SEED)


if __name__ == "__main__":
    for p in write_suites([NAME], build=build_paired, module="sim_eval.suite_paired"):
        print(p)
