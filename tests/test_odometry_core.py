"""Odometry in the core: the validated buffer, the motion model, and the localizer's use of both."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core.geom import compose
from roompose.core.motion import MotionNoise, increment_covariance, predict_from_odometry
from roompose.core.odometry import (
    REJECT_BOTH_OR_NEITHER,
    REJECT_JUMP,
    REJECT_NON_FINITE,
    REJECT_SPEED,
    REJECT_STAMP_BACK,
    OdometryBuffer,
    OdometrySample,
)
from roompose.core.types import Pose2D


def _pose(stamp: int, x: float, y: float, th: float) -> OdometrySample:
    return OdometrySample(stamp, pose=Pose2D(x, y, th))


@pytest.mark.parametrize(
    "bad, reason",
    [
        (OdometrySample(200, pose=Pose2D(math.nan, 0.0, 0.0)), REJECT_NON_FINITE),
        (OdometrySample(200, twist=(0.1, 0.0, math.inf)), REJECT_NON_FINITE),
        (OdometrySample(200), REJECT_BOTH_OR_NEITHER),
        (OdometrySample(200, pose=Pose2D(0, 0, 0), twist=(0.0, 0.0, 0.0)), REJECT_BOTH_OR_NEITHER),
        (_pose(50, 0.1, 0.0, 0.0), REJECT_STAMP_BACK),
        (_pose(200, 3.0, 0.0, 0.0), REJECT_JUMP),  # 3 m in 0.1 s
        (_pose(200, 0.1, 0.0, 2.0), REJECT_JUMP),  # 2 rad in 0.1 s
        (OdometrySample(200, twist=(9.0, 0.0, 0.0)), REJECT_SPEED),
    ],
)
def test_bad_samples_are_rejected_with_a_counted_reason_and_change_nothing(
    bad: OdometrySample, reason: str
) -> None:
    buf = OdometryBuffer()
    assert buf.add(_pose(100, 0.0, 0.0, 0.0)) is None
    before = buf.pose_at(100)
    assert buf.add(bad) == reason
    assert buf.rejected == {reason: 1} and buf.accepted == 1
    assert buf.pose_at(100) == before and len(buf) == 1


def test_poses_are_interpolated_and_a_stopped_stream_is_not_extrapolated() -> None:
    buf = OdometryBuffer()
    for k in range(5):  # 1 m/s along x, turning 0.5 rad/s, at 10 Hz
        assert buf.add(_pose(1000 + 100 * k, 0.1 * k, 0.0, 0.05 * k)) is None
    mid = buf.pose_at(1150)
    assert mid is not None
    assert mid.x == pytest.approx(0.15) and mid.theta == pytest.approx(0.075)
    assert buf.pose_at(999) is None  # before the stream
    ahead = buf.pose_at(1400 + 200)  # 200 ms past the newest sample: short extrapolation
    assert ahead is not None and ahead.x > 0.4
    assert buf.pose_at(1400 + 400) is None  # the stream stopped: not covered


def test_velocities_are_integrated_into_one_pose_track() -> None:
    buf = OdometryBuffer()
    # 0.5 m/s forward and 0.2 rad/s for 2 s, sampled at 50 Hz: an arc.
    for k in range(101):
        assert buf.add(OdometrySample(20 * k, twist=(0.5, 0.0, 0.2))) is None
    end = buf.pose_at(2000)
    assert end is not None
    w, v, t = 0.2, 0.5, 2.0
    assert end.x == pytest.approx(v / w * math.sin(w * t), abs=1e-9)
    assert end.y == pytest.approx(v / w * (1 - math.cos(w * t)), abs=1e-9)
    assert end.theta == pytest.approx(w * t)


def test_a_gap_in_a_velocity_stream_is_not_bridged() -> None:
    buf = OdometryBuffer()
    for k in range(5):
        buf.add(OdometrySample(100 * k, twist=(1.0, 0.0, 0.0)))
    buf.add(OdometrySample(400 + 5000, twist=(1.0, 0.0, 0.0)))  # 5 s of silence
    assert buf.pose_at(2000) is None  # inside the gap: unknown, not a guess
    assert buf.pose_at(5400) is not None


def test_increment_noise_grows_with_travel_and_turn() -> None:
    n = MotionNoise()
    still = increment_covariance(np.zeros(3), n)
    far = increment_covariance(np.array([2.0, 0.0, 0.0]), n)
    turn = increment_covariance(np.array([0.0, 0.0, 1.0]), n)
    assert far[0, 0] > 100 * still[0, 0] and far[1, 1] > 10 * still[1, 1]
    assert far[0, 0] > far[1, 1]  # along the travel more than sideways
    assert turn[2, 2] > 100 * still[2, 2]


def test_prediction_follows_the_odometry_through_the_mount() -> None:
    mount = np.array([0.5, 0.1, 0.3])  # sensor in the vehicle frame
    T_room_vehicle = np.array([1.0, 2.0, 0.4])
    T_room_sensor = compose(T_room_vehicle, mount)
    odom_a, odom_b = Pose2D(10.0, 5.0, 1.0), Pose2D(10.0 + math.cos(1.0), 5.0 + math.sin(1.0), 1.2)
    pred, cov = predict_from_odometry(T_room_sensor, np.eye(3) * 1e-6, odom_a, odom_b, mount,
                                      MotionNoise())
    # The vehicle drove 1 m straight ahead in its odometry frame and turned 0.2 rad.
    true_vehicle = compose(T_room_vehicle, np.array([1.0, 0.0, 0.2]))
    np.testing.assert_allclose(pred, compose(true_vehicle, mount), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_the_increment_noise_lies_along_the_vehicles_travel_whatever_the_mount() -> None:
    """The bug this catches: the mount's rotation of the noise was the identity (the Jacobian
    was taken at the origin), so a sensor mounted sideways got the travel noise across the
    vehicle's path instead of along it."""
    noise = MotionNoise(alpha1=0.0, alpha2=0.0, alpha3=0.01, alpha4=0.0, alpha5=0.0,
                        floor_xy_m=1e-4, floor_theta_rad=1e-4)
    odom_a, odom_b = Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 0.0, 0.0)  # 2 m straight ahead
    T_room_vehicle = np.array([0.0, 0.0, 0.0])  # the vehicle drives along the room's x
    for mount_theta in (0.0, math.pi / 2, -0.7):
        mount = np.array([0.0, 0.0, mount_theta])
        T_room_sensor = compose(T_room_vehicle, mount)
        _, cov = predict_from_odometry(T_room_sensor, np.zeros((3, 3)), odom_a, odom_b, mount, noise)
        # 5 % of 2 m along the travel (room x), only the floor across it.
        np.testing.assert_allclose(cov[0, 0], 0.01 * 4.0 + 1e-8, rtol=1e-9)
        np.testing.assert_allclose(cov[1, 1], 1e-8, rtol=1e-6, atol=1e-12)


