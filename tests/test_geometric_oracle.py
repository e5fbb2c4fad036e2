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
