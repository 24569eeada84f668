"""95% intervals for the figures in summaries: Wilson score intervals for
proportions, a seeded percentile bootstrap for means, and exact McNemar
p-values for paired comparisons. Pure functions; rates in percent."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

Z95 = 1.959963984540054      # the standard normal 97.5% quantile
BOOT = 2000                  # bootstrap resamples
SEED = 20                    # fixed: the same rows give the same interval


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """Wilson score interval of k successes in n trials, as fractions (None for n == 0)."""
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"wilson: k={k} outside 0..n={n}")
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    if k == 0:
        lo = 0.0
    if k == n:
        hi = 1.0
    return lo, hi


def wilson_pct(k: int, n: int) -> list[float] | None:
    """Wilson interval in percent, rounded to 0.01, as a JSON-able [lo, hi]."""
    ci = wilson(k, n)
    return None if ci is None else [round(100.0 * ci[0], 2), round(100.0 * ci[1], 2)]


def resample_chunks(rng: np.random.Generator, n: int, n_boot: int, max_cells: int = 2_000_000):
    """Bootstrap index arrays (rows of n indices), n_boot rows in all, in chunks of at most ~max_cells."""
    rows = max(1, min(n_boot, max_cells // max(n, 1)))
    done = 0
    while done < n_boot:
        k = min(rows, n_boot - done)
        yield rng.integers(0, n, size=(k, n))
        done += k


def bootstrap_mean(values: Sequence[float], n_boot: int = BOOT, seed: int = SEED,
                   level: float = 0.95) -> list[float] | None:
    """Percentile bootstrap interval of the mean of `values` (None if empty); deterministic in `seed`."""
    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if x.size == 0:
        return None
    if x.size == 1 or np.all(x == x[0]):
        return [round(float(x[0]), 4), round(float(x[0]), 4)]
    rng = np.random.default_rng(seed)
    means = np.concatenate([x[idx].mean(axis=1) for idx in resample_chunks(rng, x.size, n_boot)])
    a = (1.0 - level) / 2
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return [round(float(lo), 4), round(float(hi), 4)]


def bootstrap_paired_difference(a: Sequence[float], b: Sequence[float], n_boot: int = BOOT, seed: int = SEED,
                                level: float = 0.95) -> list[float] | None:
    """Bootstrap interval of mean(b) - mean(a) over paired items (resampling the pairs)."""
    if len(a) != len(b):
        raise ValueError("paired samples must have the same length")
    return bootstrap_mean([float(y) - float(x) for x, y in zip(a, b)], n_boot, seed, level)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value: a binomial(b + c, 1/2) test on the discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def fmt_ci(value: float | None, ci: Sequence[float] | None, digits: int = 1) -> str:
    """`78.6 [70.1, 85.2]`, or `-` when there is no value."""
    if value is None:
        return "-"
    if not ci:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
