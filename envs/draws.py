"""Draws of a suite: a suite is a plan (envs.generate.PLANS) and a seed; a
draw is one deterministic set of its episodes. Draw 0 (the dev draw) is what
the shipped suite files hold; any other draw gives fresh episodes of the same
plan, and episode ids carry their draw (`core-007` in draw 0, `core-d7-007`
in draw 7) so ids are unique across draws."""
from __future__ import annotations

import re

import numpy as np

from envs.generate import Accept, PlannedEpisode, draw_planned
from envs.spec import ScenarioSpec

DEV_DRAW = 0
_DRAW_ID = re.compile(r"-d(\d+)-\d{3}(?:-|$)")


def draw_episode_id(name: str, draw: int, i: int) -> str:
    """`core-007` in the dev draw, `core-d101-007` in draw 101: unique across draws."""
    return f"{name}-{i:03d}" if draw == DEV_DRAW else f"{name}-d{draw}-{i:03d}"


def draw_of(episode_id: str) -> int:
    """The draw an episode id comes from (`core-d7-003` -> 7; ids without one: the dev draw)."""
    m = _DRAW_ID.search(str(episode_id))
    return int(m.group(1)) if m else DEV_DRAW


def draw_suite(name: str, plan: tuple[PlannedEpisode, ...], seed: int, draw: int = DEV_DRAW,
               limit: int | None = None, accept: Accept | None = None) -> list[ScenarioSpec]:
    """Draw `draw` of the suite `name` (its `plan`, its `seed`): episode i is
    drawn from its own generator, so the first `limit` episodes are the same
    as the first `limit` of all; target episodes must pass `accept` if given."""
    if isinstance(draw, bool) or not isinstance(draw, int) or draw < 0:
        raise ValueError(f"draw {draw!r}: must be a non-negative integer")
    out = []
    for i, item in enumerate(plan[:limit]):
        rng = np.random.default_rng([seed, i] if draw == DEV_DRAW else [seed, i, draw])
        out.append(draw_planned(item, i, rng, draw_episode_id(name, draw, i), int(draw * 10_000 + seed * 1000 + i),
                                accept))
    return out
