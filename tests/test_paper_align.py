"""The paper's optimisers (core.align.paper): brute force, Monte Carlo, SGD; field and profiles;
their sampling, fields and bookkeeping against closed forms and brute force (issue 18: written
against ``make mutate``'s survivors)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.helpers import paper as H
from tests.helpers.localize import HALL_TRUTH, box_hall, hall_points

from roompose.core.align import paper as A
from roompose.core.geom import transform_points
from roompose.core.room import Room, parse_room
from roompose.core.scanpoints import scan_to_points
from roompose.core.types import FloatArray

# The paper's 64³ grid over ±16 cm / ±3.2° has the same step as this 32³ grid over half the
# span; the smaller one keeps the test quick.
BF = {"steps": (32, 32, 32), "span": (0.08, 0.08, math.radians(1.6))}
START = np.array([0.03, -0.025, math.radians(0.8)])  # a typical geometric-pose error


@pytest.fixture(scope="module")
def field() -> A.ReferenceField:
    pts, nrm = A.sample_segments(H.paper_room().segments(), 0.01)
    return A.build_field(pts, nrm)


def _run(field: A.ReferenceField, method: str, n: int, seed: int) -> tuple[np.ndarray, list[A.AlignResult]]:
    errs, results = [], []
    for f in H.static_frames(n, seed=seed):
        truth = f.truth_start.as_array()
        pts = scan_to_points(f.scan).xy
        if method == "bruteforce":
            r = A.bruteforce(field, pts, truth + START, **BF)  # type: ignore[arg-type]
        elif method == "montecarlo":
            r = A.montecarlo(field, pts, truth + START, seed=seed)
        else:
            r = A.sgd(field, pts, truth + START, seed=seed)
        errs.append(np.abs(H.pose_error(r.pose, truth)))
        results.append(r)
    return np.array(errs), results


@pytest.mark.parametrize(("method", "limit_xy", "limit_theta"), [
    ("bruteforce", 0.002, math.radians(0.03)),
    ("montecarlo", 0.006, math.radians(0.08)),
    ("sgd", 0.002, math.radians(0.03)),
])
def test_mean_error_over_static_poses(field: A.ReferenceField, method: str, limit_xy: float,
                                      limit_theta: float) -> None:
    errs, results = _run(field, method, 10, seed=41)
    mean = errs.mean(axis=0)
    assert mean[0] < limit_xy and mean[1] < limit_xy, mean
    assert mean[2] < limit_theta, mean
    for r in results:
        assert r.inlier_ratio > 0.9
        assert r.error < 0.02  # ~ the 12 mm range noise
        w = np.linalg.eigvalsh(r.covariance)
        assert (w > 0).all()
        # The reported uncertainty is millimetres, like the paper's profiles.
        assert 1e-4 < math.sqrt(r.covariance[0, 0]) < 0.01


def test_profiles_have_their_minimum_at_the_pose(field: A.ReferenceField) -> None:
    _, results = _run(field, "bruteforce", 3, seed=42)
    for r in results:
        for name in ("x", "y", "theta"):
            offs, err = r.profiles[name]
            assert len(offs) == len(err) == 21
            k = int(np.argmin(err))
            assert abs(k - 10) <= 1, (name, err)
            # A bowl: the ends are clearly worse than the middle.
            assert err[0] > err[10] and err[-1] > err[10]
        assert r.surface is not None and r.surface.shape == BF["steps"]
        assert r.evaluations >= 32**3


def test_bruteforce_flags_an_optimum_on_the_grid_edge(field: A.ReferenceField) -> None:
    f = H.static_frames(1, seed=43)[0]
    truth = f.truth_start.as_array()
    pts = scan_to_points(f.scan).xy
    r = A.bruteforce(field, pts, truth + np.array([0.3, 0.0, 0.0]), steps=(8, 8, 8),
                     span=(0.1, 0.1, 0.01))
    assert r.at_edge


def test_field_residual_is_the_point_to_line_distance(field: A.ReferenceField) -> None:
    rng = np.random.default_rng(7)
    # Points near the left wall x = -5.35, away from corners and the marker.
    p = np.column_stack([-5.35 + rng.uniform(-0.1, 0.1, 200), rng.uniform(-3.5, 3.5, 200)])
    np.testing.assert_allclose(field.lookup(p), np.abs(p[:, 0] + 5.35), atol=2e-5)
    # Far from every wall the residual is (about) the distance, so it saturates the cap.
    assert (field.lookup(np.array([[0.0, 0.0]])) > 3.0).all()


def test_truncation_ignores_returns_that_are_not_the_room(field: A.ReferenceField) -> None:
    f = H.static_frames(1, seed=44)[0]
    truth = f.truth_start.as_array()
    pts = scan_to_points(f.scan).xy
    # A third of the points replaced by clutter half a metre in front of the sensor.
    rng = np.random.default_rng(8)
    clutter = pts.copy()
    k = rng.choice(len(pts), len(pts) // 3, replace=False)
    clutter[k] *= 0.5 / np.hypot(clutter[k, 0], clutter[k, 1])[:, None]
    r = A.sgd(field, clutter, truth + START)
    assert np.hypot(*H.pose_error(r.pose, truth)[:2]) < 0.005
    assert 0.55 < r.inlier_ratio < 0.75


TRUTH = HALL_TRUTH


@pytest.fixture(scope="module")
def rect() -> Room:
    return box_hall()


@pytest.fixture(scope="module")
def points(rect: Room) -> FloatArray:
    return hall_points(rect)


# --------------------------------------------------------------------------------------------
# paper: Monte Carlo over the brute-force grid.


@pytest.fixture(scope="module")
def ref(rect: Room) -> A.ReferenceField:
    pts, nrm = A.sample_segments(rect.segments(), 0.01)
    return A.build_field(pts, nrm)


def _grid(center: FloatArray, steps: tuple[int, int, int], span: tuple[float, float, float]) -> set[tuple[float, float, float]]:
    """Every pose of the brute-force grid, written out axis by axis."""
    out = set()
    for i in range(steps[0]):
        for j in range(steps[1]):
            for m in range(steps[2]):
                out.add((round(center[0] - span[0] + 2 * span[0] * i / (steps[0] - 1), 9),
                         round(center[1] - span[1] + 2 * span[1] * j / (steps[1] - 1), 9),
                         round(center[2] - span[2] + 2 * span[2] * m / (steps[2] - 1), 9)))
    return out


def test_montecarlo_samples_the_grid_without_repeats_and_keeps_the_centre(
        ref: A.ReferenceField, points: FloatArray) -> None:
    """Bugs caught: samples drawn with replacement or more than the grid holds, off the grid's
    axes, the centre not among them (or not first), the surface's errors not the samples'
    (their root mean truncated squared residual), the evaluation count, the method's name, the
    seed not used. Oracle: the grid written out by hand, the residuals of each sample through
    the field's float64 ``lookup``, and the simulated pose."""
    center = TRUTH + np.array([0.01, -0.008, 0.004])
    steps, span = (3, 4, 5), (0.03, 0.03, 0.012)
    grid = _grid(center, steps, span)
    # More samples than the grid holds: the whole grid once, and the centre.
    r = A.montecarlo(ref, points, center, samples=100, steps=steps, span=span, max_points=500)
    assert r.method == "montecarlo" and r.at_edge is False
    surf = r.surface
    assert surf is not None and surf.shape == (61, 4)
    assert np.array_equal(surf[0, :3], center)
    rest = {tuple(round(float(v), 9) for v in row[:3]) for row in surf[1:]}
    assert rest == grid
    sub = A.subsample(points, 500)
    for row in surf[::7]:
        world = transform_points(row[:3], sub)
        want = math.sqrt(float(np.minimum(ref.lookup(world) ** 2, 0.05**2).mean()))
        assert row[3] == pytest.approx(want, abs=2e-6)
    # 61 samples, 27 per refinement round (at least one), the 63 of the profiles.
    rounds = (r.evaluations - 61 - 63) / 27
    assert rounds == int(rounds) and 1 <= rounds <= 4
    # A subset: distinct grid poses, as many as asked.
    s = A.montecarlo(ref, points, center, samples=20, steps=steps, span=span, seed=3)
    assert s.surface is not None and s.surface.shape == (21, 4)
    picked = [tuple(round(float(v), 9) for v in row[:3]) for row in s.surface[1:]]
    assert len(set(picked)) == 20 and set(picked) <= grid
    other = A.montecarlo(ref, points, center, samples=20, steps=steps, span=span, seed=4)
    assert other.surface is not None
    assert {tuple(round(float(v), 9) for v in row[:3]) for row in other.surface[1:]} != set(picked)
    again = A.montecarlo(ref, points, center, samples=20, steps=steps, span=span, seed=3)
    assert again.surface is not None and np.array_equal(again.surface, s.surface)
    # Refined from the best sample to the simulated pose (5 mm range noise).
    assert math.hypot(*(r.pose[:2] - TRUTH[:2])) < 0.002
    assert abs(math.remainder(float(r.pose[2] - TRUTH[2]), 2 * math.pi)) < math.radians(0.05)


