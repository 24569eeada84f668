import math

import pytest

from sim_eval.metrics.intervals import (Z95, bootstrap_mean, bootstrap_paired_difference, fmt_ci, mcnemar_exact,
                                        wilson, wilson_pct)


def _wilson_other_form(k, n, z=Z95):
    """(2k + z^2 -+ z sqrt(z^2 + 4k(n-k)/n)) / (2(n + z^2)): the same interval written another way."""
    root = z * math.sqrt(z * z + 4.0 * k * (n - k) / n)
    return (2 * k + z * z - root) / (2 * (n + z * z)), (2 * k + z * z + root) / (2 * (n + z * z))


@pytest.mark.parametrize("k,n,lo,hi", [
    (0, 10, 0.0, 0.2775),      # published: 0/10 -> [0, 27.75%]
    (5, 10, 0.2366, 0.7634),   # 5/10 -> [23.66%, 76.34%]
    (10, 10, 0.7225, 1.0),
    (81, 100, 0.7222, 0.8749),
])
def test_wilson_known_values(k, n, lo, hi):
    got = wilson(k, n)
    assert got[0] == pytest.approx(lo, abs=1e-4) and got[1] == pytest.approx(hi, abs=1e-4)
    other = _wilson_other_form(k, n)
    assert got[0] == pytest.approx(max(0.0, other[0]), abs=1e-12)
    assert got[1] == pytest.approx(min(1.0, other[1]), abs=1e-12)


def test_wilson_edges_and_percent():
    assert wilson(0, 0) is None and wilson_pct(0, 0) is None
    assert wilson_pct(5, 10) == [23.66, 76.34]
    with pytest.raises(ValueError):
        wilson(11, 10)


def test_bootstrap_is_seeded_and_brackets_the_mean():
    xs = [0.0, 1.0, 2.0, 3.0, 10.0, 4.0, 5.0, 1.5]
    a, b = bootstrap_mean(xs), bootstrap_mean(xs)
    assert a == b and a[0] < sum(xs) / len(xs) < a[1]
    assert bootstrap_mean([]) is None and bootstrap_mean([2.0, 2.0]) == [2.0, 2.0]
    assert bootstrap_mean(xs, seed=1) != a


def test_paired_difference_of_identical_runs_is_zero():
    assert bootstrap_paired_difference([1, 0, 1], [1, 0, 1]) == [0.0, 0.0]
    lo, hi = bootstrap_paired_difference([0] * 20, [1] * 10 + [0] * 10)
    assert 0.2 <= lo < 0.5 < hi <= 0.75


def test_mcnemar_exact_known_values():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(0, 5) == pytest.approx(2 / 32)          # 0.0625
    assert mcnemar_exact(1, 9) == pytest.approx(2 * 11 / 1024)   # 0.02148
    assert mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(9, 1) == mcnemar_exact(1, 9)


def test_fmt_ci():
    assert fmt_ci(78.6, [70.1, 85.2]) == "78.6 [70.1, 85.2]"
    assert fmt_ci(None, None) == "-" and fmt_ci(50.0, None) == "50.0"
