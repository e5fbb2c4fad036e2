"""The paper's alignment and its localizer on small hand-built inputs (issue 18: written
against the survivors of a fresh ``make mutate`` sample of ``core/``). Each test's oracle is a
closed form, the simulator's ground truth or the documented contract on an input small enough
to work out."""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from roompose.core import corners as corner_mod
from roompose.core.align import paper as A
from roompose.core.geom import solve_sym3
from roompose.core.paper_localizer import PaperLocalizer
from roompose.core.room import Room, parse_room
from roompose.core.types import FloatArray
from roompose.sim import SimFrame, StaticTrajectory, simulate_frames

# A 6 x 4 m box: a rectangle, so every frame has a twin placement turned by 180 degrees that
# fits the walls exactly as well. The marker landmark sits on its corner (0, 0); the twin
# puts that corner on (6, 4).
BOX = [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]]
TRUTH = np.array([2.2, 1.6, 0.3])


def _box(marker: bool) -> Room:
    doc = {"format": "roompose.room/1", "name": "box", "walls": [BOX],
           "landmarks": [{"id": "M1", "kind": "marker", "x": 0.0, "y": 0.0}] if marker else []}
    return parse_room(doc)


@cache
def _box_frame() -> SimFrame:
    return simulate_frames(_box(True), StaticTrajectory(np.array([TRUTH]), 1), 1, seed=7)[0]


def _world(pose: FloatArray, sensor: FloatArray) -> FloatArray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.column_stack([pose[0] + c * sensor[:, 0] - s * sensor[:, 1],
                            pose[1] + s * sensor[:, 0] + c * sensor[:, 1]])


