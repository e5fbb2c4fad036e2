"""The vehicle velocity handed to the NAV-350 (``mNPOSSetSpeed``) from odometry samples.

Velocity samples go as they are; cumulative pose samples are differenced (the step between two
successive poses, in the earlier pose's vehicle frame, over their time apart). Used by the
service pipeline and by ``roompose record --odometry``.
"""

from __future__ import annotations

from roompose.core.geom import between
from roompose.core.types import Pose2D
from roompose.nav350 import SetSpeedRequest, speed_request


class SpeedFeed:
    def __init__(self) -> None:
        self._last_pose: tuple[int, Pose2D] | None = None

    def request_for(
        self,
        stamp_ms: int,
        pose: Pose2D | None = None,
        twist: tuple[float, float, float] | None = None,
    ) -> SetSpeedRequest | None:
        """The request for an *accepted* sample; None when no velocity follows from it yet."""
        if pose is not None:
            prev, self._last_pose = self._last_pose, (stamp_ms, pose)
            if prev is None or stamp_ms <= prev[0]:
                return None
            dt_s = (stamp_ms - prev[0]) / 1000.0
            d = between(prev[1].as_array(), pose.as_array())
            twist = (float(d[0]) / dt_s, float(d[1]) / dt_s, float(d[2]) / dt_s)
        if twist is None:
            return None
        try:
            return speed_request(*twist, stamp_ms)
        except ValueError:  # not finite: the buffer rejects those before we get here
            return None


__all__ = ["SpeedFeed"]
