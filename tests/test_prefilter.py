"""``core.prefilter`` against a beam-by-beam reference written out here (issue 18).

Written against the mutants ``make mutate`` left in ``core/prefilter`` (docs/testing.md): the
filter was tested only through the localizer's accuracy, which a few beams more or less do not
move. The reference below walks the beams one at a time with the rules of the module docstring;
the vectorised filter must return exactly its points, ranges, times, indices and count.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core.prefilter import BeamTable, FilterOptions, prefilter
from roompose.core.types import Scan


def _reference(scan: Scan, opt: FilterOptions) -> tuple[list[int], int]:
    """Kept beam indices and the number of valid returns, one beam at a time."""
    valid = [i for i, r in enumerate(scan.ranges.tolist())
             if math.isfinite(r) and scan.range_min <= r <= scan.range_max]
    n = len(valid)
    if n < 3:
        return valid, n
    r = [float(scan.ranges[i]) for i in valid]
    k = max(opt.jump_rel, opt.oblique * abs(scan.angle_step))

    def jump(a: float, b: float) -> bool:
        return abs(a - b) > max(opt.jump_abs, k * min(a, b))

    # disc[j]: a discontinuity between valid point j-1 and j (disc[0], disc[n]: the ends).
    disc = [False] * (n + 1)
    for j in range(1, n):
        disc[j] = jump(r[j - 1], r[j]) or valid[j] - valid[j - 1] > 1
    if scan.angle_step * scan.n >= 2 * math.pi - 1e-6:
        wrap = jump(r[-1], r[0]) or valid[0] != 0 or valid[-1] != scan.n - 1
    else:
        wrap = True
    disc[0] = disc[n] = wrap
    keep = []
    for j in range(n):
        left, right = disc[j], disc[j + 1]
        if not ((left or right) if opt.drop_edges else (left and right)):
            keep.append(valid[j])
    return keep, n


def _check(scan: Scan, opt: FilterOptions, table: BeamTable | None = None) -> None:
    got = prefilter(scan, opt, table)
    keep, n_valid = _reference(scan, opt)
    assert got.index.tolist() == keep
    assert got.n_valid == n_valid
    rk = scan.ranges[keep].astype(np.float64)
    np.testing.assert_array_equal(got.ranges, rk)
    a = scan.angle_start + scan.angle_step * np.array(keep, dtype=np.float64)
    np.testing.assert_allclose(got.xy, np.column_stack([rk * np.cos(a), rk * np.sin(a)]).reshape(-1, 2),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.times, np.array(keep, dtype=np.float64) * scan.time_increment,
                               rtol=0, atol=1e-15)


def _room_ranges(rng: np.random.Generator, n: int) -> np.ndarray:
    """Piecewise-smooth ranges with jumps, glints and dropouts."""
    r = 4.0 + np.cumsum(rng.normal(0.0, 0.01, n))
    for _ in range(6):
        a = int(rng.integers(0, n - 5))
        r[a : a + int(rng.integers(2, 30))] -= rng.uniform(0.3, 2.0)  # a step to a nearer object
    glints = rng.integers(0, n, 8)
    r[glints] += rng.uniform(0.5, 3.0, 8)
    return r


@pytest.mark.parametrize("drop_edges", [True, False])
@pytest.mark.parametrize("fov", ["full", "partial", "300deg", "330deg"])
@pytest.mark.parametrize("holes", [False, True])
def test_prefilter_matches_the_beam_by_beam_reference(drop_edges: bool, fov: str, holes: bool) -> None:
    """Bugs caught: validity at the range limits (``>``/``<`` for ``>=``/``<=``, ``=`` for
    ``&=``), a missing beam not counted as a gap (or only two), the full-revolution test (its
    2π, its tolerance), the wrap-around comparison (other beams than the first and last, ``k /``,
    ``>=``), the ends of a partial scan not treated as edges, ``drop_edges`` ignored or
    ``&`` for ``|``, the dense shortcut taken with holes, the times or ranges not those of the
    kept beams, the valid count."""
    rng = np.random.default_rng({"full": 1, "partial": 2, "300deg": 3, "330deg": 4}[fov] + 10 * holes + 100 * drop_edges)
    n = {"full": 720, "partial": 361, "300deg": 600, "330deg": 660}[fov]
    span = {"full": 2 * math.pi, "partial": math.pi, "300deg": math.radians(300),
            "330deg": math.radians(330)}[fov]
    step = span / n
    opt = FilterOptions(drop_edges=drop_edges)
    for trial in range(6):
        r = _room_ranges(rng, n)
        if holes:
            r[rng.integers(0, n, 25)] = np.nan
            r[rng.integers(0, n, 5)] = 0.0
            r[rng.integers(0, n, 5)] = 300.0
            gap = int(rng.integers(10, n - 10))
            r[gap] = np.nan  # a single missing beam (index gap of exactly 2)
            r[0 if trial % 2 else n - 1] = np.nan  # the revolution's ends missing
        # Exactly at the range limits: valid.
        r[int(rng.integers(0, n))] = 0.5
        r[int(rng.integers(0, n))] = 250.0
        scan = Scan(r, angle_start=-0.5 * span + 0.01, angle_step=step, stamp_ms=0,
                    time_increment=0.125 / n)
        _check(scan, opt)


def test_prefilter_thresholds_hold_exactly_at_their_value() -> None:
    """Bugs caught: a range step of exactly the jump threshold taken as a discontinuity (inside
    the scan or across the wrap), the relative threshold divided instead of multiplied. Ranges
    and threshold are dyadic, so every comparison is exact."""
    opt = FilterOptions(jump_abs=0.125, jump_rel=0.0, oblique=0.0)
    n = 64
    base = np.full(n, 2.0)
    base[n // 2 :] = 2.125  # a step of exactly 0.125 m inside
    scan = Scan(base, angle_start=0.0, angle_step=2 * math.pi / n, stamp_ms=0)
    got = prefilter(scan, opt)
    assert got.index.tolist() == list(range(n))  # nothing is a discontinuity
    step = base.copy()
    step[n // 2 :] = 2.126
    assert prefilter(Scan(step, 0.0, 2 * math.pi / n, 0), opt).index.tolist() == [
        i for i in range(n) if i not in (0, n // 2 - 1, n // 2, n - 1)
    ]
    # Relative threshold: 50 % of 2 m is 1 m; a 0.9 m step is no discontinuity.
    rel = FilterOptions(jump_abs=0.0, jump_rel=0.5, oblique=0.0)
    far = np.full(n, 2.0)
    far[n // 2 :] = 2.9
    assert prefilter(Scan(far, 0.0, 2 * math.pi / n, 0), rel).index.tolist() == list(range(n))
    far[n // 2 :] = 3.1
    assert len(prefilter(Scan(far, 0.0, 2 * math.pi / n, 0), rel).index) == n - 4


@pytest.mark.parametrize("n_valid", [0, 1, 2, 3, 4])
def test_few_returns_are_kept_unfiltered_below_three(n_valid: int) -> None:
    """Bugs caught: the "fewer than 3" shortcut's bound (``<=``, ``< 4``) and its result (the
    ranges, times, indices or count left out)."""
    r = np.full(40, np.nan)
    idx = [3, 9, 10, 11, 30][:n_valid]
    r[idx] = [1.0, 5.0, 5.01, 5.02, 2.0][:n_valid]
    scan = Scan(r, angle_start=0.2, angle_step=0.01, stamp_ms=0, time_increment=0.001)
    _check(scan, FilterOptions())


def test_a_beam_table_is_reused_only_for_its_own_geometry() -> None:
    """Bugs caught: ``BeamTable.matches`` accepting a table of another beam count, start angle
    or step (``or`` for ``and``, ``!=`` for ``==``), the table built for another scan or not
    rebuilt, its geometry fields left unset."""
    rng = np.random.default_rng(5)
    n = 180
    scan = Scan(_room_ranges(rng, n), angle_start=-1.0, angle_step=0.01, stamp_ms=0)
    table = BeamTable.for_scan(scan)
    assert (table.n, table.angle_start, table.angle_step) == (n, -1.0, 0.01)
    np.testing.assert_allclose(table.cos, np.cos(-1.0 + 0.01 * np.arange(n)), rtol=0, atol=1e-15)
    assert table.matches(scan)
    others = [
        Scan(scan.ranges, angle_start=-0.9, angle_step=0.01, stamp_ms=0),
        Scan(scan.ranges, angle_start=-1.0, angle_step=0.011, stamp_ms=0),
        Scan(scan.ranges[:-1], angle_start=-1.0, angle_step=0.01, stamp_ms=0),
    ]
    for other in others:
        assert not table.matches(other)
        assert not BeamTable.for_scan(other).matches(scan)
        _check(other, FilterOptions(), table)  # the stale table must not be used
    _check(scan, FilterOptions(), table)


@pytest.mark.parametrize("drop_edges", [True, False])
def test_the_wrap_of_a_full_revolution_compares_the_first_and_last_beams(drop_edges: bool) -> None:
    """Bugs caught: the wrap-around test comparing the second or the last-but-one return instead
    of the first and the last, the wrap taken as a discontinuity in every dense scan (``or`` for
    ``and``) or whenever a beam is missing (the ends' indices read wrongly), so that the beams
    either side of the 0/360° seam were dropped in a plain closed room."""
    n = 360
    opt = FilterOptions(drop_edges=drop_edges)
    flat = np.full(n, 2.0)
    cases = [flat.copy()]
    near_start = flat.copy()
    near_start[1:6] = 3.0  # an object right after the first beam
    near_end = flat.copy()
    near_end[n - 6 : n - 1] = 3.0  # and right before the last
    holey = flat.copy()
    holey[100] = np.nan  # a hole away from the seam: both ends present
    holey[200:203] = np.nan
    cases += [near_start, near_end, holey]
    for r in cases:
        scan = Scan(r, angle_start=0.0, angle_step=2 * math.pi / n, stamp_ms=0)
        _check(scan, opt)
    # In the plain room the seam is no edge: beams 0 and n-1 are kept.
    kept = prefilter(Scan(flat, 0.0, 2 * math.pi / n, 0), opt).index.tolist()
    assert kept == list(range(n))
    kept = prefilter(Scan(holey, 0.0, 2 * math.pi / n, 0), opt).index.tolist()
    assert kept[0] == 0 and kept[-1] == n - 1
