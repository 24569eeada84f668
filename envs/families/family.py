"""The `Family` record: everything the world, the harness and the Gymnasium
registration need to know about one scene family, defined once (each family
module ends with its `FAMILY`; `envs.families.FAMILIES` lists them)."""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from envs.scene import GroundPatch, PlacedLandmark, Scene
from envs.spec import LandmarkSpec, ScenarioSpec


@dataclass(frozen=True)
class Family:
    """One scene family. Every field is required, so a family registered
    without one of them fails where it is defined."""

    name: str                    # the `family:` of a scenario
    env_id: str                  # its Gymnasium id (envs.registration registers it)
    world: str                   # "module:Class" of its highway-env world, imported on first use
                                 # (highway-env is heavy; scenes and datasets never need it)
    has_bays: bool               # parking bays across the road: the controller plans bay entries only where True
    build_scene: Callable[[ScenarioSpec, str], Scene]               # a spec laid out and checked (LayoutError)
    place_landmark: Callable[[int, LandmarkSpec, str], PlacedLandmark]
    region_polygon: Callable[[PlacedLandmark, str, str], np.ndarray]  # (landmark, relation, path) -> region
    ground: Callable[[], list[GroundPatch]]                          # the static ground (cached by fast_scene)
    landmark_x: Callable[[LandmarkSpec], float]                      # where a landmark stands along the road

    def world_class(self) -> type:
        """The highway-env world class (imports its module)."""
        module, _, name = self.world.partition(":")
        return getattr(importlib.import_module(module), name)
