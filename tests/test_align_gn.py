"""The robust Gauss–Newton fit on its own: convergence, robustness, prior, matched ratio; its
failed record and one pass's statistics against closed forms (issue 18: written against
``make mutate``'s survivors, scans from the tests' own ray caster)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.helpers.localize import (
    HALL_TRUTH,
    box_hall,
    corridor,
    hall_points,
    inside_poses,
    lshape,
    make_scan,
    people_segments,
)

from roompose.core.align import gn
from roompose.core.fields import build_field
from roompose.core.geom import transform_points
from roompose.core.room import Room, parse_room
from roompose.core.scanpoints import scan_to_points
from roompose.core.types import FloatArray
from roompose.core.uncertainty import crlb


def test_converges_from_a_rough_prior() -> None:
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(1)
    errs = []
    for pose in inside_poses(room, 10, rng):
        sp = scan_to_points(make_scan(room, pose, rng))
        init = pose + np.array([0.08, -0.06, math.radians(2.0)])
        res = gn.fit(field, sp.xy, init, ranges=sp.ranges)
        errs.append(np.hypot(*(res.pose[:2] - pose[:2])))
        assert res.matched_ratio > 0.95
        assert abs(math.remainder(res.pose[2] - pose[2], 2 * math.pi)) < math.radians(0.05)
    assert max(errs) < 0.003


def test_people_are_down_weighted_and_counted() -> None:
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(2)
    pose = np.array([4.0, 2.5, 0.3])
    crowd = people_segments(np.array([[5.0, 2.5], [3.0, 3.5], [4.5, 1.2], [3.3, 1.8]]))
    sp = scan_to_points(make_scan(room, pose, rng, extra_segments=crowd))
    res = gn.fit(field, sp.xy, pose + np.array([0.03, 0.03, 0.01]), ranges=sp.ranges)
    assert res.matched_ratio < 0.9  # the people are not on any wall ...
    assert np.hypot(*(res.pose[:2] - pose[:2])) < 0.003  # ... and do not pull the pose


def test_empirical_spread_matches_the_cramer_rao_bound() -> None:
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(3)
    pose = np.array([3.0, 3.0, 1.0])
    est, bounds, covs = [], [], []
    for _ in range(60):
        sp = scan_to_points(make_scan(room, pose, rng))
        res = gn.fit(field, sp.xy, pose, ranges=sp.ranges)
        est.append(res.pose - pose)
        bounds.append(np.diag(crlb(res.crlb_information)))
        covs.append(np.diag(res.covariance))
    spread = np.std(np.array(est), axis=0)
    bound = np.sqrt(np.mean(bounds, axis=0))
    own = np.sqrt(np.mean(covs, axis=0))
    assert np.all(spread < 1.5 * bound)
    assert np.all(spread > 0.6 * bound)
    assert np.all((own > 0.6 * spread) & (own < 1.6 * spread))


def test_prior_holds_the_unconstrained_direction() -> None:
    room = corridor()
    field = build_field(room, res=0.05)
    rng = np.random.default_rng(4)
    pose = np.array([0.0, 0.1, 0.05])
    scan = make_scan(room, pose, rng)
    keep = scan.ranges < 8.0  # the corridor's ends are out of reach
    sp = scan_to_points(scan)
    sel = keep[sp.index]
    init = pose + np.array([0.3, 0.02, 0.01])
    prior = (init.copy(), np.diag([1 / 0.2**2, 1 / 0.2**2, 1 / 0.1**2]))
    res = gn.fit(field, sp.xy[sel], init, ranges=sp.ranges[sel], prior=prior)
    assert abs(res.pose[0] - init[0]) < 0.01  # x stays at the prior
    assert abs(res.pose[1] - pose[1]) < 0.003  # y is measured


def test_a_small_scan_anneals_from_a_wide_start() -> None:
    """A 180-beam scan (no subsampling needed) fitted from a search candidate 3° and 15 cm
    off with a wide start scale. Bug it catches: a scan below the subsampling size started
    straight at the final 6 cm scale, where most of its points lie beyond the Tukey window;
    the first step was then tiny, counted as the solution, and the fit stayed in the start's
    basin (on a real 181-beam log: 64 of 108 points matched against 82 from the true pose)."""
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(11)
    for pose in inside_poses(room, 6, rng):
        sp = scan_to_points(make_scan(room, pose, rng, beams=180, fov=math.pi))
        init = pose + np.array([0.12, -0.09, math.radians(3.0)])
        res = gn.fit(field, sp.xy, init, scale_start=0.3, ranges=sp.ranges)
        assert res.iterations > 1
        assert np.hypot(*(res.pose[:2] - pose[:2])) < 0.01, (pose, res.pose)
        assert abs(math.remainder(res.pose[2] - pose[2], 2 * math.pi)) < math.radians(0.2)


TRUTH = HALL_TRUTH


@pytest.fixture(scope="module")
def rect() -> Room:
    return box_hall()


@pytest.fixture(scope="module")
def points(rect: Room) -> FloatArray:
    return hall_points(rect)


# --------------------------------------------------------------------------------------------
# gn: the failed fit's record.


def test_a_fit_of_too_few_points_is_a_failed_record(rect: Room) -> None:
    """Bugs caught: any field of the failed record (covariance not infinite, information or
    bound not zero, a share, count, RMS, iteration count or convergence flag other than none,
    the matched mask's length or type), the start pose not returned as float64."""
    field = build_field(rect, res=0.05)
    init = np.array([3, 2, 0])  # integers: returned as floats
    res = gn.fit(field, np.array([[1.0, 0.0], [0.0, 1.0]]), init)
    assert res.pose.dtype == np.float64 and np.array_equal(res.pose, [3.0, 2.0, 0.0])
    assert res.pose is not init
    assert res.covariance.shape == (3, 3) and np.all(np.isposinf(res.covariance))
    assert np.array_equal(res.information, np.zeros((3, 3)))
    assert np.array_equal(res.crlb_information, np.zeros((3, 3)))
    assert (res.matched_ratio, res.n_points, res.n_matched) == (0.0, 2, 0)
    assert res.rms == math.inf and res.iterations == 0 and res.converged is False
    assert res.matched.dtype == np.bool_ and res.matched.shape == (2,) and not res.matched.any()
    assert res.motion_sensitivity is None


def test_a_fit_whose_points_all_leave_the_grid_fails_with_none_left(rect: Room, points: FloatArray) -> None:
    """Bugs caught: the points left on the grid (none) not the mask's length, the given count
    not the record's."""
    field = build_field(rect, res=0.05)
    res = gn.fit(field, points, np.array([200.0, 200.0, 0.0]))
    assert res.n_points == points.shape[0] and res.n_matched == 0 and res.matched_ratio == 0.0
    assert res.matched.shape == (0,) and res.matched.dtype == np.bool_
    assert np.all(np.isposinf(res.covariance)) and res.converged is False
    assert np.array_equal(res.pose, [200.0, 200.0, 0.0])


# --------------------------------------------------------------------------------------------
# gn: one pass's statistics against the rectangle's walls in closed form.


def _wall_points(rng: np.random.Generator, n: int, off: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """World points near the bare hall's four walls (at least 1 m from every corner and the
    box), ``off`` or less in front of or behind their wall; with each wall's unit normal and
    offset (the line n·p = d)."""
    walls = [((0.0, 1.0), 0.0, "x"), ((0.0, 1.0), 7.0, "x"), ((1.0, 0.0), 0.0, "y"), ((1.0, 0.0), 10.0, "y")]
    pts, nrm, d = [], [], []
    for k in range(n):
        (nx, ny), dd, along = walls[k % 4]
        t = rng.uniform(1.0, 5.0) if along == "x" else rng.uniform(1.0, 3.5)
        delta = rng.uniform(-off, off)
        pts.append((t, dd + delta) if along == "x" else (dd + delta, t))
        nrm.append((nx, ny))
        d.append(dd)
    return np.array(pts), np.array(nrm), np.array(d)


def _closed_form(world: FloatArray, nrm: FloatArray, d: FloatArray, pose: FloatArray,
                 sensor: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Residuals e = n·p − d and the Jacobian rows d e / d (x, y, θ) (θ by central
    differences of the exact rotation)."""
    e = (nrm * world).sum(axis=1) - d
    h = 1e-6
    de = []
    for sgn in (1.0, -1.0):
        q = transform_points(pose + np.array([0.0, 0.0, sgn * h]), sensor)
        de.append((nrm * q).sum(axis=1) - d)
    J = np.column_stack([nrm[:, 0], nrm[:, 1], (de[0] - de[1]) / (2 * h)])
    return e, J


def test_the_fit_statistics_at_a_pose_are_the_closed_form_sums() -> None:
    """Bugs caught (``_linearise``, ``_final_pass``, ``_statistics``, ``fit``'s bookkeeping):
    a residual, normal or heading derivative off, the Tukey weight's form or scale, the
    information Σ u J Jᵀ, the sandwich covariance H⁻¹ Σ (u e)² J Jᵀ H⁻¹ and its n/(n − 3)
    factor, the matched test (|e| < 5 cm), share and RMS, the Censi bound Σ J Jᵀ / (σ cos β)²
    over the matched points with cos² β at least 1/16. No iteration is allowed, so the one
    pass is at the given pose; the hall is bare (no box) so every point's wall is known."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(32)
    world, nrm, d = _wall_points(rng, 400, 0.09)
    pose = np.array([4.0, 3.0, 0.7])
    sensor = transform_points(np.array([-4.0 * math.cos(0.7) - 3.0 * math.sin(0.7),
                                        4.0 * math.sin(0.7) - 3.0 * math.cos(0.7), -0.7]), world)
    assert np.allclose(transform_points(pose, sensor), world, atol=1e-12)
    opt = gn.FitOptions(max_iterations=0)
    res = gn.fit(field, sensor, pose, opt)
    assert np.allclose(res.pose, pose, atol=1e-15) and res.iterations == 0 and res.converged is False
    e, J = _closed_form(world, nrm, d, pose, sensor)
    s = opt.scale_final
    u = np.maximum(0.0, 1.0 - (e / s) ** 2) ** 2
    H = (J * u[:, None]).T @ J
    S = (J * ((u * e) ** 2)[:, None]).T @ J
    neff = u.sum()
    Hi = np.linalg.inv(H)
    assert np.allclose(res.information, H, rtol=1e-6, atol=1e-9)
    assert np.allclose(res.covariance, Hi @ S @ Hi * neff / (neff - 3.0), rtol=1e-5, atol=1e-16)
    matched = np.abs(e) < 0.05
    assert 0 < matched.sum() < len(e)
    assert np.array_equal(res.matched, matched)
    assert res.n_matched == int(matched.sum()) and res.n_points == len(e)
    assert res.matched_ratio == matched.sum() / len(e)
    assert res.rms == pytest.approx(math.sqrt(float((e[matched] ** 2).mean())), rel=1e-9)
    r = np.hypot(sensor[:, 0], sensor[:, 1])
    cos2 = np.maximum(1.0 - (J[:, 2] / r) ** 2, 1.0 / 16)
    Jm = J[matched]
    crlb = (Jm / cos2[matched, None]).T @ Jm / opt.sigma_range**2
    assert np.allclose(res.crlb_information, crlb, rtol=1e-6)
    # A prior adds its information, scaled by σ², to H, and σ⁴ of it to the sandwich's meat.
    info = np.diag([400.0, 900.0, 2500.0])
    prior_pose = pose + np.array([0.01, -0.02, 0.003])
    wp = gn.fit(field, sensor, pose, opt, prior=(prior_pose, info))
    var = opt.sigma_range**2
    Hp = H + info * var
    Hpi = np.linalg.inv(Hp)
    assert np.allclose(wp.information, Hp, rtol=1e-6, atol=1e-9)
    assert np.allclose(wp.covariance, Hpi @ (S + info * var**2) @ Hpi * neff / (neff - 3.0), rtol=1e-5)
    # Beam times: the motion sensitivity H⁻¹ Σ u t J Jᵀ.
    t = np.linspace(0.0, 0.1, len(e))
    wt = gn.fit(field, sensor, pose, opt, times=t)
    assert wt.motion_sensitivity is not None
    assert np.allclose(wt.motion_sensitivity, Hi @ ((J * (u * t)[:, None]).T @ J), rtol=1e-5, atol=1e-12)
    # Incidence weights: each weight divided by cos² β / r² + 1/16 (ranges given, 1 mm floor).
    iw = gn.FitOptions(max_iterations=0, incidence_weights=True)
    wi = gn.fit(field, sensor, pose, iw, ranges=r)
    rot = transform_points(np.array([0.0, 0.0, 0.7]), sensor)
    c2 = ((nrm * rot).sum(axis=1) / r) ** 2
    ui = u / (c2 + 1.0 / 16)
    Hw = (J * ui[:, None]).T @ J
    assert np.allclose(wi.information, Hw, rtol=1e-6, atol=1e-9)
    cw = np.maximum(c2, 1.0 / 16)
    assert np.allclose(wi.crlb_information, (Jm / cw[matched, None]).T @ Jm / var, rtol=1e-6)


def test_a_reflector_post_is_a_circle() -> None:
    """Bugs caught: the post's residual not |p − c| − radius, its normal not from the centre,
    its heading derivative. A post of 4 cm at (5, 3.5), points 1-4 cm around it."""
    room = parse_room({"format": "roompose.room/1", "name": "post",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]],
                       "landmarks": [{"id": "R", "kind": "reflector", "x": 5.0, "y": 3.5}]})
    field = build_field(room, res=0.01, reflector_radius=0.04)
    assert field.n_circles == 1
    rng = np.random.default_rng(33)
    a = rng.uniform(-math.pi, math.pi, 60)
    rad = 0.04 + rng.uniform(-0.01, 0.03, 60)
    world = np.column_stack([5.0 + rad * np.cos(a), 3.5 + rad * np.sin(a)])
    pose = np.array([3.0, 2.0, 0.4])
    sensor = transform_points(np.array([-3.0 * math.cos(0.4) - 2.0 * math.sin(0.4),
                                        3.0 * math.sin(0.4) - 2.0 * math.cos(0.4), -0.4]), world)
    res = gn.fit(field, sensor, pose, gn.FitOptions(max_iterations=0))
    e = rad - 0.04
    nrm = np.column_stack([np.cos(a), np.sin(a)])
    rot = transform_points(np.array([0.0, 0.0, 0.4]), sensor)
    J = np.column_stack([nrm, nrm[:, 1] * rot[:, 0] - nrm[:, 0] * rot[:, 1]])
    u = np.maximum(0.0, 1.0 - (e / 0.06) ** 2) ** 2
    assert np.array_equal(res.matched, np.abs(e) < 0.05)
    assert res.rms == pytest.approx(math.sqrt(float((e[np.abs(e) < 0.05] ** 2).mean())), rel=1e-6)
    assert np.allclose(res.information, (J * u[:, None]).T @ J, rtol=1e-5, atol=1e-9)


def test_the_twist_covariance_from_the_whole_scan_is_the_closed_form_information() -> None:
    """Bugs caught (``_twist_information``, used when the joint fit never gets to a full
    pass): the points not de-skewed with the twist, the Tukey scale, the twist rows (the beam
    time times the normal in the sensor frame, Rᵀn, and times d e / d θ), the weights, the
    twist prior's diagonal or the pose prior's σ² scaling replaced, dropped or negated. No
    iteration is allowed, so the information is taken at the start pose and twist. Oracle:
    each point moved by the constant body twist in closed form, its wall's residual and the
    heading derivative by central differences."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(36)
    world, nrm, d = _wall_points(rng, 1200, 0.05)  # over 600 points: the fit subsamples
    pose = np.array([4.0, 3.0, 0.7])
    sensor = transform_points(np.array([-4.0 * math.cos(0.7) - 3.0 * math.sin(0.7),
                                        4.0 * math.sin(0.7) - 3.0 * math.cos(0.7), -0.7]), world)
    t = np.linspace(0.0, 0.125, len(sensor))
    xi = np.array([0.2, -0.1, 0.3])  # m/s, m/s, rad/s
    info = np.diag([400.0, 900.0, 2500.0])
    prior = (pose + np.array([0.01, -0.02, 0.003]), info)
    opt = gn.FitOptions()
    _, xi_out, tcov = gn.fit_with_twist(field, sensor, t, pose, xi, opt, scale_start=0.3,
                                        twist_sigma=(2.0, 1.5), iterations=0, prior=prior)
    assert np.array_equal(xi_out, xi)
    # exp(t ξ) ⊕ p: turned by ω t, moved along the arc.
    th = xi[2] * t
    arc = np.column_stack([(xi[0] * np.sin(th) + xi[1] * (np.cos(th) - 1.0)) / xi[2],
                           (xi[0] * (1.0 - np.cos(th)) + xi[1] * np.sin(th)) / xi[2]])
    q = np.column_stack([np.cos(th) * sensor[:, 0] - np.sin(th) * sensor[:, 1],
                         np.sin(th) * sensor[:, 0] + np.cos(th) * sensor[:, 1]]) + arc
    e, J = _closed_form(transform_points(pose, q), nrm, d, pose, q)
    c, s = math.cos(0.7), math.sin(0.7)
    n_sensor = np.column_stack([c * nrm[:, 0] + s * nrm[:, 1], c * nrm[:, 1] - s * nrm[:, 0]])
    rows = np.column_stack([J, t[:, None] * n_sensor, t * J[:, 2]])
    u = np.maximum(0.0, 1.0 - (e / 0.3) ** 2) ** 2
    H = (rows * u[:, None]).T @ rows
    var = opt.sigma_range**2
    H[3:, 3:] += np.diag([var / 2.0**2, var / 2.0**2, var / 1.5**2])
    H[0:3, 0:3] += info * var
    assert np.allclose(tcov, np.linalg.inv(H)[3:, 3:] * var, rtol=1e-6, atol=0.0)


def test_points_off_the_grid_at_the_final_pass_are_dropped_and_count_unmatched() -> None:
    """Bugs caught (``_final_pass``): the grid check not made at the final pass (points off
    the grid read clipped cells instead of being dropped), the points kept with the
    iterations' 1 m margin instead of none, the mask not of the points kept. No iteration is
    allowed, so the final pass is the first at the start pose."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    field = build_field(room, res=0.02)
    w = field.shape[1]
    x0 = field.origin[0]
    x1 = x0 + w * field.res
    rng = np.random.default_rng(37)
    on_wall = np.column_stack([rng.uniform(1.0, 9.0, 50), np.full(50, 7.0) + rng.normal(0.0, 0.003, 50)])
    near_border = np.column_stack([np.full(10, x0 + 0.5), rng.uniform(1.0, 6.0, 10)])  # 0.5 m in
    beyond = np.column_stack([np.full(7, x1 + 0.5), rng.uniform(1.0, 6.0, 7)])  # off the grid
    world = np.vstack([on_wall, near_border, beyond])
    pose = np.array([5.0, 3.5, 0.0])
    sensor = world - pose[:2]
    res = gn.fit(field, sensor, pose, gn.FitOptions(max_iterations=0))
    assert res.n_points == 67 and res.matched.shape == (60,)
    assert res.matched[:50].all() and not res.matched[50:].any()
    assert res.n_matched == 50 and res.matched_ratio == 50 / 67


@pytest.mark.parametrize("side", ["left", "bottom", "right", "top", "none"])
def test_the_grid_check_is_made_when_the_scan_can_reach_past_any_one_side(side: str) -> None:
    """Bug caught (``_needs_check``): a side's test joined to another's with ``and``, so a scan
    reaching past that side alone skips the per-pass grid check and its far points read
    clipped cells of the other side of the grid as if they were walls. Oracle: the distances
    from the pose to the grid's four sides, the reach just past the nearest one only."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    field = build_field(room, res=0.02)
    hh, ww = field.shape
    width, height = ww * field.res, hh * field.res
    # The pose 1 m from the side under test (centred on the other axis), 2 m or more from the others.
    cx, cy = field.origin[0] + width / 2, field.origin[1] + height / 2
    x, y = {"left": (field.origin[0] + 1.0, cy), "right": (field.origin[0] + width - 1.0, cy),
            "bottom": (cx, field.origin[1] + 1.0), "top": (cx, field.origin[1] + height - 1.0),
            "none": (cx, cy)}[side]
    sides = [x - field.origin[0], y - field.origin[1], field.origin[0] + width - x,
             field.origin[1] + height - y]
    assert sorted(sides)[1] >= 2.0  # only one side within reach
    lim = 0.1
    ranges = np.array([0.5, 1.0 - lim + 0.05]) if side != "none" else np.array([0.5, 1.0])
    assert gn._needs_check(field, np.array([x, y, 0.3]), ranges, lim) is (side != "none")


def test_a_tight_twist_prior_holds_the_joint_fit_at_the_prior() -> None:
    """Bug caught (``_twist_step``): the twist prior's information subtracted from H instead of
    added, so a caller's trusted motion (a tight ``twist_sigma`` around ``twist_prior``, e.g.
    the odometry's) pushes the fit's twist away from it (to about −prior) instead of holding
    it there. The scan here shows no motion at all; with σ = 1 mm/s and 1 mrad/s the prior
    outweighs the scan's own evidence, so the twist must stay within 5 σ of the prior
    (measured: within 3.3 mrad/s, 1.5 and 0.7 mm/s)."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    field = build_field(room, res=0.02)
    world, _, _ = _wall_points(np.random.default_rng(36), 1200, 0.0)
    pose = np.array([4.0, 3.0, 0.7])
    c, s = math.cos(0.7), math.sin(0.7)
    sensor = transform_points(np.array([-4.0 * c - 3.0 * s, 4.0 * s - 3.0 * c, -0.7]), world)
    t = np.linspace(0.0, 0.125, len(sensor))
    xi0 = np.array([0.2, -0.1, 0.3])
    sigma = 1e-3
    _, xi, tcov = gn.fit_with_twist(field, sensor, t, pose + np.array([0.02, -0.01, 0.005]),
                                    options=gn.FitOptions(), twist_sigma=(sigma, sigma),
                                    twist_prior=xi0)
    assert np.all(np.abs(xi - xi0) < 5 * sigma)
    assert np.all(np.sqrt(np.diag(tcov)) <= sigma)
