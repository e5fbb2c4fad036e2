"""Sensors and their poses: latest (all / one), bounded history, initial pose, active room,
odometry input."""

from __future__ import annotations

import json
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Query
from fastapi.responses import Response

from roompose.api import auth
from roompose.api.deps import service
from roompose.api.schemas import (
    ActiveRoomOut,
    ErrorOut,
    InitialPoseIn,
    InitialPoseOut,
    PoseMessage,
    RoomActivateIn,
    SensorOut,
)
from roompose.odomsg import OdometryIn, OdometryOut
from roompose.runtime.service import Service

router = APIRouter(tags=["sensors"], dependencies=[auth.viewer])
Svc = Annotated[Service, Depends(service)]
SensorId = Annotated[str, Path(min_length=1, max_length=64, description="Sensor id")]
_404: dict[int | str, dict[str, Any]] = {404: {"model": ErrorOut, "description": "Unknown sensor"}}


def _json(body: Any) -> Response:
    # Poses are plain JSON-ready dicts already: skip response-model validation on the hot path.
    return Response(json.dumps(body, separators=(",", ":")), media_type="application/json")


@router.get("/sensors", response_model=list[SensorOut], summary="All configured sensors")
async def list_sensors(svc: Svc) -> Response:
    return _json([p.status() for p in svc.pipelines.values()])


@router.get("/sensors/{sensor_id}", response_model=SensorOut, responses=_404)
async def get_sensor(sensor_id: SensorId, svc: Svc) -> Response:
    return _json(svc.pipeline(sensor_id).status())


@router.get(
    "/poses", response_model=list[PoseMessage], summary="Latest pose of every sensor that has one"
)
async def latest_poses(svc: Svc) -> Response:
    out = []
    for p in svc.pipelines.values():
        m = p.current_pose()
        if m is not None:
            out.append(m)
    return _json(out)


@router.get(
    "/sensors/{sensor_id}/pose",
    response_model=PoseMessage,
    summary="Latest pose of one sensor (404 before the first)",
    responses=_404,
)
async def latest_pose(sensor_id: SensorId, svc: Svc) -> Response:
    m = svc.pipeline(sensor_id).current_pose()
    if m is None:
        raise HTTPException(404, f"sensor {sensor_id!r} has no pose yet")
    return _json(m)


@router.get(
    "/sensors/{sensor_id}/poses",
    response_model=list[PoseMessage],
    summary="Pose history (bounded; oldest first)",
    responses=_404,
)
async def pose_history(
    sensor_id: SensorId,
    svc: Svc,
    since: Annotated[
        datetime | None, Query(description="Only poses with a later `stamp` (ISO 8601)")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=100_000, description="At most this many (newest)")] = 100,
) -> Response:
    return Response(svc.pipeline(sensor_id).poses_since(since, limit), media_type="application/json")


@router.post(
    "/sensors/{sensor_id}/initial-pose",
    response_model=InitialPoseOut,
    summary="Seed tracking from a known vehicle pose",
    dependencies=[auth.operator],
    responses={**_404, 409: {"model": ErrorOut, "description": "No room active"}},
)
async def initial_pose(sensor_id: SensorId, body: InitialPoseIn, svc: Svc) -> InitialPoseOut:
    await svc.set_initial_pose(
        sensor_id, body.x, body.y, body.theta, body.sigma_xy, body.sigma_theta
    )
    return InitialPoseOut(sensor=sensor_id, accepted=True)


@router.put(
    "/sensors/{sensor_id}/room",
    response_model=ActiveRoomOut,
    summary="Activate a stored room for a sensor (switches between two frames)",
    dependencies=[auth.operator],
    responses={404: {"model": ErrorOut, "description": "Unknown sensor or room"}},
)
async def activate_room(sensor_id: SensorId, body: RoomActivateIn, svc: Svc) -> ActiveRoomOut:
    ref = await svc.activate_room(sensor_id, body.room_id)
    return ActiveRoomOut(sensor=sensor_id, room_id=ref)


@router.post(
    "/sensors/{sensor_id}/odometry",
    response_model=OdometryOut,
    summary="Feed the vehicle's odometry (one sample or a batch); see docs/odometry.md",
    description="Each sample: `stamp` (integer ms of the sensor clock, or an ISO 8601 time) "
    "and either `vx, vy, omega` (vehicle frame, m/s and rad/s) or a cumulative odometry pose "
    "`x, y, theta` (m, rad). A malformed body is a 422; samples that are well-formed but "
    "bad (not finite, stamps going back, jumps) are counted in `rejected` with their reason.",
    dependencies=[auth.operator],
    responses=_404,
)
async def feed_odometry(sensor_id: SensorId, body: OdometryIn, svc: Svc) -> OdometryOut:
    return OdometryOut.of(svc.feed_odometry(sensor_id, body.to_inputs()))