def test_montecarlo_defaults_are_4096_samples_of_192_points_seeded_0(
        ref: A.ReferenceField, points: FloatArray) -> None:
    """Bugs caught: another default sample count, point count or seed. Oracle: the errors of
    the samples through the field's float64 ``lookup`` on every 192nd-spaced point."""
    center = TRUTH + np.array([0.01, -0.008, 0.004])
    r = A.montecarlo(ref, points, center)
    assert r.surface is not None and r.surface.shape == (4097, 4)
    seeded = A.montecarlo(ref, points, center, seed=0)
    assert seeded.surface is not None and np.array_equal(r.surface, seeded.surface)
    sub = points[np.linspace(0, len(points) - 1, 192).round().astype(np.int64)]
    for row in r.surface[::512]:
        want = math.sqrt(float(np.minimum(ref.lookup(transform_points(row[:3], sub)) ** 2, 0.05**2).mean()))
        assert row[3] == pytest.approx(want, abs=2e-6)


# --------------------------------------------------------------------------------------------
# paper: the reference field, its sampling and the optimisers' bookkeeping.


def test_segments_are_sampled_at_their_spacing_with_exact_normals() -> None:
    """Bugs caught: the sample count (⌈length / spacing⌉, at least 1), the samples not at the
    centres of equal parts, the normal not the direction turned left, a zero-length segment
    kept, the empty case's shapes."""
    seg = np.array([[0.0, 0.0, 1.0, 0.0], [2.0, 2.0, 2.0, 2.0], [3.0, 1.0, 3.0, 1.25]])
    pts, nrm = A.sample_segments(seg, 0.3)
    # 1 m at 0.3 m: 4 parts of 0.25 m; the point: none; 0.25 m at 0.3 m: 1 part.
    want = np.array([[0.125, 0.0], [0.375, 0.0], [0.625, 0.0], [0.875, 0.0], [3.0, 1.125]])
    assert np.allclose(pts, want, atol=1e-15)
    assert np.allclose(nrm, [[0.0, 1.0]] * 4 + [[-1.0, 0.0]], atol=1e-15)
    e_pts, e_nrm = A.sample_segments(np.zeros((0, 4)))
    assert e_pts.shape == (0, 2) and e_nrm.shape == (0, 2)
    dflt, _ = A.sample_segments(np.array([[0.0, 0.0, 0.1, 0.0]]))  # 1 cm by default
    assert len(dflt) == 10


