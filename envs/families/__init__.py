"""Scene families: one module per family, each with `build_scene(spec, path)`
and `region_polygon(landmark, relation, path)`."""
from __future__ import annotations

from types import ModuleType

from envs.errors import InputError
from envs.families import curbside, parking

FAMILY_MODULES: dict[str, ModuleType] = {"curbside": curbside, "parking": parking}


def family_module(name: str) -> ModuleType:
    try:
        return FAMILY_MODULES[name]
    except KeyError:
        raise InputError(f"unknown family {name!r}; allowed: {', '.join(FAMILY_MODULES)}") from None