def _sensor(pose: FloatArray, world: FloatArray) -> FloatArray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = world - pose[:2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


class _TrueMarkerLocalizer(PaperLocalizer):
    """A localizer whose classifier is perfect about the marker: the corner candidate lying
    (at the simulated pose) on the room's marker corner is labelled a marker corner. Drawn
    rooms have no trained model and the rule test never says "marker", so this stands in for
    a surveyed room's network."""

    def _labels(self, cands: corner_mod.Candidates) -> tuple[np.ndarray, bool]:
        labels, fallback = super()._labels(cands)
        w = _world(TRUTH, np.nan_to_num(cands.refined, nan=1e9))
        at = np.hypot(w[:, 0], w[:, 1]) < 0.1
        return np.where(at & (labels != corner_mod.NONE), corner_mod.MARKER, labels), fallback


# --------------------------------------------------------------------------------------------
# paper_localizer: what the frame's corners pass to the geometric pose, and its extras.


def test_a_classified_marker_corner_tells_a_symmetric_rooms_twins_apart() -> None:
    """Bug caught (``_update``): the corners classified as markers not passed to the geometric
    pose, so in a symmetric room with a marker the two placements are never told apart: a
    frame that *sees* the marker is lost with "no marker: symmetric placements cannot be told
    apart" (and ``marker_seen`` is never 1). Oracle: the simulator's pose; the box's 180-degree
    twin fits the walls exactly as well, only the marker corner at (0, 0) decides."""
    frame = _box_frame()
    loc = _TrueMarkerLocalizer(_box(True), "sgd")
    est = loc.update(frame.scan)
    assert est.reason is None and est.status == "tracking" and est.pose is not None
    assert est.extras["marker_seen"] == 1.0
    err = est.pose.as_array() - TRUTH
    assert math.hypot(err[0], err[1]) < 0.01 and abs(math.remainder(float(err[2]), 2 * math.pi)) < 0.005


def test_the_frames_corner_peaks_are_reported_in_the_extras() -> None:
    """Bug caught (``_update``): the number of curvature peaks left out of the estimate's
    extras, so a client cannot tell a frame whose corner detector found nothing from one whose
    classifier refused what it found. Oracle: the simulated frame's peaks, located by hand: the
    box's four corners (all accepted by the rule test; a plain drawn room, no marker) and one
    on the right wall at (6, 1.9) from the range noise, which the rule test refuses."""
    est = PaperLocalizer(_box(False), "sgd").update(_box_frame().scan)
    assert est.status == "tracking"
    assert est.extras["peaks"] == 5.0 and est.extras["corners"] == 4.0
    assert est.extras["rule_fallback"] == 0.0 and est.extras["marker_seen"] == 0.0


def _box_wall_points(per_wall: int) -> FloatArray:
    """World points on the box's four walls, ``per_wall`` each, at least 0.5 m from corners."""
    t = np.linspace(0.0, 1.0, per_wall)
    xs, ys = 0.5 + 5.0 * t, 0.5 + 3.0 * t
    return np.vstack([np.column_stack([xs, np.zeros(per_wall)]), np.column_stack([xs, np.full(per_wall, 4.0)]),
                      np.column_stack([np.zeros(per_wall), ys]), np.column_stack([np.full(per_wall, 6.0), ys])])


def test_a_polished_pose_fitting_only_half_the_points_does_not_replace_the_geometric_one() -> None:
    """Bug caught (``_guard``): a far polished pose taken over the geometric pose when exactly
    half the points fit it, though the guard trusts it only when *more* than half do: a frame
    half of whose returns are not the room (a crowd, a door open onto a hall) moves the search
    to wherever the other half happens to fit. Oracle: 100 points on the box's walls, 100 far
    outside its grid (never inliers); the start 12 cm off in x (beyond half the 16 cm span), so
    the polish returns to the walls: with 100 of 200 inliers the start stays, with 101 of 200
    the polished pose (the truth) replaces it."""
    loc = PaperLocalizer(_box(False), "sgd")
    start = TRUTH + np.array([0.12, 0.0, 0.0])
    outside = np.column_stack([np.full(100, -6.0), np.linspace(0.0, 4.0, 100)])
    half = _sensor(TRUTH, np.vstack([_box_wall_points(25), outside]))
    extras: dict[str, float] = {}
    assert np.array_equal(loc._guard(half, start, extras), start)
    assert "geometric_corrected" not in extras
    more = _sensor(TRUTH, np.vstack([_box_wall_points(25), [[3.0, 4.0]], outside[1:]]))
    got = loc._guard(more, start, extras)
    assert extras["geometric_corrected"] == 1.0
    assert np.allclose(got, TRUTH, atol=1e-6)


# --------------------------------------------------------------------------------------------
# paper: Gauss-Newton on a singular system, the refinement's step, SGD's covariance.


def test_gauss_newton_stops_with_its_pose_when_the_normal_equations_are_singular() -> None:
    """Bug caught (``gauss_newton``): on normal equations that are singular to rounding (the
    3 x 3 solver refuses them) the function returned nothing instead of the pose reached, its
    RMS and inlier share, so the survey's alignment or the localizer's polish crashed on the
    unpacking (the frame lost as an internal error). Oracle: 256 returns from one spot
    7.5 m along a diagonal wall from its point nearest the sensor (every cell holds the line
    x + y = 20), 2 mm off it: every Jacobian row is the same, and the solver refuses the
    system built from them (checked here), so the start comes back unchanged with the points'
    residual as RMS and all of them inliers."""
    s = math.sqrt(0.5)
    h = w = 300
    table = np.tile(np.array([s, s, s * 20.0], dtype=np.float32), (h * w, 1))
    ref = A.ReferenceField(table, (0.0, 0.0), 0.1, (h, w), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1))
    pts = np.tile(np.array([[17.5 + 0.002 * s, 2.5 + 0.002 * s]]), (256, 1))
    start = np.zeros(3)
    # The first iteration's system, as gauss_newton builds it (at the start the rotated
    # points are the points).
    jx = np.full(len(pts), float(np.float32(s)))
    jy = jx.copy()
    r = jx * pts[:, 0] + jy * pts[:, 1] - float(np.float32(s * 20.0))
    jt = jy * pts[:, 0] - jx * pts[:, 1]
    hess = (float(np.dot(jx, jx)) + 1e-6, float(np.dot(jx, jy)), float(np.dot(jx, jt)),
            float(np.dot(jy, jy)) + 1e-6, float(np.dot(jy, jt)), float(np.dot(jt, jt)) + 1e-6)
    assert solve_sym3(hess, (-float(np.dot(jx, r)), -float(np.dot(jy, r)), -float(np.dot(jt, r)))) is None
    pose, rms, ratio = A.gauss_newton(ref, pts, start)
    assert np.array_equal(pose, start)
    assert ratio == 1.0 and abs(rms - float(np.sqrt(np.mean(r * r)))) < 1e-12 and abs(rms - 0.002) < 1e-5


