"""Scalar random draws that consume a numpy Generator exactly like numpy's own
calls, without their per-call overhead (the sample generator makes tens of
thousands of them per second).

`weighted_index(rng, p)` equals `rng.choice(len(p), p=p / p.sum())` and
`uniform(rng, lo, hi)` equals `rng.uniform(lo, hi)`, draw for draw: numpy
draws one double per call in both cases (tests check the identity), so
switching between them never changes a generated dataset.
"""
from __future__ import annotations

import numpy as np


def cdf(weights) -> np.ndarray:
    """Normalised cumulative weights, as numpy's `choice` builds them."""
    p = np.asarray(weights, dtype=np.float64)
    p = p / p.sum()
    c = np.cumsum(p)
    c /= c[-1]
    return c


def weighted_index(rng: np.random.Generator, weights, cum: np.ndarray | None = None) -> int:
    """Index drawn with probabilities proportional to `weights` (pass `cum`
    from `cdf(weights)` to skip rebuilding it)."""
    c = cdf(weights) if cum is None else cum
    return int(np.searchsorted(c, rng.random(), side="right"))


def uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return lo + (hi - lo) * rng.random()


def weighted_key(rng: np.random.Generator, table: dict):
    """A key of `table` drawn with probabilities proportional to its values."""
    keys = list(table)
    return keys[weighted_index(rng, [table[k] for k in keys])]


def pick(rng: np.random.Generator, items):
    """One of `items`, uniformly (one `rng.integers` draw)."""
    items = list(items)
    return items[int(rng.integers(len(items)))]
