"""The core's small primitives against independent references (issue 18, mutation testing).

Each test compares a primitive of ``core.geom``, ``core.types`` or ``core.uncertainty`` with a
reference computed another way: numpy's linear algebra, finite differences, the ground-truth
transform that produced the data, or the formula written out in the test. Written against the
mutants mutmut makes of these modules (``make mutate``, docs/testing.md): before them the
primitives were tested only through each other (``points_into`` against ``transform_points``)
or not at all (``fit_se2``, ``compose_jacobian_right``, ``wrap_angles``, ``quality``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core import geom
from roompose.core.deskew import deskew
from roompose.core.motion import (
    MotionNoise,
    increment_covariance,
    odometry_increment,
    predict_from_odometry,
)
from roompose.core.types import Pose2D, Scan, wrap_angle, wrap_angles
from roompose.core.uncertainty import (
    DEGENERATE_STD_M,
    DEGENERATE_STD_RAD,
    crlb,
    degeneracy,
    major_position_std,
    nees,
    quality,
    safe_inverse,
)


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(-20, 20, (n, 2)), rng.uniform(-math.pi, math.pi, n)])


def test_fit_se2_recovers_the_transform_and_honours_the_weights() -> None:
    """Bugs caught: ``fit_se2``'s centroids, cross terms or sign of the angle wrong, the weights
    ignored or not normalised (an outlier with weight 0 would pull the fit)."""
    rng = np.random.default_rng(11)
    for T in _random_poses(rng, 10):
        src = rng.uniform(-5, 5, (12, 2))
        dst = geom.transform_points(T, src)
        np.testing.assert_allclose(geom.fit_se2(src, dst), T, atol=1e-9)
        # An outlier that weight 0 must leave out, the others weighted unevenly.
        bad = dst.copy()
        bad[0] += (3.0, -2.0)
        w = rng.uniform(0.5, 2.0, 12)
        w[0] = 0.0
        np.testing.assert_allclose(geom.fit_se2(src, bad, w), T, atol=1e-9)
        # Weights need not sum to one: scaling them changes nothing.
        np.testing.assert_allclose(geom.fit_se2(src, bad, 7.0 * w), T, atol=1e-9)
    # Two points, the least case the geometric search uses: a quarter turn and a shift.
    src = np.array([[0.0, 0.0], [1.0, 0.0]])
    dst = np.array([[2.0, 3.0], [2.0, 4.0]])
    np.testing.assert_allclose(geom.fit_se2(src, dst), [2.0, 3.0, math.pi / 2], atol=1e-12)


def test_rot_compose_inverse_and_between_match_homogeneous_matrices() -> None:
    """Bugs caught: a sign in ``rot``, ``compose`` or ``inverse`` flipped, ``compose`` not
    wrapping its angle, ``between`` composing the wrong way round. Reference: 3x3 homogeneous
    matrices multiplied and inverted by numpy."""

    def h(p: np.ndarray) -> np.ndarray:
        c, s = math.cos(p[2]), math.sin(p[2])
        return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])

    def pose(m: np.ndarray) -> np.ndarray:
        return np.array([m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0])])

    rng = np.random.default_rng(12)
    for a, b in zip(_random_poses(rng, 20), _random_poses(rng, 20), strict=True):
        np.testing.assert_allclose(geom.rot(a[2]), h(a)[:2, :2], atol=1e-15)
        ab = geom.compose(a, b)
        np.testing.assert_allclose(ab[:2], pose(h(a) @ h(b))[:2], atol=1e-12)
        assert abs(wrap_angle(ab[2] - pose(h(a) @ h(b))[2])) < 1e-12
        assert -math.pi < ab[2] <= math.pi
        inv = geom.inverse(a)
        np.testing.assert_allclose(inv[:2], pose(np.linalg.inv(h(a)))[:2], atol=1e-12)
        assert abs(wrap_angle(inv[2] + a[2])) < 1e-12 and -math.pi < inv[2] <= math.pi
        rel = geom.between(a, b)
        np.testing.assert_allclose(rel[:2], pose(np.linalg.inv(h(a)) @ h(b))[:2], atol=1e-11)
    # Wrapping: two turns of 3 rad each end at 6 - 2π, not at 6.
    np.testing.assert_allclose(geom.compose(np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 3.0])),
                               [0.0, 0.0, 6.0 - 2.0 * math.pi], atol=1e-15)
    np.testing.assert_allclose(geom.inverse(np.array([0.0, 0.0, math.pi])), [0.0, 0.0, math.pi],
                               atol=1e-15)


def test_compose_jacobian_right_matches_finite_differences() -> None:
    """Bug caught: a sign or a slot of ``compose_jacobian_right`` wrong (the motion model's
    increment noise would be turned the wrong way into the room frame)."""
    rng = np.random.default_rng(13)
    for a, b in zip(_random_poses(rng, 10), _random_poses(rng, 10), strict=True):
        b[2] = 0.3  # keep a + b away from the wrap for the central difference
        a[2] = 0.5 * a[2]
        J = geom.compose_jacobian_right(a)
        for k in range(3):
            d = np.zeros(3)
            d[k] = 1e-6
            fd = (geom.compose(a, b + d) - geom.compose(a, b - d)) / 2e-6
            np.testing.assert_allclose(J[:, k], fd, atol=1e-7)


def test_transform_and_points_into_against_the_rotation_matrix() -> None:
    """Bugs caught: a sign or an operand in ``transform_points``/``points_into`` wrong (each
    checked alone against R·p + t and Rᵀ(p − t), not only against each other)."""
    rng = np.random.default_rng(14)
    pts = rng.uniform(-30, 30, (40, 2))
    for T in _random_poses(rng, 10):
        R = geom.rot(float(T[2]))
        np.testing.assert_allclose(geom.transform_points(T, pts), pts @ R.T + T[:2], atol=1e-12)
        np.testing.assert_allclose(geom.points_into(T, pts), (pts - T[:2]) @ R, atol=1e-12)
        np.testing.assert_allclose(geom.rotate_points(float(T[2]), pts), pts @ R.T, atol=1e-12)


@pytest.mark.parametrize("w", [0.9, -1.7, 1e-7, 0.0])
def test_exp_and_advance_against_integrated_motion(w: float) -> None:
    """Bugs caught: the closed forms of ``exp_se2``/``advance`` (a sign, sin for cos, the series
    branch's ½ω t² or its threshold) wrong. Reference: the body twist integrated in 20 000 Euler
    steps (error below 1e-4 m over these motions)."""
    vx, vy = 1.3, -0.4
    dt = 0.8
    n = 20000
    x = y = th = 0.0
    h = dt / n
    for _ in range(n):
        # midpoint rule on the heading keeps the integration error at O(h²)
        m = th + 0.5 * w * h
        x += (math.cos(m) * vx - math.sin(m) * vy) * h
        y += (math.sin(m) * vx + math.cos(m) * vy) * h
        th += w * h
    ex, ey, eth = geom.exp_se2(np.array([vx, vy, w]), np.array([0.0, 0.5 * dt, dt]))
    np.testing.assert_allclose([ex[2], ey[2], eth[2]], [x, y, th], atol=1e-6)
    assert ex[0] == 0.0 and ey[0] == 0.0 and eth[0] == 0.0
    start = np.array([1.0, 2.0, 2.5])
    got = geom.advance(start, np.array([vx, vy, w]), dt)
    want = geom.compose(start, np.array([x, y, th]))
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert -math.pi < got[2] <= math.pi


def test_log_inverts_exp_at_large_turns_and_twist_between_divides_by_time() -> None:
    """Bugs caught: ``log_se2``'s a/b terms or its determinant wrong at a turn of several
    radians (where V(θ) is far from the identity), ``twist_between`` not dividing by dt or
    answering for dt < 0."""
    for xi in ([0.7, 0.2, 2.9], [-1.0, 0.5, -2.0], [0.0, 1.0, 1.0]):
        x, y, th = geom.exp_se2(np.array(xi), np.array([1.0]))
        np.testing.assert_allclose(geom.log_se2(np.array([x[0], y[0], th[0]])), xi, atol=1e-12)
        a = np.array([3.0, -1.0, 0.4])
        b = geom.compose(a, np.array([x[0], y[0], th[0]]))
        np.testing.assert_allclose(geom.twist_between(a, b, 2.0), np.array(xi) / 2.0, atol=1e-9)
        for dt in (0.0, -1.0):
            assert np.array_equal(geom.twist_between(a, b, dt), np.zeros(3))


def test_sym3_solver_on_a_near_singular_matrix_and_its_tolerance() -> None:
    """Bugs caught: ``_regular``'s relative tolerance compared the wrong way or on the wrong
    product, ``det > 0`` relaxed, a non-finite determinant accepted, ``sym3`` reading the wrong
    triangle slot."""
    h = np.diag([4.0, 2.0, 1e-9])  # det = 8e-9, a·d·f = 8e-9: ratio 1
    assert geom.solve_sym3(geom.sym3(h), (1.0, 1.0, 1.0), rel_tol=1.0) is not None
    assert geom.solve_sym3(geom.sym3(h), (1.0, 1.0, 1.0), rel_tol=1.0 + 1e-9) is None
    h2 = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]])  # det 3, a·d·f 4
    assert geom.inv_sym3(h2, rel_tol=0.75) is not None
    assert geom.inv_sym3(h2, rel_tol=0.76) is None
    np.testing.assert_allclose(geom.inv_sym3(h2, rel_tol=0.75), np.linalg.inv(h2), atol=1e-15)
    assert geom.inv_sym3(np.diag([1.0, 1.0, np.inf])) is None
    assert geom.solve_sym3(geom.sym3(np.diag([1.0, 1.0, np.nan])), (1.0, 0.0, 0.0)) is None
    # The default tolerance of inv_sym3 (1e-12 of a·d·f) refuses a matrix that is singular but
    # for rounding: det = 1 − (1 − ε)² ≈ 2ε.
    def near(eps: float) -> np.ndarray:
        return np.array([[1.0, 1.0 - eps, 0.0], [1.0 - eps, 1.0, 0.0], [0.0, 0.0, 1.0]])

    assert geom.inv_sym3(near(1e-14)) is None
    assert geom.inv_sym3(near(1e-10)) is not None
    # solve_sym3's default (0) takes any positive determinant.
    assert geom.solve_sym3(geom.sym3(np.diag([1.0, 1.0, 1e-300])), (0.0, 0.0, 1.0)) is not None
    m = np.array([[1.0, 2.0, 3.0], [2.0, 5.0, 6.0], [3.0, 6.0, 10.0], [9.0, 9.0, 9.0]])
    assert geom.sym3(m) == (1.0, 2.0, 3.0, 5.0, 6.0, 10.0)
    assert geom.sym3(np.hstack([m[:3], np.ones((3, 1))])) == (1.0, 2.0, 3.0, 5.0, 6.0, 10.0)


def test_scatter_normals_of_known_directions() -> None:
    """Bugs caught: the half angle or the factor 2 on sxy lost, the sign of sxx − syy swapped
    (the normal would lie along the line). Reference: the eigenvector of the smaller
    eigenvalue by numpy."""
    rng = np.random.default_rng(15)
    sxx, sxy, syy = rng.uniform(0, 3, 30), rng.uniform(-1, 1, 30), rng.uniform(0, 3, 30)
    n = geom.scatter_normals(sxx, sxy, syy)
    for i in range(30):
        _, v = np.linalg.eigh(np.array([[sxx[i], sxy[i]], [sxy[i], syy[i]]]))
        ref = v[:, 0]
        assert abs(abs(float(n[i] @ ref)) - 1.0) < 1e-9
    np.testing.assert_allclose(geom.scatter_normals(np.array([1.0]), np.array([0.0]), np.array([0.0])),
                               [[0.0, 1.0]], atol=1e-15)


def test_wrap_angles_matches_wrap_angle_including_the_boundary() -> None:
    """Bugs caught: ``wrap_angle``/``wrap_angles`` returning −π instead of π at the boundary,
    a period other than 2π, the vectorised form's offset wrong."""
    a = np.array([-7.0, -math.pi, -3.0, 0.0, 2.0, math.pi, 3.5, 10.0, 3 * math.pi])
    got = wrap_angles(a)
    for x, g in zip(a, got, strict=True):
        assert -math.pi < g <= math.pi
        assert abs(math.sin(g) - math.sin(x)) < 1e-12 and abs(math.cos(g) - math.cos(x)) < 1e-12
        assert abs(g - wrap_angle(float(x))) < 1e-12
    assert wrap_angle(-math.pi) == math.pi and wrap_angles(np.array([-math.pi]))[0] == math.pi
    assert wrap_angle(math.pi) == math.pi


def test_wrap_angles_is_within_one_ulp_of_the_exact_wrap() -> None:
    """``wrap_angle`` is exact (``math.remainder`` is the IEEE remainder); the vectorised form
    agrees with it to one ulp of π over headings a few turns off, negative ones included
    (measured: 0 ulp on this grid).

    Bug it catches: the vectorised form shifted by −π instead of +π - the same in exact
    arithmetic, but numpy's remainder then adds 2π to a negative operand and rounds: headings
    below −π came out up to 4 ulp (9e-16 rad) off the scalar wrap, so the two paths of one
    pose disagree."""
    a = np.linspace(-20.0, 20.0, 40_001)
    exact = np.array([wrap_angle(float(x)) for x in a])
    assert float(np.abs(wrap_angles(a) - exact).max()) <= float(np.spacing(math.pi))


def test_scan_angles_times_and_duration() -> None:
    """Bugs caught: ``Scan.angles``/``beam_times``/``duration`` off by a beam or a factor."""
    s = Scan(np.ones(5), angle_start=-1.0, angle_step=0.25, stamp_ms=0, time_increment=0.01)
    np.testing.assert_allclose(s.angles(), [-1.0, -0.75, -0.5, -0.25, 0.0], atol=1e-15)
    np.testing.assert_allclose(s.beam_times(), [0.0, 0.01, 0.02, 0.03, 0.04], atol=1e-15)
    assert s.n == 5 and abs(s.duration() - 0.04) < 1e-15
    assert Scan(np.ones(0), 0.0, 0.1, 0).duration() == 0.0
    # The NAV-350 default: 125 ms over 1440 beams.
    assert abs(Scan(np.ones(1440), 0.0, 0.1, 0).duration() - 0.125 * 1439 / 1440) < 1e-15


def test_major_position_std_and_degeneracy_against_eigh() -> None:
    """Bugs caught: the closed-form eigenvalue of ``_major_variance`` (a sign, ¼ for ½, the
    determinant), the weakest axis's angle, the degeneracy thresholds compared the wrong way or
    on the wrong entries."""
    rng = np.random.default_rng(16)
    for _ in range(30):
        m = rng.normal(size=(3, 3)) * 0.05
        cov = m @ m.T
        w, v = np.linalg.eigh(cov[:2, :2])
        assert abs(major_position_std(cov) - math.sqrt(w[1])) < 1e-12
        d = degeneracy(cov)
        assert abs(d.weakest_std - math.sqrt(w[1])) < 1e-12
        assert abs(d.heading_std - math.sqrt(cov[2, 2])) < 1e-15
        # The axis is the major eigenvector's direction (up to its sign).
        assert abs(abs(math.cos(d.axis) * v[0, 1] + math.sin(d.axis) * v[1, 1]) - 1.0) < 1e-9
    # Thresholds: just below and just above each bound, the other entries tiny.
    small = 1e-8
    for sx, sth, want in [
        (DEGENERATE_STD_M * 0.99, small, False), (DEGENERATE_STD_M * 1.01, small, True),
        (small, DEGENERATE_STD_RAD * 0.99, False), (small, DEGENERATE_STD_RAD * 1.01, True),
    ]:
        cov = np.diag([(0.5 * small) ** 2, sx**2, sth**2])
        d = degeneracy(cov)
        assert d.degenerate is want, (sx, sth)
        assert abs(d.weakest_std - sx) < 1e-12
        assert abs(abs(d.axis) - math.pi / 2) < 1e-9  # the y axis
    # Exactly at a bound is not degenerate ("above which"; both bounds square and root exactly).
    assert degeneracy(np.diag([0.0, DEGENERATE_STD_M**2, 0.0])).degenerate is False
    assert degeneracy(np.diag([0.0, 0.0, DEGENERATE_STD_RAD**2])).degenerate is False
    assert major_position_std(np.zeros((3, 3))) == 0.0
    # Rounding can make the closed form slightly negative: clamped to 0, never NaN.
    assert major_position_std(np.diag([-1e-30, -1e-30, 1.0])) == 0.0


def test_quality_formula() -> None:
    """Bugs caught: ``quality``'s residual scale (3 cm), its square, a flag's ½ lost or applied
    to the other flag, the matched ratio not clamped, a non-finite rms scored."""
    def ref(m: float, rms: float) -> float:
        return min(1.0, max(0.0, m)) * math.exp(-((rms / 0.03) ** 2))

    for m, rms in [(0.8, 0.0), (0.8, 0.01), (0.5, 0.03), (1.0, 0.06), (1.7, 0.02), (-0.2, 0.01)]:
        assert abs(quality(m, rms, False, False) - ref(m, rms)) < 1e-15
        assert abs(quality(m, rms, True, False) - 0.5 * ref(m, rms)) < 1e-15
        assert abs(quality(m, rms, False, True) - 0.5 * ref(m, rms)) < 1e-15
        assert abs(quality(m, rms, True, True) - 0.25 * ref(m, rms)) < 1e-15
    assert quality(0.9, math.inf, False, False) == 0.0
    assert quality(0.9, math.nan, False, False) == 0.0
    assert quality(1.0, 0.0, False, False) == 1.0


def test_safe_inverse_crlb_and_nees() -> None:
    """Bugs caught: ``safe_inverse`` not symmetrising, flooring the wrong way or with another
    floor, ``crlb`` not falling back for a singular information, ``nees`` inverting wrongly."""
    rng = np.random.default_rng(17)
    m = rng.normal(size=(3, 3))
    info = m @ m.T + np.eye(3)
    np.testing.assert_allclose(safe_inverse(info), np.linalg.inv(info), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(crlb(info), np.linalg.inv(info), rtol=1e-10, atol=1e-12)
    # An unconstrained direction: the eigenvalue is floored at 1e-12 (default) or the floor given.
    sing = np.diag([4.0, 0.0, 1.0])
    np.testing.assert_allclose(safe_inverse(sing), np.diag([0.25, 1e12, 1.0]), rtol=1e-12)
    np.testing.assert_allclose(safe_inverse(sing, 1e-3), np.diag([0.25, 1e3, 1.0]), rtol=1e-12)
    np.testing.assert_allclose(crlb(sing), np.diag([0.25, 1e12, 1.0]), rtol=1e-12)
    # A weak but regular information is inverted exactly, not floored like a singular one.
    weak = np.diag([4.0, 1e-13, 1.0])
    np.testing.assert_allclose(crlb(weak), np.diag([0.25, 1e13, 1.0]), rtol=1e-12)
    # A non-symmetric input is read as its symmetric part.
    skew = np.array([[2.0, 1.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(safe_inverse(skew), np.linalg.inv(0.5 * (skew + skew.T)), atol=1e-12)
    cov = np.diag([0.04, 0.01, 0.0025])
    err = np.array([0.2, -0.1, 0.05])
    assert abs(nees(err, cov) - float(np.sum(err**2 / np.diag(cov)))) < 1e-12


def test_increment_covariance_is_the_odometry_model_turned_onto_the_travel() -> None:
    """Bugs caught: an α of ``increment_covariance`` applied to the wrong term (each α has its
    own value here), a floor left out or not squared, the travel direction's rotation wrong
    (sign of the cross term, x and y swapped), the standstill direction not the x axis.
    Reference: R(φ)·diag(var_d, var_side)·R(φ)ᵀ with the variances written out."""

    n = MotionNoise(alpha1=0.011, alpha2=0.0013, alpha3=0.0027, alpha4=0.00041, alpha5=0.0017,
                    floor_xy_m=0.012, floor_theta_rad=0.0071)
    for dx, dy, turn in [(1.2, 0.5, 0.3), (-0.4, 0.9, -1.1), (0.0, 0.0, 0.7), (2.0, 0.0, 0.0)]:
        d2, t2 = dx * dx + dy * dy, turn * turn
        var_d = 0.0027 * d2 + 0.00041 * t2 + 0.012**2
        var_t = 0.011 * t2 + 0.0013 * d2 + 0.0071**2
        var_s = 0.0017 * d2 + 0.012**2
        phi = math.atan2(dy, dx) if d2 > 0 else 0.0
        R = geom.rot(phi)
        want = np.zeros((3, 3))
        want[:2, :2] = R @ np.diag([var_d, var_s]) @ R.T
        want[2, 2] = var_t
        np.testing.assert_allclose(increment_covariance(np.array([dx, dy, turn]), n), want,
                                   rtol=1e-12, atol=1e-18)


def test_predicted_covariance_is_the_linearised_propagation() -> None:
    """Bugs caught: ``predict_from_odometry``'s Jacobians swapped or transposed, the mount's
    turn of the noise applied the wrong way round, the covariance not symmetrised, the odometry
    increment taken in the wrong frame. Reference: the prediction's Jacobians by central
    differences of the composition itself (a mount that only turns: the lever arm the model
    neglects is then zero) and the pose from composing the odometry poses with numpy."""

    mount = np.array([0.0, 0.0, 0.9])
    T = np.array([3.0, -2.0, 0.4])
    P = np.array([[0.02, 0.005, 0.001], [0.005, 0.03, -0.002], [0.001, -0.002, 0.004]])
    oa, ob = Pose2D(1.0, 1.0, 0.3), Pose2D(1.8, 1.5, 0.55)
    noise = MotionNoise()
    pred, cov = predict_from_odometry(T, P, oa, ob, mount, noise)
    dv = odometry_increment(oa, ob)
    np.testing.assert_allclose(dv, geom.between(oa.as_array(), ob.as_array()), atol=1e-15)

    def f(t: np.ndarray, d: np.ndarray) -> np.ndarray:
        ds = geom.compose(geom.compose(geom.inverse(mount), d), mount)
        return geom.compose(t, ds)

    np.testing.assert_allclose(pred, f(T, dv), atol=1e-12)
    JT, JD = np.zeros((3, 3)), np.zeros((3, 3))
    for k in range(3):
        h = np.zeros(3)
        h[k] = 1e-6
        JT[:, k] = (f(T + h, dv) - f(T - h, dv)) / 2e-6
        JD[:, k] = (f(T, dv + h) - f(T, dv - h)) / 2e-6
    Q = increment_covariance(dv, noise)
    want = JT @ P @ JT.T + JD @ Q @ JD.T
    np.testing.assert_allclose(cov, want, rtol=1e-6, atol=1e-12)
    assert np.array_equal(cov, cov.T)


@pytest.mark.parametrize("w", [1e-7, -2e-8, 0.4])
def test_exp_se2_against_the_stable_closed_form(w: float) -> None:
    """Bugs caught: the series branch of ``exp_se2`` (``½ω t²`` scaled wrongly, ``a = t``
    wrong) or its switch (|ω|·max|t| < 1e-6) computed another way, e.g. divided instead of
    multiplied — which also divides by zero for t = 0. Reference: a = sin(ωt)/ω and
    b = 2 sin²(ωt/2)/ω, exact and free of cancellation for every ω ≠ 0; over 9 s at 10⁻⁷ rad/s
    the series' b is 4·10⁻⁶ m, so a factor on it shows."""
    vx, vy = 0.6, 5.0
    t = np.array([0.0, 0.3, 4.0, 9.0]) if abs(w) < 1e-6 else np.array([0.0, 0.3, 1.0, 2.0])
    x, y, th = geom.exp_se2(np.array([vx, vy, w]), t)
    a = np.sin(w * t) / w
    b = 2.0 * np.sin(0.5 * w * t) ** 2 / w
    # The series drops ω²t³/6 from a: 1.2e-12 m at 9 s and 10⁻⁷ rad/s.
    np.testing.assert_allclose(x, a * vx - b * vy, rtol=0, atol=1e-10)
    np.testing.assert_allclose(y, b * vx + a * vy, rtol=0, atol=1e-10)
    np.testing.assert_allclose(th, w * t, rtol=0, atol=1e-15)
    # Only t = 0 (and no times at all): nothing moves, nothing divides by zero.
    for t0 in (np.array([0.0]), np.zeros(0)):
        x0, y0, th0 = geom.exp_se2(np.array([vx, vy, w]), t0)
        assert x0.shape == t0.shape and not x0.any() and not y0.any() and not th0.any()


def test_advance_in_its_series_branch_against_the_stable_closed_form() -> None:
    """Bug caught: ``advance``'s series branch (|ω·dt| < 1e-9) with b = ½ω dt² scaled wrongly.
    Reference: b = 2 sin²(ωdt/2)/ω, a = sin(ωdt)/ω; at 5 m/s sideways over 1 s the series' b
    moves the pose by 1.25e-9 m, far above the 1e-13 m this compares to."""
    pose = np.array([1.0, -2.0, 0.3])
    for w in (5e-10, -8e-10):
        vx, vy, dt = 0.7, 5.0, 1.0
        a = math.sin(w * dt) / w
        b = 2.0 * math.sin(0.5 * w * dt) ** 2 / w
        want = geom.compose(pose, np.array([a * vx - b * vy, b * vx + a * vy, w * dt]))
        np.testing.assert_allclose(geom.advance(pose, np.array([vx, vy, w]), dt), want,
                                   rtol=0, atol=1e-13)


def _deskew_reference(pts: np.ndarray, times: np.ndarray, xi: np.ndarray) -> np.ndarray:
    x, y, th = geom.exp_se2(xi, times)
    return np.vstack([geom.transform_points(np.array([x[i], y[i], th[i]]), pts[i : i + 1])
                      for i in range(len(pts))])


@pytest.mark.parametrize("series", [True, False])
@pytest.mark.parametrize(
    "xi",
    [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.5, 0.0, 0.0), (0.0, -0.7, 0.0),
     (0.0, 0.4, 0.8), (0.3, -0.2, 0.5), (0.0, 0.0, 0.0)],
)
def test_deskew_of_straight_turning_and_still_twists(series: bool, xi: tuple[float, float, float]) -> None:
    """Bugs caught: ``deskew``'s shortcut for a zero twist taken for a twist that is not zero
    (``and`` for ``or``, ``!=``/``1.0`` for ``== 0.0``: a straight drive or a turn on the spot
    left un-deskewed), the exact form's straight-line case (|ω| < 1e-9) taken for |ω| < 1.
    Reference: exp(t·ξ) ⊕ p point by point (``exp_se2``, itself checked against closed forms)."""
    rng = np.random.default_rng(18)
    pts = rng.uniform(-10, 10, (200, 2))
    times = np.linspace(0.0, 0.125, 200)
    twist = np.array(xi)
    np.testing.assert_allclose(deskew(pts, times, twist, series=series),
                               _deskew_reference(pts, times, twist), rtol=0, atol=1e-9)


def test_deskew_switches_to_the_exact_form_by_the_last_beams_time() -> None:
    """Bugs caught: ``deskew`` judging the turn by another beam's time than the last one (or by
    none), so that a fast turn (ω·t up to 0.56 rad) went through the 7th-order series: 2e-7 m
    off at 20 m. Here only the last beam's time reaches the 0.5 rad switch."""
    pts = np.array([[20.0, 0.0], [0.0, 20.0], [-14.0, 14.0]])
    times = np.array([0.0, 0.1, 0.125])
    xi = np.array([0.5, 0.0, 4.5])  # ω·t: 0, 0.45, 0.5625
    got = deskew(pts, times, xi)
    np.testing.assert_allclose(got, _deskew_reference(pts, times, xi), rtol=0, atol=1e-12)
    # Exactly at the switch (4 rad/s × 0.125 s = 0.5): the exact form, 1e-7 m from the series.
    at = np.array([0.5, 0.0, 4.0])
    np.testing.assert_allclose(deskew(pts, times, at), _deskew_reference(pts, times, at),
                               rtol=0, atol=1e-12)
    # The switch is on the turn ω·t (0.6 rad over 2 s), not on ω / t (0.15).
    slow = np.array([0.5, 0.0, 0.3])
    long = np.array([0.0, 1.0, 2.0])
    np.testing.assert_allclose(deskew(pts, long, slow), _deskew_reference(pts, long, slow),
                               rtol=0, atol=1e-12)
    # series=False is the exact form at any turn, also just below the switch (0.4875 rad), where
    # the series is 1e-7 m off at 20 m.
    below = np.array([0.5, 0.0, 3.9])
    np.testing.assert_allclose(deskew(pts, times, below, series=False),
                               _deskew_reference(pts, times, below), rtol=0, atol=1e-12)
    # No points: nothing to map (and no last beam to read).
    for series in (True, False):
        assert deskew(np.zeros((0, 2)), np.zeros(0), xi, series=series).shape == (0, 2)
    # One point, one time: the single beam's time is also the last.
    one = deskew(pts[2:], times[2:], xi)
    np.testing.assert_allclose(one, _deskew_reference(pts[2:], times[2:], xi), rtol=0, atol=1e-12)


@pytest.mark.parametrize("layout", ["c", "fortran"])
def test_deskew_series_coefficients_at_a_quarter_radian(layout: str) -> None:
    """Bugs caught: a wrong coefficient of the Taylor series of ``deskew`` (1/6 … 1/40320, in
    the complex-centre form for C-ordered points and in the sinc/cosc form the others take).
    At ω·t = 0.25 rad and 20 m the θ⁸ term of cos is 8e-9 m and the series' own truncation
    error 2e-10 m, so a doubled or dropped term fails a 1e-9 m comparison with the exact
    exp(t·ξ) ⊕ p."""
    rng = np.random.default_rng(19)
    pts = rng.uniform(-20, 20, (300, 2))
    if layout == "fortran":
        pts = np.asfortranarray(pts)
    times = np.linspace(0.0, 0.125, 300)
    for xi in ([1.5, 0.2, 2.0], [-0.5, 1.0, -2.0]):
        twist = np.array(xi)
        np.testing.assert_allclose(deskew(pts, times, twist), _deskew_reference(pts, times, twist),
                                   rtol=0, atol=1e-9)
    # A nearly straight drive (κ beyond 1e5 m) takes the sinc/cosc form too.
    straight = np.array([1.5, 0.0, 1e-6])
    np.testing.assert_allclose(deskew(pts, times, straight),
                               _deskew_reference(pts, times, straight), rtol=0, atol=1e-12)
