"""The latest scan of a sensor in the room frame (what the operator page draws over the room)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Path, Query, Request
from pydantic import BaseModel, Field

from roompose.api import auth
from roompose.api.deps import service
from roompose.api.schemas import ErrorOut
from roompose.runtime.scanwatch import WATCH_S, ScanWatch
from roompose.runtime.service import Service

router = APIRouter(tags=["sensors"], dependencies=[auth.viewer])
Svc = Annotated[Service, Depends(service)]
SensorId = Annotated[str, Path(min_length=1, max_length=64, description="Sensor id")]
#: A first request waits this long for a scan and the pose after it (two frames, 250 ms).
FIRST_WAIT_S = 1.0


class PoseOut(BaseModel):
    x: float = Field(description="m, room frame")
    y: float = Field(description="m, room frame")
    theta: float = Field(description="rad, room frame, (−π, π]")


class ScanOut(BaseModel):
    sensor: str
    seq: int = Field(description="`seq` of the pose this scan was localized to (one before the latest)")
    stamp: str = Field(description="UTC ISO 8601 of the scan (as in the pose message)")
    sensor_ts_ms: int = Field(description="Device clock of the scan's start")
    room_id: str = Field(description="The room (`ID@VERSION`) whose frame the points are in")
    status: str = Field(description="The pose's status")
    pose: PoseOut = Field(description="The vehicle pose the points were transformed by")
    sensor_pose: PoseOut = Field(description="That pose with the sensor mounting applied")
    points: list[tuple[float, float]] = Field(
        description="Valid returns in the room frame, metres (mm resolution), evenly "
        "decimated to at most `max_points`, de-skewed by the motion between this pose and "
        "the next one (the pose at the scan's end)"
    )
    returns: int = Field(description="Valid returns in the scan before decimation")
    decimation: int = Field(description="Every `decimation`-th return is in `points`")


def _watch(request: Request, svc: Service) -> ScanWatch:
    w: ScanWatch | None = getattr(request.app.state, "scan_watch", None)
    if w is None or w.pipelines is not svc.pipelines:  # a new service (restart in tests)
        w = ScanWatch(svc.pipelines)
        request.app.state.scan_watch = w
    return w


@router.get(
    "/sensors/{sensor_id}/scan",
    response_model=ScanOut,
    summary="The latest localized scan, in the room frame",
    description=(
        "The scan before the sensor's latest pose, mapped into the room frame by its own pose "
        "and de-skewed by the motion up to the latest pose (so it is one frame, 125 ms, "
        "behind). "
        f"Only sensors asked for in the last {WATCH_S:g} s keep their scans, so the first "
        "request may wait one frame; poll it (a few times a second at most: it changes once "
        "per pose). 404 until the sensor has two positioned poses in its room."
    ),
    responses={404: {"model": ErrorOut, "description": "Unknown sensor, or no localized scan yet"}},
)
async def latest_scan(
    sensor_id: SensorId,
    svc: Svc,
    request: Request,
    max_points: Annotated[int, Query(ge=1, le=1440, description="At most this many points")] = 1440,
) -> dict[str, Any]:
    svc.pipeline(sensor_id)  # 404 for an unknown sensor
    r = await _watch(request, svc).wait_latest(sensor_id, max_points, FIRST_WAIT_S)
    if r is None:
        raise HTTPException(404, f"sensor {sensor_id!r} has no localized scan yet")
    return {
        "sensor": r.sensor, "seq": r.seq, "stamp": r.stamp, "sensor_ts_ms": r.sensor_ts_ms,
        "room_id": r.room_id, "status": r.status,
        "pose": dict(zip(("x", "y", "theta"), r.T_room_vehicle, strict=True)),
        "sensor_pose": dict(zip(("x", "y", "theta"), r.T_room_sensor, strict=True)),
        "points": np.round(r.points, 3).tolist(),
        "returns": r.returns, "decimation": r.decimation,
    }