def test_the_reference_field_holds_each_cells_tangent_line() -> None:
    """Bugs caught: a cell's line not its nearest reference cell's (normal, offset), the far
    cells' limit (0.15 m) or their distance, the outside value (10 m), ``lines``' has-line
    mask, the grid's origin, cell size or shape (the bounds plus the 1 m margin, coarsened to
    ``max_cells``). Oracle: distances to the bare hall's walls in closed form."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    pts, nrm = A.sample_segments(room.segments(), 0.01)
    f = A.build_field(pts, nrm)
    assert f.res == 0.02 and f.origin == pytest.approx((-1.0, -1.0), abs=1e-9)
    assert f.shape == (math.ceil(9.0 / 0.02) + 1, math.ceil(12.0 / 0.02) + 1)
    rng = np.random.default_rng(35)
    # Near the walls (within 0.1 m, 1 m from the corners): the exact distance to the wall line.
    x = rng.uniform(1.0, 9.0, 200)
    off = rng.uniform(-0.1, 0.1, 200)
    near = np.column_stack([x, 7.0 + off])
    assert np.allclose(f.lookup(near), np.abs(off), atol=2e-5)
    side = np.column_stack([10.0 + off, rng.uniform(1.0, 6.0, 200)])
    assert np.allclose(f.lookup(side), np.abs(off), atol=2e-5)
    n_, c_, has = f.lines(near)
    assert has.all() and np.allclose(np.abs(n_[:, 1]), 1.0) and np.allclose(np.abs(c_), 7.0, atol=1e-4)
    # Far from every wall (the middle of the hall, 3 m from the nearest): the distance to the
    # nearest reference point, and no line.
    mid = np.array([[5.0, 3.5], [4.0, 3.0]])
    assert np.allclose(f.lookup(mid), [3.5, 3.0], atol=0.03)
    assert not f.lines(mid)[2].any()
    # Just within and beyond 0.15 m of a wall: a line, then none.
    edge = np.array([[5.0, 6.88], [5.0, 6.8]])
    assert f.lines(edge)[2].tolist() == [True, False]
    # Off the grid: 10 m, no line.
    out = np.array([[-1.5, 3.0], [5.0, 8.5], [11.5, 3.0], [5.0, -1.5]])
    assert np.array_equal(f.lookup(out), np.full(4, 10.0))
    assert not f.lines(out)[2].any()
    # Coarsened to the cell budget: √(12 m × 9 m / 10 000) = 0.104 m cells.
    small = A.build_field(pts, nrm, max_cells=10_000)
    assert small.res == pytest.approx(math.sqrt(108.0 / 10_000))
    assert small.shape == (math.ceil(9.0 / small.res) + 1, math.ceil(12.0 / small.res) + 1)
    # Given bounds instead of the points' extent.
    b = A.build_field(pts, nrm, bounds=(-2.0, -2.0, 12.0, 9.0), margin=0.5, res=0.05)
    assert b.origin == pytest.approx((-2.5, -2.5)) and b.shape == (math.ceil(12.0 / 0.05) + 1, 301)
    with pytest.raises(ValueError, match="at least one point"):
        A.build_field(np.zeros((0, 2)))


def test_estimated_normals_are_perpendicular_to_their_wall() -> None:
    """Bugs caught: the moments' window, centring or sums, the scatter's normal. Oracle: the
    walls' directions."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    pts, want = A.sample_segments(room.segments(), 0.01)
    f = A.build_field(pts)  # normals estimated
    away = (np.minimum(np.abs(pts[:, 0] - 0.0), np.abs(pts[:, 0] - 10.0)) > 0.2) | \
        (np.minimum(np.abs(pts[:, 1] - 0.0), np.abs(pts[:, 1] - 7.0)) > 0.2)
    dots = np.abs((f.normals * want).sum(axis=1))
    assert np.all(dots[away] > 1.0 - 1e-9)
    got = A.estimate_normals(pts, 0.02, f.origin, f.shape)
    assert np.all(np.abs((got * want).sum(axis=1))[away] > 1.0 - 1e-9)
    near = np.column_stack([np.linspace(1.0, 9.0, 50), np.full(50, 7.03)])
    assert np.allclose(f.lookup(near), 0.03, atol=2e-5)


