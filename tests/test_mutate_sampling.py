"""`make mutate`'s sampled kill ratio (scripts/mutate.py): the 95 % interval it prints."""

from __future__ import annotations

import math
from pathlib import Path
from types import ModuleType

import pytest
from tests.helpers.modules import load_file

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "mutate.py"


def _script() -> ModuleType:
    # scripts/ is no package: loaded by path, as `make mutate` runs it.
    return load_file(SCRIPT, "mutate_script")


def _score_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson interval by its definition, not its closed form: the proportions p whose
    normal test does not reject k of n, |k/n - p| <= z * sqrt(p (1 - p) / n), found by
    bisection on each side of k/n (the test's statistic is monotone there)."""
    phat = k / n

    def inside(p: float) -> bool:
        return abs(phat - p) <= z * math.sqrt(p * (1 - p) / n)

    def edge(a: float, b: float) -> float:
        # a inside, b outside (or the bound itself)
        if inside(b):
            return b
        for _ in range(200):
            m = (a + b) / 2
            a, b = (m, b) if inside(m) else (a, m)
        return a

    return edge(phat, 0.0), edge(phat, 1.0)


@pytest.mark.parametrize(("k", "n"), [(0, 1), (1, 1), (212, 250), (150, 150), (143, 150),
                                      (79, 79), (5, 6), (0, 40), (1, 2), (300, 317)])
def test_the_interval_is_the_score_tests_acceptance_region(k: int, n: int) -> None:
    lo, hi = _script().wilson(k, n)
    want_lo, want_hi = _score_interval(k, n)
    assert lo == pytest.approx(want_lo, abs=1e-9)
    assert hi == pytest.approx(want_hi, abs=1e-9)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_the_interval_of_an_empty_sample_is_everything() -> None:
    assert _script().wilson(0, 0) == (0.0, 1.0)


def test_a_sample_covers_its_true_ratio_about_95_times_in_100() -> None:
    # Simulated samples of 150 mutants from a package killing 90 % of them: the interval's
    # coverage, counted. Exactly: sum over k of Binomial(150, 0.9)(k) for the k whose
    # interval contains 0.9.
    wilson = _script().wilson
    n, p = 150, 0.9
    cover = sum(math.comb(n, k) * p**k * (1 - p) ** (n - k)
                for k in range(n + 1) if wilson(k, n)[0] <= p <= wilson(k, n)[1])
    assert 0.93 < cover < 0.97