def _corridor_run(with_odometry: bool) -> list[tuple[str, float, float, float, float]]:
    """A vehicle drives 5 m along a featureless 200 m corridor at 1 m/s; per frame: status,
    x error, y error, heading error, and the covariance's x variance."""
    from tests.helpers.localize import make_scan

    from roompose.core.localizer import Localizer
    from roompose.core.room import parse_room

    room = parse_room({"format": "roompose.room/1", "name": "corridor",
                       "walls": [[[-100.0, -1.5], [100.0, -1.5], [100.0, 1.5], [-100.0, 1.5]]]})
    loc = Localizer(room, field_res=0.02)
    rng = np.random.default_rng(5)
    loc.set_initial_pose(0.0, 0.3, 0.0, 0.02, 0.01)
    out = []
    for k in range(41):
        pose = np.array([0.125 * k, 0.3, 0.0])  # 1 m/s along x, 8 Hz
        scan = make_scan(room, pose, rng, stamp_ms=125 * k)
        scan.ranges[scan.ranges > 30.0] = np.nan  # a 30 m sensor: the corridor's ends unseen
        odom = Pose2D(5.0 + 0.125 * k, -2.0, 0.0) if with_odometry else None
        est = loc.update(scan, odom=odom)
        assert est.pose is not None and est.covariance is not None
        out.append((est.status, est.pose.x - pose[0], est.pose.y - pose[1],
                    math.remainder(est.pose.theta - pose[2], 2 * math.pi), float(est.covariance[0, 0])))
    return out


def test_a_corridor_without_odometry_is_never_vouched_for_along_its_length() -> None:
    """The scan pins y and heading, not x: the covariance must grow along x, and once the
    position along the corridor is unknown to 0.1 m no frame may be reported ``tracking``."""
    run = _corridor_run(with_odometry=False)
    assert all(abs(dy) < 0.01 and abs(dth) < math.radians(0.3) for _, _, dy, dth, _ in run[1:])
    var_x = [v for *_, v in run]
    assert var_x[40] > 10 * var_x[5]  # grows, instead of shrinking as a fit would claim
    assert not any(st == "tracking" and abs(dx) > 0.3 for st, dx, *_ in run)
    # The estimate does not see the drive (no odometry, started at rest): 5 m behind at the end,
    # and said so.
    assert abs(run[40][1]) > 1.0 and run[40][0] == "coasting"


def test_a_corridor_with_odometry_follows_the_wheels() -> None:
    run = _corridor_run(with_odometry=True)
    assert all(abs(dx) < 0.05 and abs(dy) < 0.01 for _, dx, dy, _, _ in run)
    var_x = [v for *_, v in run]
    assert var_x[40] > var_x[5]  # along the corridor only the odometry's growing uncertainty
    # A metre of odometry is known to about 5 cm, well inside the tracking bound.
    assert [st for st, *_ in run[1:]] == ["tracking"] * 40