def test_gauss_newton_converges_to_the_simulated_pose_and_refuses_too_few(
        ref: A.ReferenceField, points: FloatArray) -> None:
    """Bugs caught: the point-to-line step (its Jacobian, the caps' schedule), the stop, the
    returned RMS and inlier share; fewer than 3 points or 6 inliers not refused."""
    start = TRUTH + np.array([0.06, -0.05, 0.02])
    pose, rms, ratio = A.gauss_newton(ref, points, start)
    assert math.hypot(*(pose[:2] - TRUTH[:2])) < 0.002
    assert abs(math.remainder(float(pose[2] - TRUTH[2]), 2 * math.pi)) < math.radians(0.05)
    # 5 mm range noise: the RMS of the inliers is about it; nearly all are inliers.
    w = transform_points(pose, points)
    r = ref.lookup(w)
    inl = r < 0.05
    assert ratio == pytest.approx(inl.mean(), abs=0.01) and ratio > 0.97
    assert rms == pytest.approx(math.sqrt(float((r[inl] ** 2).mean())), rel=0.05)
    assert 0.003 < rms < 0.007
    p2, rms2, ratio2 = A.gauss_newton(ref, points[:2], start)
    assert np.array_equal(p2, start) and rms2 == math.inf and ratio2 == 0.0
    # Five points on a wall: too few inliers.
    five = points[:5]
    p5, rms5, ratio5 = A.gauss_newton(ref, five, TRUTH)
    assert rms5 == math.inf and ratio5 == pytest.approx(1.0) and np.array_equal(p5, TRUTH)


