"""When roompose vouches for a pose: the one rule behind VDA 5050 ``positionInitialized`` (2.1)
and ``localized`` (3.0), and the ``LOCALIZATION_ERROR`` latch. Pure.

Pose statuses: ``initializing | tracking | coasting | relocalizing | lost | stale``.
``tracking`` means this very scan was fitted and validated, so the pose is vouched for.
``coasting`` means this scan did not confirm the pose (carried by prediction: odometry or
constant velocity, with a covariance that grows): by default it is not vouched for, because a
pose labelled good must be one its scan confirmed. A site whose fleet manager would rather keep
driving through short gaps can set a bound (``mqtt.localized_max_std_m``): a coasting pose is
then vouched for while its position std stays below it, so a 2 cm guess still counts and a
50 cm one does not. Everything else is not vouched for.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

#: Default bound on the position standard deviation of a coasting pose (metres).
DEFAULT_MAX_STD_M = 0.0
#: The status that starts the ``LOCALIZATION_ERROR`` (FATAL) in ``state``.
LOST_STATUS = "lost"


def position_std(covariance: Any) -> float | None:
    """Standard deviation along the major axis of the x/y covariance (m); None if unusable."""
    if covariance is None:
        return None
    try:
        c = np.asarray(covariance, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        return None
    # Closed form on the symmetrised block, scaled so that entries near the float limit do not
    # overflow (LAPACK's eigvalsh may, depending on its path).
    a, d = float(c[0, 0]), float(c[1, 1])
    b = 0.5 * float(c[0, 1]) + 0.5 * float(c[1, 0])
    scale = max(abs(a), abs(b), abs(d))
    if scale == 0.0:
        return 0.0
    lam = scale * (0.5 * (a / scale + d / scale) + math.hypot(0.5 * (a / scale - d / scale), b / scale))
    if not math.isfinite(lam) or lam < 0.0:
        return None
    return math.sqrt(lam)


def vouched(pose_msg: Mapping[str, Any], max_std_m: float = DEFAULT_MAX_STD_M) -> bool:
    """True when the pose may be reported as initialized / localized (see the module doc).

    A coasting pose without a usable covariance is not vouched for: the bound cannot be
    checked, and a missing bound must not read as a tight one.
    """
    status = pose_msg.get("status")
    if status == "tracking":
        return True
    if status == "coasting":
        std = position_std(pose_msg.get("covariance"))
        return std is not None and std < max_std_m
    return False


class LocalizationErrorLatch:
    """Whether ``state`` carries ``LOCALIZATION_ERROR`` (FATAL) for one sensor.

    Raised when the localizer reports ``lost``; held through ``relocalizing`` and an
    unvouched ``coasting`` (the spec: "until localization is regained"); cleared by the first
    vouched pose.
    """

    __slots__ = ("active",)

    def __init__(self) -> None:
        self.active = False

    def update(self, pose_msg: Mapping[str, Any], max_std_m: float = DEFAULT_MAX_STD_M) -> bool:
        if pose_msg.get("status") == LOST_STATUS:
            self.active = True
        elif vouched(pose_msg, max_std_m):
            self.active = False
        return self.active


__all__ = ["DEFAULT_MAX_STD_M", "LOST_STATUS", "LocalizationErrorLatch", "position_std", "vouched"]
