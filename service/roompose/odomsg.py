"""The odometry sample of REST ``POST /api/v1/sensors/{id}/odometry`` and MQTT
``roompose/{sensor}/odometry`` (one JSON shape for both; docs/odometry.md).

The edges validate the *shape* here (pydantic; a malformed body is a 422 or a counted MQTT
``odometry_malformed``) and hand :class:`OdometryInput` values to the one control port,
``Service.feed_odometry``. Values that are well-formed but bad (NaN, jumps, stamps going back)
are judged by the sensor's ``OdometryBuffer`` and come back as counted rejection reasons.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

#: Samples in one REST body or MQTT message at most (a 2 s burst at 500 Hz).
MAX_BATCH = 1000
U32_MAX = 2**32 - 1


@dataclass(frozen=True, slots=True)
class OdometryInput:
    """One sample as the control port takes it; exactly one stamp and one of pose / twist.

    ``stamp_ms`` is the sensor clock (ms); ``stamp_unix_s`` a wall-clock time that the
    sensor's pipeline converts with the clock offset it measures from the frames.
    ``pose`` is the cumulative odometry pose of the vehicle (x m, y m, theta rad, odom frame);
    ``twist`` its velocity (vx m/s, vy m/s in the vehicle frame, omega rad/s).
    """

    stamp_ms: int | None = None
    stamp_unix_s: float | None = None
    pose: tuple[float, float, float] | None = None
    twist: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class OdometryFeedResult:
    """What the control port did with a batch: counts and one reason (or None) per sample."""

    sensor: str
    accepted: int
    rejected: dict[str, int]
    results: tuple[str | None, ...]


class OdometrySampleIn(BaseModel):
    """One odometry sample: a stamp and either ``vx, vy, omega`` or ``x, y, theta``."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"stamp": 1234567, "vx": 0.8, "vy": 0.0, "omega": 0.05},
                {"stamp": "2026-01-05T10:00:00.125Z", "x": 12.31, "y": -0.42, "theta": 0.61},
            ]
        },
    )

    stamp: int | datetime = Field(
        description="Integer: ms of the sensor clock (the scans' `sensor_ts_ms` clock, u32). "
        "String: ISO 8601 time (UTC when it has no offset), converted to the sensor clock "
        "with the offset the service measures from the sensor's frames."
    )
    vx: float | None = Field(default=None, description="Forward speed, vehicle frame (m/s).")
    vy: float | None = Field(
        default=None, description="Leftward speed, vehicle frame (m/s); 0 when omitted."
    )
    omega: float | None = Field(default=None, description="Yaw rate, counter-clockwise (rad/s).")
    x: float | None = Field(default=None, description="Cumulative odometry x (m, odom frame).")
    y: float | None = Field(default=None, description="Cumulative odometry y (m, odom frame).")
    theta: float | None = Field(
        default=None, description="Cumulative odometry heading (rad, odom frame)."
    )

    @field_validator("stamp", mode="before")
    @classmethod
    def _stamp_kind(cls, v: Any) -> Any:
        # Numbers would otherwise be read as Unix seconds by the datetime branch: only an
        # integer is a sensor stamp and only a string is a time.
        if isinstance(v, bool) or not isinstance(v, int | str):
            raise ValueError("stamp must be an integer (ms of the sensor clock) or an ISO 8601 time")
        if isinstance(v, int) and not 0 <= v <= U32_MAX:
            raise ValueError(f"a sensor-clock stamp is 0…{U32_MAX} ms")
        if isinstance(v, str):
            try:
                return datetime.fromisoformat(v.strip())
            except ValueError:
                raise ValueError(f"stamp {v!r} is not an ISO 8601 time") from None
        return v

    @model_validator(mode="after")
    def _one_kind(self) -> OdometrySampleIn:
        twist = (self.vx, self.vy, self.omega)
        pose = (self.x, self.y, self.theta)
        has_twist = any(v is not None for v in twist)
        has_pose = any(v is not None for v in pose)
        if has_twist and has_pose:
            raise ValueError("give either vx, vy, omega or x, y, theta, not both")
        if not has_twist and not has_pose:
            raise ValueError("give either vx, vy, omega (velocity) or x, y, theta (pose)")
        if has_twist and (self.vx is None or self.omega is None):
            raise ValueError("a velocity sample needs vx and omega (vy defaults to 0)")
        if has_pose and any(v is None for v in pose):
            raise ValueError("a pose sample needs x, y and theta")
        return self

    def to_input(self) -> OdometryInput:
        if isinstance(self.stamp, datetime):
            t = self.stamp if self.stamp.tzinfo is not None else self.stamp.replace(tzinfo=UTC)
            stamp_ms, unix = None, t.timestamp()
        else:
            stamp_ms, unix = int(self.stamp), None
        if self.vx is not None and self.omega is not None:
            twist = (float(self.vx), float(self.vy or 0.0), float(self.omega))
            return OdometryInput(stamp_ms, unix, twist=twist)
        assert self.x is not None and self.y is not None and self.theta is not None
        return OdometryInput(stamp_ms, unix, pose=(float(self.x), float(self.y), float(self.theta)))


class OdometryIn(BaseModel):
    """A batch ``{"samples": [...]}``; a single sample object is accepted as a batch of one."""

    model_config = ConfigDict(extra="forbid")

    samples: list[OdometrySampleIn] = Field(
        min_length=1, max_length=MAX_BATCH, description="Samples, oldest first."
    )

    @model_validator(mode="before")
    @classmethod
    def _single(cls, data: Any) -> Any:
        if isinstance(data, dict) and "samples" not in data:
            return {"samples": [data]}
        return data

    def to_inputs(self) -> list[OdometryInput]:
        return [s.to_input() for s in self.samples]


class OdometryOut(BaseModel):
    sensor: str
    accepted: int = Field(description="Samples taken into the sensor's odometry buffer.")
    rejected: dict[str, int] = Field(description="Rejected samples of this request, by reason.")
    results: list[str | None] = Field(
        description="Per sample, in order: null = accepted, else the rejection reason."
    )

    @staticmethod
    def of(r: OdometryFeedResult) -> OdometryOut:
        return OdometryOut(
            sensor=r.sensor, accepted=r.accepted, rejected=dict(r.rejected), results=list(r.results)
        )


def parse_odometry_json(data: bytes | str) -> list[OdometryInput]:
    """Validate an MQTT payload; raises ``pydantic.ValidationError`` (a ``ValueError``)."""
    return OdometryIn.model_validate_json(data).to_inputs()


def describe_error(exc: Exception) -> str:
    """The first problem of a validation error as ``path: message``."""
    errors = getattr(exc, "errors", None)
    if callable(errors):
        errs = errors()
        if errs:
            loc = ".".join(str(p) for p in errs[0].get("loc", ()))
            return f"{loc}: {errs[0].get('msg')}" if loc else str(errs[0].get("msg"))
    return str(exc)


__all__ = [
    "MAX_BATCH",
    "OdometryFeedResult",
    "OdometryIn",
    "OdometryInput",
    "OdometryOut",
    "OdometrySampleIn",
    "describe_error",
    "parse_odometry_json",
]