def test_sgd_of_no_points_and_bruteforce_bookkeeping(ref: A.ReferenceField, points: FloatArray) -> None:
    """Bugs caught: the empty SGD's record (its cap, evaluations, method), the brute force's
    evaluation count, surface (the grid's errors, or none) and centre sample. Oracle: the grid
    errors through the field's float64 ``lookup``."""
    empty = A.sgd(ref, np.zeros((0, 2)), TRUTH)
    # No steps: the Hessian's 27 evaluations and the profiles' 63; no inliers, so the
    # covariance is the fallback diag(1 cm², 1 cm², 0.001 rad²) and the error the cap.
    assert empty.method == "sgd" and empty.evaluations == 90 and empty.surface is None
    assert empty.error == pytest.approx(0.05) and empty.inlier_ratio == 0.0
    assert np.array_equal(empty.covariance, np.diag([1e-2, 1e-2, 1e-3]))
    assert np.array_equal(empty.pose, TRUTH)
    steps, span = (5, 5, 5), (0.02, 0.02, 0.008)
    center = TRUTH + np.array([0.004, -0.003, 0.001])
    bf = A.bruteforce(ref, points, center, steps=steps, span=span, max_points=300)
    assert bf.method == "bruteforce" and bf.surface is not None and bf.surface.shape == steps
    rounds = (bf.evaluations - 125 - 63) / 27
    assert rounds == int(rounds) and 1 <= rounds <= 4
    sub = A.subsample(points, 300)
    for i, j, m in ((2, 2, 2), (0, 4, 1), (4, 0, 3)):
        p = center + np.array([-0.02 + 0.01 * i, -0.02 + 0.01 * j, -0.008 + 0.004 * m])
        want = math.sqrt(float(np.minimum(ref.lookup(transform_points(p, sub)) ** 2, 0.0025).mean()))
        assert bf.surface[i, j, m] == pytest.approx(want, abs=2e-6)
    assert A.bruteforce(ref, points, center, steps=steps, span=span, keep_surface=False).surface is None
    assert math.hypot(*(bf.pose[:2] - TRUTH[:2])) < 0.002


def test_bruteforce_defaults_and_the_edge_of_each_axis(ref: A.ReferenceField, points: FloatArray) -> None:
    """Bugs caught: the default cap (5 cm) or point count (192), ``at_edge`` taken from another
    axis's step count or one step in from the edge, or needing two axes on their edges.
    Oracles: the grid errors through the field's float64 ``lookup``; the simulated pose beyond
    one face of the grid at a time."""
    steps, span = (5, 7, 9), (0.02, 0.03, 0.008)
    inside = A.bruteforce(ref, points, TRUTH + np.array([0.004, -0.005, 0.001]), steps=steps, span=span)
    assert inside.at_edge is False and inside.surface is not None
    sub = points[np.linspace(0, len(points) - 1, 192).round().astype(np.int64)]
    for i, j, m in ((2, 3, 4), (0, 6, 8), (4, 0, 1)):
        p = TRUTH + np.array([0.004, -0.005, 0.001]) + np.array(
            [-0.02 + 0.01 * i, -0.03 + 0.01 * j, -0.008 + 0.002 * m])
        want = math.sqrt(float(np.minimum(ref.lookup(transform_points(p, sub)) ** 2, 0.05**2).mean()))
        assert inside.surface[i, j, m] == pytest.approx(want, abs=2e-6)
    # The truth beyond one face at a time (by 2 cm or 0.004 rad): the best on that axis's edge
    # only, at either end.
    for shift in ((-0.04, 0.0, 0.0), (0.04, 0.0, 0.0), (0.0, 0.05, 0.0), (0.0, -0.05, 0.0),
                  (0.0, 0.0, -0.012), (0.0, 0.0, 0.012)):
        r = A.bruteforce(ref, points, TRUTH + np.array(shift), steps=steps, span=span)
        assert r.at_edge is True, shift
        assert r.surface is not None
        k = np.unravel_index(int(np.argmin(r.surface)), steps)
        on_edge = [int(k[a]) in (0, steps[a] - 1) for a in range(3)]
        assert on_edge == [s != 0.0 for s in shift]


def test_grid_steps_are_the_span_over_the_intervals() -> None:
    """Bugs caught: the refinement's stencil step not 2 × span / (steps − 1), or not the whole
    span for a single interval."""
    got = A._grid_step((5, 7, 2), (0.02, 0.03, 0.008))
    assert np.allclose(got, [0.01, 0.01, 0.016], rtol=1e-15, atol=0.0)
    assert np.allclose(A._grid_step((1, 3, 2), (0.5, 0.5, 0.25)), [1.0, 0.5, 0.5], rtol=1e-15, atol=0.0)


