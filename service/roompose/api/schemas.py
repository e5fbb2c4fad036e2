"""Pydantic models of the HTTP API (requests, responses, errors); they make the OpenAPI file."""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

SurveyState = Literal["recording", "building", "done", "failed", "cancelled"]


class ErrorOut(BaseModel):
    error: str = Field(description="Machine-readable error code, e.g. `not_found`.")
    detail: str = Field(description="Human-readable reason.")
    path: str | None = Field(
        default=None, description="JSON path of the offending value (room validation)."
    )
    owner: str | None = Field(
        default=None, description="`owner_unreachable`: the instance polling the sensor."
    )
    owner_url: str | None = Field(
        default=None, description="`owner_unreachable`: its advertised URL (`cluster.advertise_url`)."
    )


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be finite")
    return v


class InitialPoseIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    x: float = Field(ge=-1000, le=1000, description="Vehicle x in the room frame (m).")
    y: float = Field(ge=-1000, le=1000, description="Vehicle y in the room frame (m).")
    theta: float = Field(ge=-100, le=100, description="Vehicle heading (rad).")
    sigma_xy: float = Field(default=0.25, gt=0, le=100, description="Position uncertainty (m).")
    sigma_theta: float = Field(default=0.1, gt=0, le=10, description="Heading uncertainty (rad).")

    _fin = field_validator("x", "y", "theta", "sigma_xy", "sigma_theta")(_finite)


class RoomActivateIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    room_id: str = Field(
        min_length=1, max_length=200, description="Stored room `ID` (latest) or `ID@VERSION`."
    )


class ActiveRoomOut(BaseModel):
    sensor: str
    room_id: str = Field(description="The activated room as `ID@VERSION`.")


class InitialPoseOut(BaseModel):
    sensor: str
    accepted: bool


class RoomInfo(BaseModel):
    id: str
    ref: str = Field(description="`ID@VERSION`: names exactly this version everywhere.")
    name: str
    version: int
    checksum: str = Field(description="SHA-256 of the canonical document.")
    created: str
    source: str = Field(description="`upload`, `survey` or `builtin`.")
    active_for: list[str] = Field(default_factory=list, description="Sensors with it active.")


class RoomOut(RoomInfo):
    document: dict[str, Any] = Field(description="The `roompose.room/1` document.")


class SurveyIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    sensor: str = Field(min_length=1, max_length=64, description="Sensor whose frames to record.")
    name: str = Field(min_length=1, max_length=200, description="Name of the room to build.")


class SurveyOut(BaseModel):
    id: str
    sensor: str
    name: str
    state: SurveyState
    frames: int = Field(description="Frames recorded so far.")
    coverage: float = Field(
        description="The recorded share (0..1) of a recommended 640-frame (80 s) drive."
    )
    boundary_coverage: float | None = Field(
        default=None,
        description="Once the builder reports: the share (0..1) of the room boundary the "
        "drive has seen (also the built room's `meta.coverage`); null before.",
    )
    progress: float = Field(description="Room build progress (0..1).")
    room_id: str | None = Field(description="The built room (`ID@VERSION`) once done.")
    error: str | None
    stage: str | None = Field(default=None, description="Builder stage while building.")
    created: str | None = Field(
        default=None, description="When it started (UTC ISO 8601; in `GET /surveys`)."
    )


class Health(BaseModel):
    status: str


class Readiness(BaseModel):
    ready: bool
    sensors: dict[str, dict[str, Any]]
    mqtt: dict[str, Any] | None
    store: dict[str, Any] | None = Field(
        default=None, description="`{ready, reason}` of the room store (the database)"
    )
