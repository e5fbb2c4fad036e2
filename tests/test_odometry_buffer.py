"""``core.odometry.OdometryBuffer`` at its edges, against references written out here (issue 18).

Written against the mutants ``make mutate`` left in ``core/odometry`` (docs/testing.md): the
existing tests checked the rejections one reason at a time far from their limits, and the
interpolation at one stamp. These compare ``pose_at`` with a linear-scan interpolation over many
samples, the differenced velocity with the body-frame velocity computed by hand, and every limit
exactly at and just past its value.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from roompose.core import geom
from roompose.core.odometry import (
    REJECT_JUMP,
    REJECT_SPEED,
    REJECT_STAMP_BACK,
    OdometryBuffer,
    OdometryLimits,
    OdometrySample,
)
from roompose.core.types import Pose2D


def _pose(stamp: int, x: float, y: float, th: float) -> OdometrySample:
    return OdometrySample(stamp, pose=Pose2D(x, y, th))


def _reference(stamps: list[int], poses: list[tuple[float, float, float]], s: int) -> tuple[float, float, float]:
    """Linear interpolation found by a linear scan, the heading along the shorter arc."""
    for k in range(len(stamps) - 1):
        if stamps[k] <= s < stamps[k + 1]:
            a = (s - stamps[k]) / (stamps[k + 1] - stamps[k])
            (x0, y0, t0), (x1, y1, t1) = poses[k], poses[k + 1]
            d = math.atan2(math.sin(t1 - t0), math.cos(t1 - t0))
            return x0 + a * (x1 - x0), y0 + a * (y1 - y0), math.atan2(math.sin(t0 + a * d), math.cos(t0 + a * d))
    raise AssertionError(s)


def test_pose_at_interpolates_like_a_linear_scan_over_many_samples() -> None:
    """Bugs caught: the binary search of ``pose_at`` (its bounds, ``//2``, ``<=`` for ``<``, the
    loop condition) picking a neighbouring interval, the y interpolation wrong, the heading
    interpolated the long way round a wrap (a period other than 2π), the first sample's stamp
    answered as uncovered."""
    rng = np.random.default_rng(21)
    stamps = list(np.cumsum(rng.integers(20, 60, 60)) + 1000)
    stamps = [int(s) for s in stamps]
    poses: list[tuple[float, float, float]] = []
    x, y, th = 4.0, -3.0, 3.0
    for _ in stamps:
        poses.append((x, y, math.atan2(math.sin(th), math.cos(th))))
        x += rng.uniform(-0.02, 0.02)
        y += rng.uniform(-0.02, 0.02)
        th += rng.uniform(0.0, 0.08)  # turning through +π: the stored headings wrap
    buf = OdometryBuffer()
    for s, p in zip(stamps, poses, strict=True):
        assert buf.add(_pose(s, *p)) is None
    assert any(b[2] < 0 < a[2] for a, b in itertools.pairwise(poses))  # a wrap inside
    for s in range(stamps[0], stamps[-1]):
        got = buf.pose_at(s)
        assert got is not None
        want = _reference(stamps, poses, s)
        assert abs(got.x - want[0]) < 1e-12 and abs(got.y - want[1]) < 1e-12, s
        assert abs(math.remainder(got.theta - want[2], 2 * math.pi)) < 1e-12, s
    # A sample's own stamp answers its pose exactly.
    for s, p in zip(stamps, poses, strict=True):
        assert buf.pose_at(s) == Pose2D(*p), s
    assert buf.pose_at(stamps[0] - 1) is None


def test_the_buffer_keeps_only_its_capacity() -> None:
    """Bug caught: the deques without ``maxlen``: the buffer grows without bound and answers
    for stamps older than its capacity."""
    buf = OdometryBuffer(OdometryLimits(capacity=8))
    for k in range(20):
        assert buf.add(_pose(100 * k, 0.01 * k, 0.0, 0.0)) is None
    assert len(buf) == 8
    assert buf.pose_at(1100) is None
    # The kept stamps still pair with their own poses.
    for k in range(12, 20):
        assert buf.pose_at(100 * k) == Pose2D(0.01 * k, 0.0, 0.0)
    mid = buf.pose_at(1250)
    assert mid is not None and abs(mid.x - 0.125) < 1e-15


def test_jump_limits_hold_exactly_at_their_value() -> None:
    """Bugs caught: the jump test's ``>`` as ``>=``, its 1 cm allowance changed or subtracted,
    the elapsed time divided by 1001, the distance taken without y or with the wrong
    coordinates, the turn measured as a sum or over another period. 5 m/s and 4 rad/s over
    100 ms, plus 0.01: 0.51 m and 0.41 rad."""
    def start(th: float = 0.0) -> OdometryBuffer:
        b = OdometryBuffer()
        assert b.add(_pose(1000, 0.0, 0.0, th)) is None
        return b

    assert start().add(_pose(1100, 0.51, 0.0, 0.0)) is None  # exactly the limit
    assert start().add(_pose(1100, 0.0, -0.51, 0.0)) is None
    assert start().add(_pose(1100, 0.5099, 0.0, 0.0)) is None
    assert start().add(_pose(1100, 0.5101, 0.0, 0.0)) == REJECT_JUMP
    assert start().add(_pose(1100, 0.0, 0.5101, 0.0)) == REJECT_JUMP  # along y alone
    assert start().add(_pose(1100, 0.0, 0.0, 4 * 0.1 + 0.01)) is None
    assert start().add(_pose(1100, 0.0, 0.0, 0.4101)) == REJECT_JUMP
    assert start().add(_pose(1100, 0.0, 0.0, -0.4101)) == REJECT_JUMP
    # From a pose off the origin: the coordinates are differenced pairwise.
    b = OdometryBuffer()
    assert b.add(_pose(1000, 1.0, 2.0, 1.0)) is None
    assert b.add(_pose(1100, 1.2, 2.2, 1.3)) is None
    # Across the wrap: 3.1 → −3.1 is a turn of 0.083 rad, not 6.2.
    assert start(3.1).add(_pose(1100, 0.0, 0.0, -3.1)) is None
    # A repeated stamp still allows 1 ms of motion (+ 1 cm): 0.015 m.
    b = start()
    assert b.add(_pose(1000, 0.0149, 0.0, 0.0)) is None
    b = start()
    assert b.add(_pose(1000, 0.0151, 0.0, 0.0)) == REJECT_JUMP


def test_the_velocity_differenced_from_poses_is_in_the_vehicle_frame() -> None:
    """Bugs caught: ``last_twist`` multiplied instead of divided by dt, the turn over another
    period, a repeated stamp (gap 0) taken as a 1 ms interval, a 1 ms gap not differenced, the
    initial or cleared velocity not zero. Reference: R(−θ)·Δp / dt and Δθ / dt by hand."""
    b = OdometryBuffer()
    assert b.last_twist == (0.0, 0.0, 0.0)
    assert b.add(_pose(1000, 1.0, 2.0, 0.5)) is None
    assert b.pose_at(1100) == Pose2D(1.0, 2.0, 0.5)  # no motion known yet: stays put
    assert b.add(_pose(1100, 1.04, 2.03, 0.52)) is None
    c, s = math.cos(0.5), math.sin(0.5)
    want = ((c * 0.04 + s * 0.03) / 0.1, (-s * 0.04 + c * 0.03) / 0.1, 0.02 / 0.1)
    np.testing.assert_allclose(b.last_twist, want, rtol=1e-9)
    # The same stamp again (a duplicate): the velocity is kept, the pose replaced.
    assert b.add(_pose(1100, 1.041, 2.03, 0.52)) is None
    np.testing.assert_allclose(b.last_twist, want, rtol=1e-9)
    assert b.pose_at(1100) == Pose2D(1.041, 2.03, 0.52)
    mid = b.pose_at(1050)
    assert mid is not None
    np.testing.assert_allclose(mid.as_array(), [1.0205, 2.015, 0.51], rtol=0, atol=1e-15)
    # A 1 ms gap is differenced (1 mm → 1 m/s).
    assert b.add(_pose(1101, 1.041 + 0.001 * math.cos(0.52), 2.03 + 0.001 * math.sin(0.52), 0.52)) is None
    np.testing.assert_allclose(b.last_twist, (1.0, 0.0, 0.0), atol=1e-9)
    # A turn of 0.4 rad in 100 ms (the most the jump test allows): 4 rad/s.
    t = OdometryBuffer()
    assert t.add(_pose(0, 0.0, 0.0, 0.0)) is None and t.add(_pose(100, 0.0, 0.0, 0.4)) is None
    assert abs(t.last_twist[2] - 4.0) < 1e-12
    # Across the wrap: 3.1 → −3.1 in 100 ms is +0.83 rad/s.
    w = OdometryBuffer()
    assert w.add(_pose(0, 0.0, 0.0, 3.1)) is None and w.add(_pose(100, 0.0, 0.0, -3.1)) is None
    assert abs(w.last_twist[2] - (2 * math.pi - 6.2) / 0.1) < 1e-9
    b.clear()
    assert b.last_twist == (0.0, 0.0, 0.0) and len(b) == 0
    assert b.add(_pose(5000, 0.0, 0.0, 0.0)) is None
    assert b.pose_at(5200) == Pose2D(0.0, 0.0, 0.0)


def test_extrapolation_advances_the_last_velocity_up_to_its_limit() -> None:
    """Bugs caught: the extrapolated time divided by 1001, the 250 ms limit's ``>`` as ``>=``.
    Reference: ``geom.advance`` with the velocity differenced by hand."""
    b = OdometryBuffer()
    assert b.add(_pose(1000, 0.0, 0.0, 0.0)) is None
    assert b.add(_pose(1100, 0.1, 0.0, 0.05)) is None
    twist = np.array([1.0, 0.0, 0.5])
    for ahead in (1, 100, 250):
        got = b.pose_at(1100 + ahead)
        assert got is not None
        want = geom.advance(np.array([0.1, 0.0, 0.05]), twist, ahead / 1000.0)
        np.testing.assert_allclose(got.as_array(), want, atol=1e-12)
    assert b.pose_at(1351) is None


def test_velocity_limits_and_gaps_hold_exactly_at_their_value() -> None:
    """Bugs caught: the speed test without vy or with ``>=`` (5 m/s and 4 rad/s are allowed),
    the 1000 ms gap limit as ``>=`` (in ``add`` or ``_append``), ``or``/``and`` swapped in the
    restart test, a restarted stream not starting from the last pose (or from the first), the
    dropped track kept when a pose stream pauses."""
    b = OdometryBuffer()
    assert b.add(OdometrySample(0, twist=(3.0, 4.0, 4.0))) is None  # exactly 5 m/s, 4 rad/s
    assert b.add(OdometrySample(10, twist=(0.0, 5.1, 0.0))) == REJECT_SPEED
    assert b.add(OdometrySample(10, twist=(0.0, 0.0, -4.1))) == REJECT_SPEED
    assert b.rejected == {REJECT_SPEED: 2} and b.accepted == 1

    v = OdometryBuffer()
    for k in range(3):
        assert v.add(OdometrySample(100 * k, twist=(1.0, 0.0, 0.0))) is None
    assert v.accepted == 3
    # A gap of exactly 1000 ms is bridged (integrated); the track keeps its first sample.
    assert v.add(OdometrySample(1200, twist=(1.0, 0.0, 0.0))) is None
    end = v.pose_at(1200)
    assert end is not None and abs(end.x - 1.2) < 1e-12
    assert v.pose_at(0) is not None
    # 1001 ms: not bridged; the new track starts where the old one ended.
    assert v.add(OdometrySample(2201, twist=(1.0, 0.0, 0.0))) is None
    assert v.pose_at(1500) is None and v.pose_at(1200) is None
    again = v.pose_at(2201)
    assert again is not None and abs(again.x - 1.2) < 1e-12 and again.y == 0.0

    p = OdometryBuffer()
    assert p.add(_pose(0, 0.0, 0.0, 0.0)) is None and p.add(_pose(100, 0.1, 0.0, 0.0)) is None
    assert p.add(_pose(1100, 0.2, 0.0, 0.0)) is None  # exactly 1000 ms: interpolated across
    assert p.pose_at(600) is not None
    assert p.add(_pose(2101, 0.3, 0.0, 0.0)) is None  # 1001 ms: the old track is dropped
    assert p.pose_at(1600) is None and p.pose_at(100) is None and len(p) == 1


def test_streams_of_both_kinds_and_the_counters() -> None:
    """Bugs caught: a pose after velocity samples (no earlier pose to difference) treated as if
    it had one (the ``and`` of that test as ``or``, or the "no pose yet" marker set to ``""``
    at construction or by ``clear``), a repeated stamp rejected as going back, the counters
    set instead of incremented."""
    for cleared in (False, True):
        b = OdometryBuffer()
        if cleared:
            assert b.add(_pose(0, 5.0, 5.0, 0.0)) is None
            b.clear()
        assert b.add(OdometrySample(100, twist=(1.0, 0.0, 0.0))) is None
        assert b.add(_pose(200, 7.0, 0.0, 0.0)) is None  # a pose after velocities: accepted as it is
        got = b.pose_at(200)
        assert got == Pose2D(7.0, 0.0, 0.0)
    c = OdometryBuffer()
    assert c.add(_pose(100, 0.0, 0.0, 0.0)) is None
    assert c.add(_pose(100, 0.001, 0.0, 0.0)) is None  # the same stamp: not "back"
    assert c.add(_pose(99, 0.0, 0.0, 0.0)) == REJECT_STAMP_BACK
    assert c.add(_pose(98, 0.0, 0.0, 0.0)) == REJECT_STAMP_BACK
    assert c.rejected == {REJECT_STAMP_BACK: 2} and c.accepted == 2


@pytest.mark.parametrize("n", [2, 3])
def test_a_duplicate_stamp_replaces_only_the_newest_pose(n: int) -> None:
    """Bug caught: ``_append``'s replacement of the newest pose writing another slot (or
    ``None``)."""
    b = OdometryBuffer()
    for k in range(n):
        assert b.add(_pose(100 * k, 0.1 * k, 0.0, 0.0)) is None
    last = 100 * (n - 1)
    assert b.add(_pose(last, 0.1 * (n - 1), 0.01, 0.0)) is None
    assert b.pose_at(last) == Pose2D(0.1 * (n - 1), 0.01, 0.0)
    for k in range(n - 1):
        assert b.pose_at(100 * k) == Pose2D(0.1 * k, 0.0, 0.0)


def test_a_window_answers_like_the_buffer_from_its_start_on() -> None:
    """A frame travels to a worker with ``window(previous stamp)``: for every stamp from
    there on (between samples, on them, extrapolated past the last, beyond the limit) its
    answer must be the buffer's, and it must not carry the samples before it needs."""
    rng = np.random.default_rng(4)
    buf = OdometryBuffer()
    t, x, y, th = 1000, 0.0, 0.0, 0.0
    for _ in range(200):
        t += int(rng.integers(5, 40))
        x, y, th = x + 0.01 * math.cos(th), y + 0.01 * math.sin(th), th + float(rng.normal(0, 0.005))
        assert buf.add(_pose(t, x, y, th)) is None
    stamps = list(buf._stamps)
    since = stamps[120] + 3  # between two samples: the window starts at the earlier one
    win = buf.window(since)
    assert win.stamps_ms[0] == stamps[120] and len(win.stamps_ms) == len(stamps) - 120
    assert win.stamps_ms == tuple(stamps[120:]) and win.poses == tuple(list(buf._poses)[120:])
    for q in [*range(since, stamps[-1] + 400, 7), *stamps[121:]]:
        assert win.pose_at(q) == buf.pose_at(q), q
    assert buf.pose_at(stamps[-1] + 251) is None and win.pose_at(stamps[-1] + 251) is None
    assert win.pose_at(stamps[120] - 1) is None  # before the window: not covered
    # No start, or one before the track: every sample.
    assert buf.window().stamps_ms == tuple(stamps) == buf.window(stamps[0] - 5).stamps_ms
    assert buf.window(stamps[-1] + 90).stamps_ms == (stamps[-1],)
    assert OdometryBuffer().window(5).pose_at(5) is None
