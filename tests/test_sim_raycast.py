"""Ray caster against analytic answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.sim import cast, cast_circles, cast_segments
from roompose.sim.raycast import cast_segments_sparse

BOX = np.array(
    [[-2.0, -1.0, 3.0, -1.0], [3.0, -1.0, 3.0, 4.0], [3.0, 4.0, -2.0, 4.0], [-2.0, 4.0, -2.0, -1.0]]
)


def _rays(origin: tuple[float, float], angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    o = np.tile(np.asarray(origin, dtype=np.float64), (len(angles), 1))
    return o, np.column_stack([np.cos(angles), np.sin(angles)])


def _box_distance(ox: float, oy: float, a: np.ndarray) -> np.ndarray:
    """Distance to the walls of the axis-aligned box [-2, 3] x [-1, 4] from inside."""
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (3.0 - ox) / c, np.where(c < 0, (-2.0 - ox) / c, np.inf))
        ty = np.where(s > 0, (4.0 - oy) / s, np.where(s < 0, (-1.0 - oy) / s, np.inf))
    return np.minimum(tx, ty)


@pytest.mark.parametrize("origin", [(0.0, 0.0), (2.5, 3.7), (-1.9, -0.5), (0.3, 1.234)])
def test_rectangle_walls_from_known_poses(origin: tuple[float, float]) -> None:
    rng = np.random.default_rng(7)
    a = rng.uniform(-np.pi, np.pi, 2000)
    o, d = _rays(origin, a)
    hits = cast_segments(o, d, BOX)
    expect = _box_distance(origin[0], origin[1], a)
    assert np.all(hits.prim >= 0)
    np.testing.assert_allclose(hits.dist, expect, rtol=0, atol=1e-9)
    # Head-on beams have cos(incidence) = 1.
    o4, d4 = _rays(origin, np.array([0.0, np.pi / 2, np.pi, -np.pi / 2]))
    np.testing.assert_allclose(cast_segments(o4, d4, BOX).cos_inc, 1.0, atol=1e-12)


def test_which_wall_is_hit() -> None:
    o, d = _rays((0.0, 0.0), np.array([0.0, np.pi / 2, np.pi, -np.pi / 2]))
    assert cast_segments(o, d, BOX).prim.tolist() == [1, 2, 3, 0]


def test_open_space_has_no_hit() -> None:
    o, d = _rays((10.0, 10.0), np.array([0.0, 0.5]))  # outside the box, pointing away
    h = cast_segments(o, d, BOX)
    assert np.all(np.isinf(h.dist)) and np.all(h.prim == -1)


def test_circle_distance_and_tangent_rays() -> None:
    cx, cy, r = 5.0, 2.0, 0.5
    circles = np.array([[cx, cy, r]])
    dist_c = math.hypot(cx, cy)
    bearing = math.atan2(cy, cx)
    half = math.asin(r / dist_c)  # tangent half-angle
    a = np.array([bearing, bearing + 0.999 * half, bearing - 0.999 * half,
                  bearing + 1.001 * half, bearing - 1.001 * half])
    o, d = _rays((0.0, 0.0), a)
    h = cast_circles(o, d, circles)
    assert h.dist[0] == pytest.approx(dist_c - r, abs=1e-12)
    assert h.cos_inc[0] == pytest.approx(1.0, abs=1e-12)
    tangent_len = math.sqrt(dist_c**2 - r**2)
    # Just inside the tangent: hit near the tangent point, grazing; just outside: miss.
    assert h.dist[1] == pytest.approx(tangent_len, abs=0.03)
    assert h.dist[2] == pytest.approx(tangent_len, abs=0.03)
    assert h.cos_inc[1] < 0.1
    assert np.isinf(h.dist[3]) and np.isinf(h.dist[4])
    # Analytic chord: the near intersection of a ray at offset angle phi.
    phi = 0.5 * half
    o1, d1 = _rays((0.0, 0.0), np.array([bearing + phi]))
    near = dist_c * math.cos(phi) - math.sqrt(r**2 - (dist_c * math.sin(phi)) ** 2)
    assert cast_circles(o1, d1, circles).dist[0] == pytest.approx(near, abs=1e-12)


def test_circles_occlude_walls_and_moving_circles_per_ray() -> None:
    o, d = _rays((0.0, 0.0), np.array([0.0, 0.0]))
    # Per-ray circles: the first ray sees a circle at x = 1, the second one at x = 2.
    per_ray = np.array([[[1.5, 0.0, 0.25]], [[2.5, 0.0, 0.25]]])
    h = cast(o, d, BOX, per_ray[:, :, :])
    np.testing.assert_allclose(h.dist, [1.25, 2.25])
    assert h.prim.tolist() == [4, 4]  # circle ids follow the segments
    # A ray starting inside a circle hits its far side.
    inside = cast_circles(o[:1], d[:1], np.array([[0.1, 0.0, 0.25]]))
    assert inside.dist[0] == pytest.approx(0.35)


@pytest.mark.parametrize("name", ["racks", "warehouse", "pillars"])
def test_angular_broad_phase_equals_the_dense_caster(name: str) -> None:
    from roompose.sim import builtin_room, random_static_poses

    room = builtin_room(name)
    segs = room.segments()
    rng = np.random.default_rng(11)
    for p in random_static_poses(room, 6, clearance=0.5, seed=3):
        n = 1440
        # Origins spread as over a fast, turning scan; directions a full revolution.
        o = p[:2] + rng.normal(0.0, 0.1, (n, 2))
        a = p[2] + np.arange(n) * 2 * np.pi / n + rng.normal(0.0, 0.01, n)
        d = np.column_stack([np.cos(a), np.sin(a)])
        dense, sparse = cast_segments(o, d, segs), cast_segments_sparse(o, d, segs)
        np.testing.assert_array_equal(np.isfinite(dense.dist), np.isfinite(sparse.dist))
        fin = np.isfinite(dense.dist)
        np.testing.assert_allclose(sparse.dist[fin], dense.dist[fin], rtol=0, atol=1e-9)
        np.testing.assert_allclose(sparse.cos_inc, dense.cos_inc, atol=1e-9)


def _scalar_nearest(o: np.ndarray, d: np.ndarray, segs: np.ndarray) -> float:
    """An independent, obvious ray/segment loop (tests only)."""
    best = math.inf
    for x0, y0, x1, y1 in segs:
        m = np.array([[d[0], x0 - x1], [d[1], y0 - y1]])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        t, u = np.linalg.solve(m, np.array([x0 - o[0], y0 - o[1]]))
        if t > 1e-9 and 0.0 <= u <= 1.0:
            best = min(best, float(t))
    return best


def _grazes_an_endpoint(o: np.ndarray, d: np.ndarray, segs: np.ndarray) -> bool:
    """Whether the ray passes within 1e-9 m of a segment's end point ahead of its origin."""
    pts = np.vstack([segs[:, 0:2], segs[:, 2:4]]) - o
    along = pts @ d
    across = np.abs(pts[:, 0] * d[1] - pts[:, 1] * d[0])
    return bool(np.any((along > 0.0) & (across < 1e-9)))


def test_random_rays_against_random_segments_match_a_scalar_loop() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    coord = st.floats(-20.0, 20.0, allow_nan=False)

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(st.lists(st.tuples(coord, coord, coord, coord), min_size=1, max_size=40),
           st.tuples(coord, coord), st.floats(-math.pi, math.pi))
    def check(segs: list, origin: tuple, angle: float) -> None:
        s = np.array(segs, dtype=np.float64)
        a = angle + np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
        o, d = _rays(origin, a)
        for caster in (cast_segments, cast_segments_sparse):
            h = caster(o, d, s)
            for i in range(0, 64, 7):
                if _grazes_an_endpoint(o[i], d[i], s):
                    # A ray through a segment's end (u = 0 or 1 exactly) hits or misses by the
                    # last bit of rounding, in either implementation: not a defined answer.
                    continue
                ref = _scalar_nearest(o[i], d[i], s)
                if math.isinf(ref):
                    assert math.isinf(h.dist[i])
                else:
                    assert h.dist[i] == pytest.approx(ref, rel=1e-7, abs=1e-7)

    check()
