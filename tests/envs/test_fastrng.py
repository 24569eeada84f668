import math

import numpy as np
import pytest

from envs import fastrng
from envs.scene import oriented_rect


@pytest.mark.parametrize("seed", range(5))
def test_weighted_index_and_uniform_consume_the_stream_like_numpy(seed):
    w = np.array([0.30, 0.10, 0.08, 0.06, 0.22, 0.12, 0.12])
    cum = fastrng.cdf(w)
    a, b = np.random.default_rng(seed), np.random.default_rng(seed)
    for _ in range(500):
        assert fastrng.weighted_index(b, w, cum) == int(a.choice(len(w), p=w / w.sum()))
        assert fastrng.uniform(b, -14.0, 14.0) == a.uniform(-14.0, 14.0)
        assert b.integers(5) == a.integers(5)        # still in lock step


def test_weighted_index_follows_the_weights():
    rng = np.random.default_rng(0)
    counts = np.bincount([fastrng.weighted_index(rng, [1, 0, 3]) for _ in range(4000)], minlength=3)
    assert counts[1] == 0 and 0.7 < counts[2] / 4000 < 0.8


@pytest.mark.parametrize("seed", range(3))
def test_weighted_key_and_pick_draw_like_numpy(seed):
    """One double per weighted key and one integer per pick, like numpy's choice and integers."""
    table = {"a": 0.5, "b": 0.0, "c": 1.5}
    items = ("x", "y", "z", "w")
    a, b = np.random.default_rng(seed), np.random.default_rng(seed)
    for _ in range(300):
        p = np.array(list(table.values()))
        assert fastrng.weighted_key(b, table) == list(table)[int(a.choice(3, p=p / p.sum()))]
        assert fastrng.pick(b, items) == items[int(a.integers(len(items)))]
    assert "b" not in {fastrng.weighted_key(b, table) for _ in range(500)}


def test_oriented_rect_corners():
    r = oriented_rect(1.0, 2.0, math.pi / 2, 4.0, 2.0)
    np.testing.assert_allclose(r, [[2, 0], [2, 4], [0, 4], [0, 0]], atol=1e-12)
