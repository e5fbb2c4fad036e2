"""The corner-based first pose's failure records (``core.geometric``) and the paper
localizer's sensor-to-vehicle conversion (``core.paper_localizer``), against closed forms:
the mount removed with cos/sin by hand, the covariance carried by a numeric Jacobian."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core.geometric import RoomGeometry, geometric_pose
from roompose.core.paper_localizer import PaperLocalizer
from roompose.core.room import parse_room
from roompose.core.types import PoseEstimate

RECT = np.array([[-5.0, -4.0], [5.0, -4.0], [5.0, 4.0], [-5.0, 4.0]])


@pytest.mark.parametrize(("corners", "geometry", "reason"), [
    (RECT[:2], RoomGeometry(RECT, np.zeros((0, 2)), 0.0, True), "fewer than 3 corners visible (2 found)"),
    (RECT, RoomGeometry(RECT[:1], np.zeros((0, 2)), 0.0, True), "the room has fewer than 2 reference corners"),
    (np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.7]]), RoomGeometry(RECT, np.zeros((0, 2)), 0.0, False),
     "the corners match no placement in the room"),
])
def test_a_failure_reports_no_pose_and_nothing_matched(corners: np.ndarray, geometry: RoomGeometry,
                                                       reason: str) -> None:
    """Every early failure: no pose, its reason, the number of corners seen, nothing matched,
    not ambiguous, no marker, a NaN score and an empty (0, 5) candidate table."""
    dirs = np.tile([0.0, math.pi / 2], (len(corners), 1))
    g = geometric_pose(corners, dirs, geometry)
    assert g.pose is None and g.reason == reason
    assert g.corners == len(corners) and g.matched == 0
    assert g.ambiguous is False and g.marker_seen is False
    assert math.isnan(g.score)
    assert isinstance(g.candidates, np.ndarray) and g.candidates.shape == (0, 5)


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def test_the_vehicle_pose_is_the_sensor_pose_without_the_mount() -> None:
    """With a mount, the reported pose v satisfies v ∘ mount = sensor pose (composed by hand);
    its covariance is J·C·Jᵀ with J the numeric Jacobian of sensor → vehicle; without a
    covariance none is made up; without a mount the sensor pose is the vehicle's."""
    room = parse_room({"format": "roompose.room/1", "name": "box",
                       "walls": [[[0, 0], [4, 0], [4, 3], [0, 3]]]})
    mount = np.array([0.3, -0.1, 0.2])
    loc = PaperLocalizer(room, "bruteforce", res=0.05, mount=mount)
    sensor = np.array([1.5, 1.0, 0.7])
    v, none = loc._vehicle(sensor, None)
    assert none is None
    vv = v.as_array()
    assert _compose(vv, mount).tolist() == pytest.approx(sensor.tolist(), abs=1e-12)
    cov = np.array([[0.04, 0.01, 0.002], [0.01, 0.09, -0.003], [0.002, -0.003, 0.01]])
    v2, vcov = loc._vehicle(sensor, cov)
    assert v2.as_array().tolist() == pytest.approx(vv.tolist(), abs=1e-15)

    def to_vehicle(s: np.ndarray) -> np.ndarray:
        th = s[2] - mount[2]
        c, sn = math.cos(th), math.sin(th)
        return np.array([s[0] - (c * mount[0] - sn * mount[1]), s[1] - (sn * mount[0] + c * mount[1]), th])

    h = 1e-6
    jac = np.column_stack([(to_vehicle(sensor + h * e) - to_vehicle(sensor - h * e)) / (2 * h) for e in np.eye(3)])
    assert vcov is not None
    np.testing.assert_allclose(vcov, jac @ cov @ jac.T, atol=1e-9)
    plain = PaperLocalizer(room, "bruteforce", res=0.05)
    p, pc = plain._vehicle(sensor, cov)
    assert p.as_array().tolist() == sensor.tolist() and pc is cov


def _estimate_case(error: float, inliers: float, geo_err: float, *, at_edge: bool = False,
                   geo_pose: bool = True, start_off: float = 0.0) -> tuple[PaperLocalizer, PoseEstimate]:
    from roompose.core.align.paper import AlignResult
    from roompose.core.geometric import GeometricPose

    room = parse_room({"format": "roompose.room/1", "name": "box",
                       "walls": [[[0, 0], [4, 0], [4, 3], [0, 3]]]})
    loc = PaperLocalizer(room, "bruteforce", res=0.05)
    # Points on the walls at the true pose (identity): the geometric pose's inlier share is
    # the share of them within the cap of the room, known by construction.
    on = np.column_stack([np.zeros(20), np.linspace(0.2, 2.8, 20)])
    off = np.column_stack([np.full(30, 2.0), np.linspace(1.0, 2.0, 30)])  # mid-room: 1 m off
    pts = np.vstack([on, off])
    start = np.array([start_off, 0.0, 0.0])
    cov = np.diag([1e-4, 2e-4, 3e-5])
    res = AlignResult(pose=np.array([0.01, 0.02, 0.003]), error=error, covariance=cov,
                      inlier_ratio=inliers, evaluations=123, method="bruteforce", at_edge=at_edge)
    geo = GeometricPose(np.zeros(3) if geo_pose else None, None if geo_pose else "why", 4, 4,
                        True, False, 0.01, np.zeros((0, 5)))
    return loc, loc._estimate(res, geo, geo_err, pts, start, 777, {"points": 50.0})


