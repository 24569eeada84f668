from envs.config import from_dict
from envs.families import get_family
from envs.spec import ScenarioSpec


def scene_of(family="curbside", landmarks=(), targets=(), **extra):
    spec = from_dict(ScenarioSpec, {"id": "t", "family": family, "landmarks": list(landmarks),
                                    "targets": list(targets), "instruction": "Stop here.", **extra})
    return get_family(family).build_scene(spec)
