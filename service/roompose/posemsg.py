"""The pose message of design.md (REST, WebSocket, MQTT ``roompose/…/pose``, ``localize`` lines).

Pure: builds a JSON-ready dict from a :class:`PoseEstimate`. NaN/inf never leave the service:
non-finite numbers become ``null``.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from typing import Any

from roompose.core.types import DevicePose, PoseEstimate


def iso_utc(t: float) -> str:
    """UTC ISO 8601 with millisecond precision and a ``Z`` suffix."""
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def _finite(v: float | None, nd: int = 6) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return round(float(v), nd)


def pose_message(
    est: PoseEstimate,
    *,
    sensor: str,
    seq: int,
    stamp: float,
    room_id: str | None,
    latency_ms: float | None = None,
    device: DevicePose | None = None,
) -> dict[str, Any]:
    """Build the pose message. ``stamp`` is the wall-clock time (UNIX seconds) of the scan start."""
    msg: dict[str, Any] = {
        "sensor": sensor,
        "seq": seq,
        "stamp": iso_utc(stamp),
        "sensor_ts_ms": int(est.stamp_ms),
        "x": None,
        "y": None,
        "theta": None,
        "covariance": None,
        "quality": _finite(est.quality, 4) or 0.0,
        "status": est.status,
        "room_id": room_id,
        "matched_ratio": _finite(est.matched_ratio, 4) or 0.0,
        "latency_ms": _finite(latency_ms, 3),
    }
    if est.pose is not None:
        msg["x"] = _finite(est.pose.x)
        msg["y"] = _finite(est.pose.y)
        msg["theta"] = _finite(est.pose.theta)
    if est.covariance is not None:
        msg["covariance"] = [[_finite(float(v), 12) for v in row] for row in est.covariance]
    if est.reason:
        msg["reason"] = est.reason
    if est.degenerate:
        msg["degenerate"] = True
    if est.ambiguous:
        msg["ambiguous"] = True
    if device is not None:
        msg["device"] = {
            "x": _finite(device.x),
            "y": _finite(device.y),
            "theta": _finite(device.theta),
            "reflectors_used": device.reflectors_used,
        }
    return msg
