"""The pose message of design.md (REST, WebSocket, MQTT ``roompose/…/pose``, ``localize`` lines).

One frozen type from the pipeline to every output; :meth:`PoseMessage.to_json` makes the wire
form only at the edge. The HTTP API's schema is generated from these dataclasses (pydantic
reads the ``Field`` annotations), so the documented shape and the produced one cannot drift.
NaN/inf never leave the service: non-finite numbers become ``None`` (JSON ``null``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Annotated, Any, cast, get_args

from pydantic import Field

from roompose.core.types import DevicePose, PoseEstimate, PoseStatus
from roompose.poses.timefmt import iso_utc

#: ``covariance`` rows as sent: three rows of three, ``None`` where not finite.
CovarianceRows = tuple[tuple[float | None, ...], ...]


@dataclass(frozen=True, slots=True)
class DeviceOut:
    """The NAV-350's own reflector pose of the same scan (room frame of its layout)."""

    x: float | None
    y: float | None
    theta: float | None
    reflectors_used: int | None = None

    def to_json(self) -> dict[str, Any]:
        return {"x": self.x, "y": self.y, "theta": self.theta,
                "reflectors_used": self.reflectors_used}


@dataclass(frozen=True, slots=True)
class PoseMessage:
    """The pose message of design.md (also on the WebSocket and MQTT)."""

    sensor: str
    seq: int
    stamp: Annotated[
        str, Field(description="UTC ISO 8601 with `Z`: the instant of the scan's start.")
    ]
    sensor_ts_ms: Annotated[int, Field(description="Device clock (ms) of the scan's first beam.")]
    x: Annotated[float | None, Field(description="Vehicle x in the room frame (m).")]
    y: Annotated[float | None, Field(description="Vehicle y in the room frame (m).")]
    theta: Annotated[float | None, Field(description="Vehicle heading (rad, (-pi, pi]).")]
    covariance: Annotated[
        CovarianceRows | None,
        Field(description="3x3 covariance over (x, y, theta), SI units."),
    ]
    quality: float
    status: PoseStatus
    room_id: Annotated[str | None, Field(description="Active room as `ID@VERSION`.")]
    matched_ratio: float
    latency_ms: Annotated[
        float | None, Field(description="Telegram received to pose on the bus (ms).")
    ]
    reason: Annotated[
        str | None, Field(description="Why the localizer gave this status, when it says; absent otherwise.")
    ] = None
    degenerate: Annotated[
        bool, Field(description="The scan constrains some direction poorly; absent when false.")
    ] = False
    ambiguous: Annotated[
        bool, Field(description="Another pose fits the scan about as well; absent when false.")
    ] = False
    device: DeviceOut | None = None

    def with_status(self, status: PoseStatus) -> PoseMessage:
        return replace(self, status=status)

    def position(self) -> tuple[float, float, float] | None:
        """(x m, y m, theta rad) when all three are finite, else ``None``."""
        x, y, th = self.x, self.y, self.theta
        if x is None or y is None or th is None:
            return None
        return (x, y, th)

    def to_wire(self) -> bytes:
        """:meth:`to_json` encoded compactly: the bytes REST and the history serve."""
        return json.dumps(self.to_json(), separators=(",", ":")).encode()

    def to_json(self) -> dict[str, Any]:
        """The wire form: key order and optional keys exactly as documented in design.md."""
        msg: dict[str, Any] = {
            "sensor": self.sensor,
            "seq": self.seq,
            "stamp": self.stamp,
            "sensor_ts_ms": self.sensor_ts_ms,
            "x": self.x,
            "y": self.y,
            "theta": self.theta,
            "covariance": None if self.covariance is None else [list(r) for r in self.covariance],
            "quality": self.quality,
            "status": self.status,
            "room_id": self.room_id,
            "matched_ratio": self.matched_ratio,
            "latency_ms": self.latency_ms,
        }
        if self.reason:
            msg["reason"] = self.reason
        if self.degenerate:
            msg["degenerate"] = True
        if self.ambiguous:
            msg["ambiguous"] = True
        if self.device is not None:
            msg["device"] = self.device.to_json()
        return msg

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> PoseMessage:
        """The inverse of :meth:`to_json` (a pose another instance sent); raises KeyError,
        TypeError or ValueError on a document that is not one."""
        cov = d["covariance"]
        dev = d.get("device")
        status = str(d["status"])
        if status not in _STATUSES:
            raise ValueError(f"unknown status {status!r}")
        return cls(
            sensor=str(d["sensor"]), seq=int(d["seq"]), stamp=str(d["stamp"]),
            sensor_ts_ms=int(d["sensor_ts_ms"]),
            x=_opt_float(d["x"]), y=_opt_float(d["y"]), theta=_opt_float(d["theta"]),
            covariance=None if cov is None else tuple(
                tuple(_opt_float(v) for v in row) for row in cov
            ),
            quality=float(d["quality"]), status=cast(PoseStatus, status),
            room_id=None if d["room_id"] is None else str(d["room_id"]),
            matched_ratio=float(d["matched_ratio"]), latency_ms=_opt_float(d["latency_ms"]),
            reason=d.get("reason"), degenerate=bool(d.get("degenerate", False)),
            ambiguous=bool(d.get("ambiguous", False)),
            device=None if dev is None else DeviceOut(
                _opt_float(dev["x"]), _opt_float(dev["y"]), _opt_float(dev["theta"]),
                None if dev.get("reflectors_used") is None else int(dev["reflectors_used"]),
            ),
        )


_STATUSES = frozenset(get_args(PoseStatus))


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)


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
) -> PoseMessage:
    """Build the pose message. ``stamp`` is the wall-clock time (UNIX seconds) of the scan start."""
    pose = est.pose
    cov = est.covariance
    return PoseMessage(
        sensor=sensor,
        seq=seq,
        stamp=iso_utc(stamp),
        sensor_ts_ms=int(est.stamp_ms),
        x=None if pose is None else _finite(pose.x),
        y=None if pose is None else _finite(pose.y),
        theta=None if pose is None else _finite(pose.theta),
        covariance=None if cov is None else tuple(
            tuple(_finite(float(v), 12) for v in row) for row in cov
        ),
        quality=_finite(est.quality, 4) or 0.0,
        status=est.status,
        room_id=room_id,
        matched_ratio=_finite(est.matched_ratio, 4) or 0.0,
        latency_ms=_finite(latency_ms, 3),
        reason=est.reason or None,
        degenerate=bool(est.degenerate),
        ambiguous=bool(est.ambiguous),
        device=None if device is None else DeviceOut(
            _finite(device.x), _finite(device.y), _finite(device.theta), device.reflectors_used
        ),
    )
