"""The Shamos–Hoey self-intersection sweep against the brute-force all-pairs test (issue 13,
item 1): the same verdict on random polygons, degenerate ones included (small integer grids
give shared vertices, vertices on edges, collinear overlaps, vertical and zero-length edges,
all with exact arithmetic), and a reported pair that really crosses."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from roompose.core.polycross import first_proper_crossing


def brute_force_crossings(poly: np.ndarray) -> set[tuple[int, int]]:
    """Every pair (i < j) of edges that properly cross: the O(n²) definition."""
    p0 = poly
    p1 = np.roll(poly, -1, axis=0)

    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
            c[..., 0] - a[..., 0]
        )

    i, j = np.triu_indices(len(poly), k=1)
    d1 = orient(p0[j], p1[j], p0[i])
    d2 = orient(p0[j], p1[j], p1[i])
    d3 = orient(p0[i], p1[i], p0[j])
    d4 = orient(p0[i], p1[i], p1[j])
    hit = (d1 * d2 < 0) & (d3 * d4 < 0)
    return {(int(a), int(b)) for a, b in zip(i[hit], j[hit], strict=True)}


def _check(poly: np.ndarray) -> None:
    want = brute_force_crossings(poly)
    got = first_proper_crossing(poly)
    if want:
        assert got is not None, f"missed {sorted(want)[:3]} in {poly.tolist()}"
        assert got in want, f"{got} does not cross; crossings {sorted(want)[:3]}"
    else:
        assert got is None, f"{got} reported in a simple polygon {poly.tolist()}"


grid_polygons = st.integers(3, 14).flatmap(
    lambda n: st.lists(st.tuples(st.integers(0, 5), st.integers(0, 5)), min_size=n, max_size=n)
)


@settings(max_examples=600, deadline=None)
@given(grid_polygons)
def test_sweep_agrees_with_brute_force_on_grid_polygons(vertices: list[tuple[int, int]]) -> None:
    _check(np.array(vertices, dtype=np.float64))


@settings(max_examples=200, deadline=None)
@given(st.integers(4, 60), st.integers(0, 2**32 - 1))
def test_sweep_agrees_with_brute_force_on_random_polygons(n: int, seed: int) -> None:
    _check(np.random.default_rng(seed).uniform(-10, 10, (n, 2)))


@settings(max_examples=100, deadline=None)
@given(st.integers(5, 200), st.integers(0, 2**32 - 1), st.booleans())
def test_simple_star_polygons_pass_and_one_moved_vertex_is_judged_alike(
    n: int, seed: int, perturb: bool
) -> None:
    # Random polygons of many vertices almost always cross; star-shaped ones never do, and
    # moving one vertex of a star makes crossings that are few and local.
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(1, 5, n)
    poly = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    if perturb:
        poly[rng.integers(n)] = rng.uniform(-5, 5, 2)
    _check(poly)


def test_comb_whose_teeth_all_overlap_in_x() -> None:
    # The input that defeats pruning by x-range: every edge spans the whole width.
    k = 300
    ys = np.arange(k, dtype=np.float64)
    right = np.column_stack([np.full(k, 100.0), ys])
    left = np.column_stack([np.full(k, 1.0), ys + 0.5])
    teeth = np.empty((2 * k, 2))
    teeth[0::2], teeth[1::2] = right, left
    comb = np.vstack([[[0.0, -1.0], [100.0, -1.0]], teeth, [[0.0, k + 1.0]]])
    assert first_proper_crossing(comb) is None
    bent = comb.copy()
    bent[2 * k // 2 + 1, 1] += 3.0  # one tooth's left end pushed over the next teeth
    _check(bent)
    assert first_proper_crossing(bent) is not None