def test_one_sgd_step_is_the_preconditioned_mean_gradient(ref: A.ReferenceField) -> None:
    """Bugs caught (``_sgd_step``): the heading derivative n · (−(y − t_y), x − t_x), the
    gradient's mean, the diagonal preconditioner (the mean squared Jacobian, floored at 1e-9
    and 1e-3), the step's sign or rate, fewer than 3 usable points refused (3 are enough).
    Oracle: residuals to the hall's walls in closed form (the points are far from its box)."""
    f = ref
    # World points 1-3 cm in front of the top wall (y = 7) and the right wall (x = 10).
    world = np.array([[2.0, 6.99], [4.0, 6.98], [6.0, 6.97], [9.99, 2.0], [9.98, 4.0]])
    pose = np.array([5.0, 3.5, 0.2])
    c, s = math.cos(0.2), math.sin(0.2)
    d = world - pose[:2]
    sensor = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    n = np.array([[0.0, 1.0]] * 3 + [[1.0, 0.0]] * 2)
    r = np.array([-0.01, -0.02, -0.03, -0.01, -0.02])
    # Rotation: jt = n · (−(y − t_y), x − t_x).
    jt = n[:, 0] * (-(world[:, 1] - 3.5)) + n[:, 1] * (world[:, 0] - 5.0)
    p = pose.copy()
    got = A._sgd_step(f, sensor, p, True, 0.5, 0.05)
    assert got == pytest.approx(abs(r.mean()), abs=1e-5)
    assert p[2] == pytest.approx(0.2 - 0.5 * (r * jt).mean() / (jt * jt).mean(), abs=1e-6)
    assert p[0] == 5.0 and p[1] == 3.5
    # Space: per axis, the mean of r·n over the mean of n² (0.6 and 0.4 here).
    p = pose.copy()
    A._sgd_step(f, sensor, p, False, 0.5, 0.05)
    assert p[0] == pytest.approx(5.0 - 0.5 * (r * n[:, 0]).mean() / 0.4, abs=1e-6)
    assert p[1] == pytest.approx(3.5 - 0.5 * (r * n[:, 1]).mean() / 0.6, abs=1e-6)
    assert p[2] == 0.2
    # Only the top wall: no x information, the floor 1e-3 keeps the x step finite (and zero).
    p = pose.copy()
    A._sgd_step(f, sensor[:3], p, False, 0.5, 0.05)
    assert p[0] == pytest.approx(5.0, abs=1e-12)
    assert p[1] == pytest.approx(3.5 - 0.5 * r[:3].mean(), abs=1e-6)
    # Three usable points are enough, two are not (nor points beyond the cap).
    assert A._sgd_step(f, sensor[:2], pose.copy(), True, 0.5, 0.05) is None
    assert A._sgd_step(f, sensor[:3], pose.copy(), True, 0.5, 0.015) is None


def test_sgd_defaults_are_three_rounds_of_40_and_60_steps_seeded_0(
        ref: A.ReferenceField, points: FloatArray) -> None:
    """Bugs caught: another default batch, step count, round count, rate or seed; an
    unseeded generator; the evaluation count; the caps not shrinking from 0.3 m to 5 cm over
    the rounds; a single round run twice; an integer start pose rounded."""
    start = TRUTH + np.array([0.02, -0.015, 0.004])
    r = A.sgd(ref, points, start)
    # 3 × (40 + 60) minibatches, the Hessian's 27 and the profiles' 63 evaluations.
    assert r.evaluations == 3 * 100 + 27 + 63
    assert r.method == "sgd"
    explicit = A.sgd(ref, points, start, batch=64, iters_rotation=40, iters_space=60, rounds=3, lr=0.7,
                     caps=(0.3, 0.05), seed=0)
    assert r.surface is not None and explicit.surface is not None
    assert np.array_equal(r.surface, explicit.surface) and np.array_equal(r.pose, explicit.pose)
    assert math.hypot(*(r.pose[:2] - TRUTH[:2])) < 0.002
    # The caps shrink geometrically: from 6 cm off, a run at 5 cm throughout goes another way.
    far = TRUTH + np.array([0.06, -0.04, 0.01])
    shrinking = A.sgd(ref, points, far)
    flat = A.sgd(ref, points, far, caps=(0.05, 0.05))
    assert flat.surface is not None and shrinking.surface is not None
    assert not np.array_equal(flat.surface, shrinking.surface)
    one = A.sgd(ref, points, start, rounds=1)
    assert one.evaluations == 100 + 90
    assert A.sgd(ref, points, start, rounds=0).evaluations == 100 + 90
    # An integer start is a float pose.
    whole = A.sgd(ref, points, np.array([3, 2, 0]), rounds=1)
    floats = A.sgd(ref, points, np.array([3.0, 2.0, 0.0]), rounds=1)
    assert np.array_equal(whole.pose, floats.pose)