def test_a_good_fit_no_worse_than_the_geometric_pose_is_tracking() -> None:
    """Inliers ≥ 50 %, error ≤ 4 cm, not at the grid's edge, and error ≤ 1.02 × the geometric
    error + 0.2 mm: tracking at the optimiser's pose with its covariance, quality
    inliers × min(1, 2 cm / error), the frame's stamp, method, evaluations and ambiguity, and
    the pose kept as the next frame's prior."""
    loc, est = _estimate_case(0.04, 0.5, (0.04 - 2e-4) / 1.02)
    assert est.status == "tracking" and est.pose is not None
    assert est.pose.as_array().tolist() == pytest.approx([0.01, 0.02, 0.003], abs=1e-15)
    assert est.covariance is not None and np.diag(est.covariance).tolist() == pytest.approx([1e-4, 2e-4, 3e-5])
    assert est.quality == pytest.approx(0.5 * 0.02 / 0.04, abs=1e-12)
    assert (est.matched_ratio, est.stamp_ms, est.method, est.iterations, est.ambiguous) == (0.5, 777, "bruteforce", 123, True)
    assert est.extras == {"points": 50.0}
    assert loc._prior is not None and loc._prior.tolist() == [0.01, 0.02, 0.003]
    _, est = _estimate_case(0.01, 0.9, 0.01)
    assert est.status == "tracking" and est.quality == pytest.approx(0.9, abs=1e-12)  # capped at 1 × inliers


@pytest.mark.parametrize(("error", "inliers", "geo_err", "at_edge"), [
    (0.04, np.nextafter(0.5, 0.0), 0.05, False),  # inliers just below 50 %
    (np.nextafter(0.04, 1.0), 0.9, 0.05, False),  # error just above 4 cm
    (0.02, 0.9, 0.05, True),  # at the edge of the search grid
    (0.03, 0.9, 0.0292, False),  # worse than 1.02 × geometric + 0.2 mm (0.029984)
])
def test_a_fit_failing_one_test_falls_back_to_the_geometric_pose(error: float, inliers: float,
                                                                 geo_err: float, at_edge: bool) -> None:
    """One acceptance test failed and the geometric pose holds (20 of its 50 points on the
    room = 40 %, exactly the limit 0.8 × 50 %): relocalizing at the geometric start pose, covariance
    diag(5 cm², 5 cm², 2°²), quality 0.3 × its inlier share, its reason; no prior kept."""
    loc, est = _estimate_case(error, inliers, geo_err)
    if at_edge:
        loc, est = _estimate_case(error, inliers, geo_err, at_edge=True)
    assert est.status == "relocalizing" and est.pose is not None
    assert est.pose.as_array().tolist() == [0.0, 0.0, 0.0]
    assert est.covariance is not None
    np.testing.assert_allclose(est.covariance, np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2]), atol=1e-15)
    assert est.matched_ratio == 0.4
    assert est.quality == pytest.approx(0.12, abs=1e-12)
    assert est.reason == "optimiser found nothing better than the geometric pose"
    assert (est.stamp_ms, est.method, est.ambiguous, est.extras) == (777, "bruteforce", True, {"points": 50.0})
    assert loc._prior is None


def test_without_a_geometric_pose_or_its_support_the_frame_is_lost() -> None:
    """The optimiser failed and there is no geometric pose, or too few of the points lie on
    the room from it: lost, with the inlier share, the error in cm and the geometric reason."""
    _, est = _estimate_case(0.123, 0.3, 0.05, geo_pose=False)
    assert est.status == "lost" and est.pose is None and est.covariance is None
    assert est.reason == "alignment failed: 30% of points on the room, error 12.3 cm; why"
    assert (est.stamp_ms, est.method, est.matched_ratio, est.extras) == (777, "bruteforce", 0.3, {"points": 50.0})
    _, est = _estimate_case(0.123, 0.3, 0.05, start_off=1.0)  # from x = 1 m no point is on a wall
    assert est.status == "lost" and est.reason == "alignment failed: 30% of points on the room, error 12.3 cm"
