"""A sensor's status as every reader sees it (``GET /sensors``, ``/metrics``): one frozen
type, JSON only at the edge (:meth:`SensorStatus.to_json`); the HTTP schema is generated from
these dataclasses, like the pose message's."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import Field

from roompose.core.types import PoseStatus


@dataclass(frozen=True, slots=True)
class OdometryStatus:
    """Odometry input counters of one sensor (docs/odometry.md)."""

    accepted: Annotated[int, Field(description="Samples taken into the sensor's odometry buffer.")]
    rejected: Annotated[
        Mapping[str, int], Field(description="Rejected samples by reason, since start.")
    ]
    frames_with_odometry: Annotated[
        int, Field(description="Published frames localized with odometry (not the unpublished "
                               "frames fitted before them: the sensor's `bridged`).")
    ]
    frames_without_odometry: Annotated[
        int, Field(description="Frames localized after odometry started whose stamp it did not cover.")
    ]
    frames_odometry_ignored: Annotated[
        int, Field(description="Frames with odometry that the localizer ignored: the odometry had "
                               "contradicted the scan on `odometry_distrust_frames` frames in a row "
                               "(8 by default) and had not yet agreed with it as long again "
                               "(docs/odometry.md).")
    ]
    last_stamp_ms: Annotated[
        int | None, Field(description="Sensor-clock stamp of the newest sample.")
    ]
    speeds_forwarded: Annotated[int, Field(description="Velocities handed on to the NAV-350.")]

    def to_json(self) -> dict[str, Any]:
        return {
            "accepted": self.accepted,
            "rejected": dict(self.rejected),
            "frames_with_odometry": self.frames_with_odometry,
            "frames_without_odometry": self.frames_without_odometry,
            "frames_odometry_ignored": self.frames_odometry_ignored,
            "last_stamp_ms": self.last_stamp_ms,
            "speeds_forwarded": self.speeds_forwarded,
        }


@dataclass(frozen=True, slots=True)
class SensorStatus:
    """One configured sensor: connection, counters, active room, latest pose status."""

    id: str
    host: str
    port: int
    dialect: str
    connected: bool
    connection: Annotated[
        Mapping[str, Any], Field(description="Sensor session state and counters.")
    ]
    mode: Annotated[Any, Field(description="Device operating mode when known.")]
    frames: int
    localized: int
    drops: int
    late: Annotated[
        int, Field(description="Frames dropped because they waited past `pipeline.frame_deadline_s`.")
    ]
    bridged: Annotated[
        int,
        Field(description="Frames not published (`late`, or among the ring's `drops`) but fitted "
              "with the next frame, so that it is predicted from one scan period back "
              "(`pipeline.bridge_late_frames`)."),
    ]
    undecodable: Annotated[
        int,
        Field(description="Scan answers that could not be decoded (malformed, or no scan in them), skipped."),
    ]
    errors: int
    reconnects: int
    active_room: str | None
    resumed_from: Annotated[
        tuple[float, float, float] | None,
        Field(description="The stored last good pose tracking resumed from at start."),
    ]
    status: Annotated[PoseStatus | None, Field(description="Status of the latest pose.")]
    poses_by_status: Mapping[str, int]
    odometry: Annotated[
        OdometryStatus | None, Field(description="Odometry input counters (docs/odometry.md).")
    ]
    last_pose_age_s: float | None
    owner: Annotated[
        str | None,
        Field(description="Instance polling this sensor (`cluster.instance_id`); null without "
              "a cluster."),
    ] = None

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "host": self.host,
            "port": self.port,
            "dialect": self.dialect,
            "connected": self.connected,
            "connection": dict(self.connection),
            "mode": self.mode,
            "frames": self.frames,
            "localized": self.localized,
            "drops": self.drops,
            "late": self.late,
            "bridged": self.bridged,
            "undecodable": self.undecodable,
            "errors": self.errors,
            "reconnects": self.reconnects,
            "active_room": self.active_room,
            "resumed_from": None if self.resumed_from is None else list(self.resumed_from),
            "status": self.status,
            "poses_by_status": dict(self.poses_by_status),
            "odometry": None if self.odometry is None else self.odometry.to_json(),
            "last_pose_age_s": self.last_pose_age_s,
            "owner": self.owner,
        }
