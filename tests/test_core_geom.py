"""The core's geometry stack (core.geom): SE(2) algebra, twist exp/log, the 3x3 solver, normals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core import geom
from roompose.core.deskew import deskew


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-20, 20, (n, 2)), rng.uniform(-math.pi, math.pi, n)])


def test_transform_and_its_inverse_map_points_back_and_agree_with_compose() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(-30, 30, (50, 2))
    for T, U in zip(_poses(rng, 20), _poses(rng, 20), strict=True):
        np.testing.assert_allclose(geom.points_into(T, geom.transform_points(T, pts)), pts, atol=1e-12)
        np.testing.assert_allclose(geom.points_into(T, pts), geom.transform_points(geom.inverse(T), pts),
                                   atol=1e-11)
        # (T ⊕ U) p = T (U p)
        np.testing.assert_allclose(geom.transform_points(geom.compose(T, U), pts),
                                   geom.transform_points(T, geom.transform_points(U, pts)), atol=1e-11)
        np.testing.assert_allclose(geom.compose(T, geom.between(T, U)), U, atol=1e-12)
    np.testing.assert_allclose(geom.rotate_points(math.pi / 2, np.array([[1.0, 0.0]])), [[0.0, 1.0]],
                               atol=1e-15)


def test_compose_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    for a, b in zip(_poses(rng, 10), _poses(rng, 10), strict=True):
        J = geom.compose_jacobian_left(a, b)
        for k in range(3):
            h = np.zeros(3)
            h[k] = 1e-6
            d = (geom.compose(a + h, b) - geom.compose(a - h, b)) / 2e-6
            np.testing.assert_allclose(J[:, k], d, atol=1e-6)


@pytest.mark.parametrize("twist", [(1.5, 0.1, 1.05), (0.3, -0.2, 0.0), (0.0, 0.0, -2.0), (1e-3, 0.0, 1e-10)])
def test_twist_log_inverts_exp_and_advance(twist: tuple[float, float, float]) -> None:
    xi = np.array(twist)
    a = np.array([2.0, -1.0, 0.7])
    dt = 0.4
    b = geom.advance(a, xi, dt)
    np.testing.assert_allclose(geom.twist_between(a, b, dt), xi, atol=1e-9)
    x, y, th = geom.exp_se2(xi, np.array([dt]))
    np.testing.assert_allclose(geom.compose(a, np.array([x[0], y[0], th[0]])), b, atol=1e-12)
    np.testing.assert_allclose(geom.log_se2(np.array([x[0], y[0], th[0]])), xi * dt, atol=1e-9)
    assert not geom.twist_between(a, b, 0.0).any()
    # Written out in floats, a⁻¹ ⊕ b is still se2's between to the bit (headings across ±π
    # included): the twist is log(between(a, b)) / dt as the array primitives compute it.
    for aa, bb in ((a, b), (np.array([1.0, 2.0, 3.1]), np.array([1.2, 2.1, -3.1]))):
        ref = tuple((geom.log_se2(geom.between(aa, bb)) / dt).tolist())
        assert geom.twist_between_floats(aa, bb, dt) == ref
        assert tuple(geom.twist_between(aa, bb, dt).tolist()) == ref
    assert geom.twist_between_floats(a, b, 0.0) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("series", [True, False])
def test_deskew_is_exp_then_transform(series: bool) -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-10, 10, (300, 2))
    times = np.linspace(0.0, 0.125, 300)
    xi = np.array([1.5, 0.2, 1.05])
    x, y, th = geom.exp_se2(xi, times)
    want = np.vstack([geom.transform_points(np.array([x[i], y[i], th[i]]), pts[i : i + 1])
                      for i in range(len(pts))])
    np.testing.assert_allclose(deskew(pts, times, xi, series=series), want, atol=1e-9)


def test_sym3_solve_and_inverse_match_lapack_and_refuse_singular() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        m = rng.normal(size=(3, 3))
        h = m @ m.T + 0.1 * np.eye(3)
        g = rng.normal(size=3)
        x = geom.solve_sym3(geom.sym3(h), (float(g[0]), float(g[1]), float(g[2])))
        assert x is not None
        np.testing.assert_allclose(x, np.linalg.solve(h, g), rtol=1e-9, atol=1e-12)
        inv = geom.inv_sym3(h)
        assert inv is not None
        np.testing.assert_allclose(inv, np.linalg.inv(h), rtol=1e-9, atol=1e-12)
    singular = np.diag([1.0, 1.0, 0.0])
    assert geom.solve_sym3(geom.sym3(singular), (1.0, 0.0, 0.0)) is None
    assert geom.inv_sym3(singular) is None
    assert geom.inv_sym3(-np.eye(3)) is None  # not positive definite


def test_scatter_normal_is_perpendicular_to_a_line() -> None:
    rng = np.random.default_rng(5)
    for ang in rng.uniform(-math.pi, math.pi, 10):
        t = rng.uniform(-1, 1, 200)
        p = np.column_stack([t * math.cos(ang), t * math.sin(ang)]) + rng.normal(0, 1e-3, (200, 2))
        c = p - p.mean(axis=0)
        n = geom.scatter_normals(np.array([c[:, 0] @ c[:, 0]]), np.array([c[:, 0] @ c[:, 1]]),
                                 np.array([c[:, 1] @ c[:, 1]]))[0]
        assert abs(math.hypot(*n) - 1.0) < 1e-12
        assert abs(n[0] * math.cos(ang) + n[1] * math.sin(ang)) < 0.01
