"""What both VDA 5050 payload modules share (pure): the mapping from a pose message to a
position, action states, errors and map entries. ``payloads`` (2.1) and ``payloads_v3``
(3.0) only rename and arrange these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from roompose.mqtt.integrity import DEFAULT_MAX_STD_M, position_std, vouched

#: ``deviationRange`` is this many standard deviations along the major axis of the
#: position covariance — about the 95 % extent along the worst direction.
DEVIATION_SIGMAS = 2.0


def finite(v: Any) -> float | None:
    """A finite float or None (bools and strings are not numbers here)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def wrap_pi(a: float) -> float:
    """Wrap to [-pi, pi] (VDA 5050 theta range)."""
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True, slots=True)
class Position:
    """A pose message as VDA 5050 sees it (both versions)."""

    x: float
    y: float
    theta: float
    map_id: str
    #: the integrity rule (:func:`roompose.mqtt.integrity.vouched`)
    localized: bool
    score: float | None = None
    deviation: float | None = None


def position(
    pose_msg: Mapping[str, Any],
    map_id: str | None = None,
    *,
    max_std_m: float = DEFAULT_MAX_STD_M,
) -> Position | None:
    """The position of a pose message; None when it has no finite pose (never made up)."""
    x, y, th = finite(pose_msg.get("x")), finite(pose_msg.get("y")), finite(pose_msg.get("theta"))
    if x is None or y is None or th is None:
        return None
    mid = map_id if map_id is not None else pose_msg.get("room_id")
    q = finite(pose_msg.get("quality"))
    std = position_std(pose_msg.get("covariance"))
    return Position(
        x=x,
        y=y,
        theta=wrap_pi(th),
        map_id=str(mid) if mid is not None else "",
        localized=vouched(pose_msg, max_std_m),
        score=min(1.0, max(0.0, q)) if q is not None else None,
        deviation=round(DEVIATION_SIGMAS * std, 6) if std is not None else None,
    )


@dataclass(slots=True)
class ActionState:
    """State of one instant action, for ``state`` (``actionStates`` / ``instantActionStates``)."""

    action_id: str
    #: VDA 5050 actionStatus: INITIALIZING | RUNNING | FINISHED | FAILED
    status: str
    description: str = ""
    action_type: str = "initPosition"


@dataclass(frozen=True, slots=True)
class VdaError:
    """One entry of ``state.errors``."""

    error_type: str
    level: str  # WARNING | FATAL (both versions know these two)
    description: str = ""
    references: tuple[tuple[str, str], ...] = field(default_factory=tuple)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"errorType": self.error_type, "errorLevel": self.level}
        if self.references:
            out["errorReferences"] = [
                {"referenceKey": k, "referenceValue": v} for k, v in self.references
            ]
        if self.description:
            out["errorDescription"] = self.description
        return out


#: ``errors`` entry while the latch of :mod:`roompose.mqtt.integrity` is up.
LOCALIZATION_ERROR = VdaError(
    "LOCALIZATION_ERROR",
    "FATAL",
    "roompose cannot determine the position (lost); do not drive on until it is localized again",
)


@dataclass(frozen=True, slots=True)
class MapEntry:
    """One stored room version as a VDA 5050 map: ``mapId`` = room id, ``mapVersion`` = version."""

    map_id: str
    map_version: str
    enabled: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            "mapId": self.map_id,
            "mapVersion": self.map_version,
            "mapStatus": "ENABLED" if self.enabled else "DISABLED",
        }


__all__ = [
    "DEVIATION_SIGMAS",
    "LOCALIZATION_ERROR",
    "ActionState",
    "MapEntry",
    "Position",
    "VdaError",
    "finite",
    "position",
    "wrap_pi",
]
