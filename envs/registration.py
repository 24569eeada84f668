"""Gymnasium registration of sim-eval's environments (lazy entry points)."""
from __future__ import annotations

import gymnasium as gym

ENV_IDS = {"sim_eval/Curbside-v0": "curbside", "sim_eval/Parking-v0": "parking"}


def register_envs() -> list[str]:
    """Register every sim-eval env id with Gymnasium (idempotent)."""
    for env_id, family in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="envs.gym_env:GroundingDriveEnv",
                         kwargs={"family": family}, max_episode_steps=None)
    return list(ENV_IDS)
