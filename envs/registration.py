"""Gymnasium registration of sim-eval's environments: one id per registered
family (`Family.env_id`), with lazy entry points."""
from __future__ import annotations

import gymnasium as gym

from envs.families import FAMILIES


def register_envs() -> list[str]:
    """Register every family's env id with Gymnasium (idempotent); the ids."""
    for family in FAMILIES.values():
        if family.env_id not in gym.registry:
            gym.register(family.env_id, entry_point="envs.gym_env:GroundingDriveEnv",
                         kwargs={"family": family.name}, max_episode_steps=None)
    return [f.env_id for f in FAMILIES.values()]
