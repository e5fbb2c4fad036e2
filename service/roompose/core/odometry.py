"""Wheel odometry as a stream: validated samples in, the cumulative odometry pose at a stamp out.

A vehicle reports odometry either as a cumulative pose in its own odometry frame (``x, y,
theta`` that drift but are smooth) or as a velocity in the vehicle frame (``vx, vy, omega``).
Both end up as one cumulative pose track here: velocities are integrated (exact arcs), so the
localizer only ever differences two poses of the same track.

Samples are validated on arrival, because a bad sample must never reach the pose: non-finite
values, stamps that go back, implausible speeds (jumps of metres between samples) and velocity
samples after a long silence are rejected with a counted reason. ``pose_at`` answers only for
stamps the stream covers (between two samples, or a short extrapolation past the last one), so
a stream that stops is noticed instead of being extrapolated for ever.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from roompose.core.geom import advance, between
from roompose.core.types import Pose2D, wrap_angle

#: Reasons a sample is rejected (keys of ``OdometryBuffer.rejected``).
REJECT_NON_FINITE = "non-finite value"
REJECT_BOTH_OR_NEITHER = "needs exactly one of pose or twist"
REJECT_STAMP_BACK = "stamp went back"
REJECT_JUMP = "implausible jump"
REJECT_SPEED = "implausible speed"


@dataclass(frozen=True, slots=True)
class OdometrySample:
    """One odometry reading at ``stamp_ms`` (the sensor's clock, like ``Scan.stamp_ms``).

    Exactly one of ``pose`` (the vehicle's cumulative pose in its odometry frame: m, m, rad)
    and ``twist`` (``vx, vy`` in m/s in the vehicle frame, ``omega`` in rad/s) is set.
    """

    stamp_ms: int
    pose: Pose2D | None = None
    twist: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class OdometryLimits:
    max_speed_m_s: float = 5.0  # faster implied motion between two samples is a glitch
    max_turn_rate_rad_s: float = 4.0
    max_gap_ms: int = 1000  # samples further apart do not bridge a gap: a scan inside is uncovered
    max_extrapolate_ms: int = 250  # a scan this far past the newest sample is still covered
    capacity: int = 512  # samples kept (at 100 Hz: five seconds)


class OdometryBuffer:
    """A bounded, validated odometry track of one vehicle (pure: no clock, no I/O)."""

    def __init__(self, limits: OdometryLimits | None = None) -> None:
        self.limits = limits or OdometryLimits()
        self._stamps: deque[int] = deque(maxlen=self.limits.capacity)
        self._poses: deque[tuple[float, float, float]] = deque(maxlen=self.limits.capacity)
        self._twist: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._last_input_pose: tuple[float, float, float] | None = None
        self.accepted = 0
        self.rejected: dict[str, int] = {}

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def last_stamp_ms(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    @property
    def last_twist(self) -> tuple[float, float, float]:
        """The latest velocity (vehicle frame), measured or differenced from poses."""
        return self._twist

    def clear(self) -> None:
        self._stamps.clear()
        self._poses.clear()
        self._last_input_pose = None
        self._twist = (0.0, 0.0, 0.0)

    def _reject(self, reason: str) -> str:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return reason

    def add(self, sample: OdometrySample) -> str | None:
        """Take one sample; None when accepted, else the reason it was rejected (and counted)."""
        if (sample.pose is None) == (sample.twist is None):
            return self._reject(REJECT_BOTH_OR_NEITHER)
        values = (
            (sample.pose.x, sample.pose.y, sample.pose.theta) if sample.pose is not None
            else sample.twist
        )
        assert values is not None
        if not all(math.isfinite(v) for v in values):
            return self._reject(REJECT_NON_FINITE)
        lim = self.limits
        last = self.last_stamp_ms
        if last is not None and sample.stamp_ms < last:
            return self._reject(REJECT_STAMP_BACK)
        gap_ms = None if last is None else sample.stamp_ms - last
        if sample.pose is not None:
            p = (sample.pose.x, sample.pose.y, sample.pose.theta)
            prev = self._last_input_pose
            if prev is not None and gap_ms is not None:
                dt = max(gap_ms, 1) / 1000.0
                d = math.hypot(p[0] - prev[0], p[1] - prev[1])
                dth = abs(math.remainder(p[2] - prev[2], 2 * math.pi))
                if d > lim.max_speed_m_s * dt + 0.01 or dth > lim.max_turn_rate_rad_s * dt + 0.01:
                    return self._reject(REJECT_JUMP)
                if gap_ms > 0:
                    # The vehicle-frame velocity, for the device (mNPOSSetSpeed) and for status.
                    dx, dy, dth = between(np.array(prev), np.array(p)).tolist()
                    self._twist = (dx / dt, dy / dt, math.remainder(dth, 2 * math.pi) / dt)
            self._last_input_pose = p
            self._append(sample.stamp_ms, (p[0], p[1], wrap_angle(p[2])), gap_ms)
        else:
            vx, vy, w = values
            if math.hypot(vx, vy) > lim.max_speed_m_s or abs(w) > lim.max_turn_rate_rad_s:
                return self._reject(REJECT_SPEED)
            if not self._poses or gap_ms is None or gap_ms > lim.max_gap_ms:
                # A velocity stream (re)starts its own track: nothing is integrated over a gap
                # (``_append`` drops the samples before it).
                base = self._poses[-1] if self._poses else (0.0, 0.0, 0.0)
                self._append(sample.stamp_ms, base, gap_ms)
            else:
                # Integrate the previous velocity over the interval it held (zero-order hold).
                q = advance(np.array(self._poses[-1]), np.array(self._twist), gap_ms / 1000.0)
                self._append(sample.stamp_ms, (float(q[0]), float(q[1]), float(q[2])), gap_ms)
            self._twist = (vx, vy, w)
        self.accepted += 1
        return None

    def _append(self, stamp_ms: int, pose: tuple[float, float, float], gap_ms: int | None) -> None:
        if gap_ms is not None and gap_ms > self.limits.max_gap_ms:
            # A silence longer than the gap limit: the stamps on either side must not be
            # interpolated across, so the old track is dropped.
            self._stamps.clear()
            self._poses.clear()
        if self._stamps and self._stamps[-1] == stamp_ms:
            self._poses[-1] = pose
            return
        self._stamps.append(stamp_ms)
        self._poses.append(pose)

    def pose_at(self, stamp_ms: int) -> Pose2D | None:
        """The cumulative odometry pose at ``stamp_ms``; None when the stream does not cover it."""
        return self.window().pose_at(stamp_ms) if self._stamps else None

    def window(self, since_ms: int | None = None) -> OdometryWindow:
        """The samples a pose at ``since_ms`` or later needs: from the last one at or before it
        (every sample when ``since_ms`` is None or precedes the track). A frame travels to a
        worker process with its window instead of the buffer (a few samples, not 512)."""
        stamps = self._stamps
        first = 0
        if since_ms is not None and stamps and since_ms > stamps[0]:
            first = max(bisect.bisect_right(stamps, since_ms) - 1, 0)
        n = len(stamps)
        return OdometryWindow(
            tuple(itertools.islice(stamps, first, n)),
            tuple(itertools.islice(self._poses, first, n)),
            self._twist,
            self.limits.max_extrapolate_ms,
        )


@dataclass(frozen=True, slots=True)
class OdometryWindow:
    """Consecutive samples of an :class:`OdometryBuffer` track (stamps ascending, poses
    (x, y, theta) of the same track), the latest twist and how far past the last sample a
    pose may be extrapolated: enough to answer :meth:`pose_at` anywhere inside."""

    stamps_ms: tuple[int, ...]
    poses: tuple[tuple[float, float, float], ...]
    twist: tuple[float, float, float]
    max_extrapolate_ms: int

    def pose_at(self, stamp_ms: int) -> Pose2D | None:
        """The cumulative odometry pose at ``stamp_ms``; None when the window does not cover it."""
        stamps = self.stamps_ms
        if not stamps or stamp_ms < stamps[0]:
            return None
        if stamp_ms >= stamps[-1]:
            ahead = stamp_ms - stamps[-1]
            if ahead > self.max_extrapolate_ms:
                return None
            q = advance(np.array(self.poses[-1]), np.array(self.twist), ahead / 1000.0)
            return Pose2D(float(q[0]), float(q[1]), float(q[2]))
        hi = bisect.bisect_right(stamps, stamp_ms)
        lo = hi - 1
        t0, t1 = stamps[lo], stamps[hi]
        a = 0.0 if t1 == t0 else (stamp_ms - t0) / (t1 - t0)
        x0, y0, th0 = self.poses[lo]
        x1, y1, th1 = self.poses[hi]
        dth = math.remainder(th1 - th0, 2 * math.pi)
        return Pose2D(x0 + a * (x1 - x0), y0 + a * (y1 - y0), wrap_angle(th0 + a * dth))
