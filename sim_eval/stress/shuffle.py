"""The `shuffled_image` control in open loop: sample i gets the frame of
sample i - 1 (sample 0 that of sample 1; a run of one sample its own), the
same rule in-process and on the parallel backends."""
from __future__ import annotations

from typing import Callable, Iterable, Iterator

import numpy as np


def other_index(i: int, count: int) -> int:
    return i - 1 if i > 0 else (1 if count > 1 else 0)


def with_others(samples: Iterable, shuffled: bool) -> Iterator[tuple[object, Callable[[], np.ndarray] | None]]:
    """(sample, the other sample's frame as a callable, or None) in order;
    keeps one sample of look-behind (and one of look-ahead for the first)."""
    it = iter(samples)
    if not shuffled:
        for s in it:
            yield s, None
        return
    first = next(it, None)
    if first is None:
        return
    second = next(it, None)
    first_rgb = first.rgb.copy()
    yield first, (lambda: second.rgb) if second is not None else (lambda: first_rgb)
    prev_rgb = first_rgb
    for s in ([second] if second is not None else []):
        yield s, (lambda p=prev_rgb: p)
        prev_rgb = s.rgb.copy()
    for s in it:
        yield s, (lambda p=prev_rgb: p)
        prev_rgb = s.rgb.copy()


def other_ref(ref, count: int):
    """The sample reference of the other sample (parallel backends), or None if it cannot be named."""
    if ref[0] == "split":
        *head, i = ref
        return (*head, other_index(int(i), count))
    if ref[0] == "data":
        return (ref[0], ref[1], other_index(int(ref[2]), count))
    return None