def test_lines_read_the_border_cells_and_nothing_beyond(ref: A.ReferenceField) -> None:
    """Bugs caught (``ReferenceField.lines``): the grid's first or last row or column taken as
    outside, the cell past the last one read as inside, an outside point reading another cell
    than the first, normals of three columns. Oracle: the table's own rows for the cells the
    points fall in, by hand."""
    h, w = ref.shape
    ox, oy = ref.origin
    res = ref.res
    mid_x, mid_y = ox + (w // 2 + 0.5) * res, oy + (h // 2 + 0.5) * res
    pts = np.array([[ox + 0.5 * res, mid_y],            # first column
                    [ox + (w - 0.5) * res, mid_y],      # last column
                    [mid_x, oy + 0.5 * res],            # first row
                    [mid_x, oy + (h - 0.5) * res],      # last row
                    [ox + (w + 0.5) * res, mid_y],      # one past the last column
                    [mid_x, oy + (h + 0.5) * res],      # one past the last row
                    [ox - 0.5 * res, mid_y]])           # before the first column
    cells = [(h // 2) * w, (h // 2) * w + w - 1, w // 2, (h - 1) * w + w // 2, 0, 0, 0]
    nrm, off, has = ref.lines(pts)
    assert nrm.shape == (7, 2)
    assert np.array_equal(off, ref.table[cells, 2].astype(np.float64))
    assert np.array_equal(nrm, ref.table[cells, :2].astype(np.float64))
    assert not has.any()  # the margin's cells are far from every wall: no line
    # The border cells are 1 m from the walls, the first (a corner's) 1.41 m, its neighbour
    # 1.40 m: reading the first or another cell instead shows.
    assert np.all(off[:4] == -1.0) and float(ref.table[0, 2]) == pytest.approx(-math.sqrt(2.0), abs=1e-6)
    assert float(ref.table[0, 2]) != float(ref.table[1, 2])


def test_a_pose_off_the_bowl_gets_the_default_covariance_not_a_negative_variance() -> None:
    """Bug caught (``_finish``): the covariance taken from the stencil Hessian's inverse when
    either the inverse exists *or* the Hessian is positive definite, instead of both. Where the
    error surface is not a bowl the inverse of an indefinite Hessian has a negative variance
    (NaN σ for every client), and with two negative eigenvalues its determinant is positive,
    so the inverse exists. Here the stencil straddles the cap: a pose 5 cm off two walls of a
    6 x 4 m box with the 5 cm cap (measured: Hessian eigenvalues −27, −9.0, 0.77), so the
    alignment falls back to its documented wide default. Oracle: the box's own walls."""
    xs, ys = np.arange(0.0, 6.0, 0.01), np.arange(0.0, 4.0, 0.01)
    walls = np.vstack([np.column_stack([xs, np.zeros_like(xs)]), np.column_stack([xs, np.full_like(xs, 4.0)]),
                       np.column_stack([np.zeros_like(ys), ys]), np.column_stack([np.full_like(ys, 6.0), ys])])
    field = A.build_field(walls, res=0.01)
    truth = np.array([2.5, 1.8, 0.0])
    pts = walls[np.random.default_rng(2).choice(len(walls), 600, replace=False)] - truth[:2]
    steps = np.array([0.005, 0.005, 0.001])
    pose = truth + np.array([0.0, 0.05, 0.0])
    _, hess, _ = A._quadratic_refine(field, pts, pose, steps, 0.05)
    eig = np.linalg.eigvalsh(hess)
    assert eig[1] < 0 < eig[2]
    r = A._finish(field, pts, pts, pose, steps, 0.05, "bruteforce", 0, None, refine=False)
    assert np.array_equal(r.covariance, np.diag([1e-2, 1e-2, 1e-3]))