@cache
def _box_reference() -> A.ReferenceField:
    segs = np.array([[0, 0, 6, 0], [6, 0, 6, 4], [6, 4, 0, 4], [0, 4, 0, 0]], dtype=np.float64)
    p, n = A.sample_segments(segs)
    return A.build_field(p, n)


def test_the_refinements_newton_step_is_clipped_to_one_stencil_step_either_way() -> None:
    """Bug caught (``_quadratic_refine``): the Newton step of the fitted quadratic clipped to
    one stencil step in +x, +y, +theta but to two the other way, so a pose above the optimum
    jumps twice as far beyond the 3 x 3 x 3 samples the quadratic was fitted on as one below
    it (an extrapolation: where the error is truncated it is not that quadratic). Oracle:
    noise-free points on the box's walls under a cap no residual reaches, so the error is
    the quadratic of the walls' distances, with its minimum at the truth: from 1.5 steps off
    in x either way the step is exactly one step towards it; from within a step it lands on
    the truth."""
    ref = _box_reference()
    pts = _sensor(TRUTH, _box_wall_points(50))
    steps = np.array([0.01, 0.01, 0.001])
    for sign in (1.0, -1.0):
        pose = TRUTH + np.array([sign * 0.015, 0.0, 0.0])
        best, _, ev = A._quadratic_refine(ref, pts, pose, steps, 0.2)
        assert ev == 27
        assert abs(best[0] - (pose[0] - sign * 0.01)) < 1e-4, sign
        assert abs(best[1] - TRUTH[1]) < 1e-4 and abs(best[2] - TRUTH[2]) < 1e-5
    near = TRUTH + np.array([0.005, -0.004, 0.0006])
    best, _, _ = A._quadratic_refine(ref, pts, near, steps, 0.2)
    assert np.allclose(best, TRUTH, atol=1e-4, rtol=0.0)


def test_the_sgd_covariance_is_the_least_squares_one_at_its_pose() -> None:
    """Bug caught (``sgd``): the curvature of the error for SGD's covariance taken over a
    stencil of ±1.05 degrees instead of ±0.05: 400 points up to 4.5 m off turn by up to 8 cm,
    past the 5 cm cap, so the truncated error is no quadratic there and the reported σ_y is
    40 % too wide (measured). Oracle: the least-squares covariance σ²(JᵀJ)⁻¹ at SGD's own
    pose, from the residuals to the box's walls (5 mm noise along their normals) and the
    point-to-line Jacobian in closed form; every point is an inlier."""
    ref = _box_reference()
    world = _box_wall_points(100)
    normal = np.repeat(np.array([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0]]), 100, axis=0)
    world = world + normal * np.random.default_rng(3).normal(0.0, 0.005, (400, 1))
    pts = _sensor(TRUTH, world)
    r = A.sgd(ref, pts, TRUTH + np.array([0.01, -0.01, 0.003]))
    p = r.pose
    w = _world(p, pts)
    res = A.residuals(ref, pts, p)
    assert np.all(res < 0.05) and r.inlier_ratio == 1.0
    # Signed residual n·w − c = normal offset; its derivative by (x, y, θ): n, n·(−(y − t_y), x − t_x).
    wall_n = np.where(np.abs(w[:, 0] - 3.0) > 2.9, 1.0, 0.0)[:, None] * [1.0, 0.0] + \
        np.where(np.abs(w[:, 1] - 2.0) > 1.9, 1.0, 0.0)[:, None] * [0.0, 1.0]
    assert np.array_equal(wall_n, normal)
    jac = np.column_stack([normal, normal[:, 0] * -(w[:, 1] - p[1]) + normal[:, 1] * (w[:, 0] - p[0])])
    want = float(np.mean(res**2)) * np.linalg.inv(jac.T @ jac)
    assert np.linalg.norm(r.covariance - want) < 0.02 * np.linalg.norm(want)
