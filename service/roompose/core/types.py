"""Value types shared by the codec, the simulator, the numeric core and the runtime.

Everything is in SI units (metres, radians, seconds); the device clock stays in integer
milliseconds because that is what the NAV-350 counts in and what the pose message carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: A NAV-350 revolution: 360 degrees in 125 ms (8 Hz).
NAV350_SCAN_PERIOD_S = 0.125
NAV350_BEAMS = 1440
NAV350_MIN_RANGE_M = 0.5
NAV350_MAX_RANGE_M = 250.0

PoseStatus = Literal["initializing", "tracking", "coasting", "relocalizing", "lost", "stale"]


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose (x, y in metres, theta in radians, wrapped to (-pi, pi])."""

    x: float
    y: float
    theta: float

    def as_array(self) -> FloatArray:
        return np.array([self.x, self.y, self.theta], dtype=np.float64)

    @staticmethod
    def from_array(a: FloatArray | tuple[float, float, float]) -> Pose2D:
        return Pose2D(float(a[0]), float(a[1]), float(a[2]))

    # Pickled as the constructor's arguments (here and in the types below, which cross the
    # worker pipe every frame): dataclasses' own pickling of a slotted class looks up its
    # fields anew for every object, which was a third of a frame's (un)pickling.
    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.x, self.y, self.theta)


@dataclass(frozen=True, slots=True)
class ReflectorObservation:
    """One reflector the device itself saw, in the sensor frame (metres / radians)."""

    x: float | None = None
    y: float | None = None
    distance: float | None = None
    bearing: float | None = None
    global_id: int | None = None
    local_id: int | None = None
    quality: int | None = None
    size: float | None = None

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.x, self.y, self.distance, self.bearing, self.global_id,
                            self.local_id, self.quality, self.size)


@dataclass(frozen=True, slots=True)
class DevicePose:
    """The NAV-350's own reflector-based pose (room frame of the device's layout)."""

    x: float
    y: float
    theta: float
    reflectors_used: int | None = None
    mean_deviation: float | None = None
    nav_mode: int | None = None
    timestamp_ms: int | None = None

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.x, self.y, self.theta, self.reflectors_used,
                            self.mean_deviation, self.nav_mode, self.timestamp_ms)


@dataclass(frozen=True, slots=True)
class Scan:
    """One lidar revolution, independent of the device that produced it.

    ``ranges[i]`` is the range of beam i in metres (NaN or 0 = no return), measured in the
    sensor frame at angle ``angle_start + i * angle_step`` (counter-clockwise) and at time
    ``stamp_ms + 1000 * i * time_increment``. ``time_increment`` defaults to a NAV-350 360°
    revolution spread evenly over the beams.
    """

    ranges: FloatArray
    angle_start: float
    angle_step: float
    stamp_ms: int
    time_increment: float = NAV350_SCAN_PERIOD_S / NAV350_BEAMS
    range_min: float = NAV350_MIN_RANGE_M
    range_max: float = NAV350_MAX_RANGE_M
    rssi: FloatArray | None = None
    device_pose: DevicePose | None = None
    reflectors: tuple[ReflectorObservation, ...] = ()

    @property
    def n(self) -> int:
        return int(self.ranges.shape[0])

    def angles(self) -> FloatArray:
        return self.angle_start + self.angle_step * np.arange(self.n, dtype=np.float64)

    def beam_times(self) -> FloatArray:
        """Seconds after ``stamp_ms`` at which each beam was measured."""
        return self.time_increment * np.arange(self.n, dtype=np.float64)

    def duration(self) -> float:
        return self.time_increment * max(self.n - 1, 0)


@dataclass(slots=True)
class PoseEstimate:
    """What a localizer says about one frame.

    ``pose`` refers to the instant ``stamp_ms`` of the frame's first beam (design.md).
    ``covariance`` is over (x, y, theta) in SI units. ``crlb`` is the Cramér–Rao bound of the
    frame's geometry when the localizer computed it.
    """

    pose: Pose2D | None
    covariance: FloatArray | None
    status: PoseStatus
    quality: float = 0.0
    matched_ratio: float = 0.0
    stamp_ms: int = 0
    reason: str | None = None
    degenerate: bool = False
    crlb: FloatArray | None = None
    method: str = "default"
    iterations: int = 0
    ambiguous: bool = False
    extras: dict[str, float] = field(default_factory=dict)

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.pose, self.covariance, self.status, self.quality,
                            self.matched_ratio, self.stamp_ms, self.reason, self.degenerate,
                            self.crlb, self.method, self.iterations, self.ambiguous, self.extras)


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def wrap_angles(a: FloatArray) -> FloatArray:
    """Vectorised :func:`wrap_angle`."""
    w = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)
