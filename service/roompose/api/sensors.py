"""Sensors and their poses: latest (all / one), bounded history, initial pose, active room,
odometry input."""

from __future__ import annotations

import json
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Query, Request
from fastapi.responses import Response

from roompose.api import auth
from roompose.api.deps import service
from roompose.api.forward import at_owner
from roompose.api.schemas import (
    ActiveRoomOut,
    ErrorOut,
    InitialPoseIn,
    InitialPoseOut,
    RoomActivateIn,
)
from roompose.errors import InputError
from roompose.odomsg import OdometryIn, OdometryOut
from roompose.poses import PoseMessage, SensorStatus
from roompose.runtime.service import Service

router = APIRouter(tags=["sensors"], dependencies=[auth.viewer])
Svc = Annotated[Service, Depends(service)]
SensorId = Annotated[str, Path(min_length=1, max_length=64, description="Sensor id")]
_404: dict[int | str, dict[str, Any]] = {404: {"model": ErrorOut, "description": "Unknown sensor"}}


def _json(body: Any) -> Response:
    # Built from the typed values directly: skip response-model validation on the hot path.
    return Response(json.dumps(body, separators=(",", ":")), media_type="application/json")


@router.get("/sensors", response_model=list[SensorStatus], summary="All configured sensors")
async def list_sensors(svc: Svc) -> Response:
    return _json([p.status().to_json() for p in svc.pipelines.values()])


@router.get("/sensors/{sensor_id}", response_model=SensorStatus, responses=_404)
async def get_sensor(sensor_id: SensorId, svc: Svc) -> Response:
    return _json(svc.pipeline(sensor_id).status().to_json())


@router.get(
    "/poses", response_model=list[PoseMessage], summary="Latest pose of every sensor that has one"
)
async def latest_poses(svc: Svc) -> Response:
    return Response(latest_poses_json(svc), media_type="application/json")


def latest_poses_json(svc: Service) -> bytes:
    """The body of ``GET /poses`` (also served by :class:`roompose.api.app.PosesFastPath`)."""
    # Each pose's JSON was encoded once when it was produced: join, do not re-encode.
    parts = [b for p in svc.pipelines.values() if (b := p.current_pose_json()) is not None]
    return b"[" + b",".join(parts) + b"]"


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
    return _json(m.to_json())


_PAGE_HEADERS: dict[str, Any] = {
    "X-Next-Cursor": {
        "description": "Pass as `after` to get the poses that follow this page, none skipped "
        "or repeated (also in `Link: <…>; rel=\"next\"`).",
        "schema": {"type": "string"},
    },
    "X-History-Gap": {
        "description": "`true` when poses after `after` were evicted from the bounded history "
        "before this call (poll more often or with a larger `limit`).",
        "schema": {"type": "string", "enum": ["true", "false"]},
    },
}


@router.get(
    "/sensors/{sensor_id}/poses",
    response_model=list[PoseMessage],
    summary="Pose history, paged forward (oldest first)",
    description="Without `since` / `after`: the newest `limit` poses. With `since`: the first "
    "`limit` poses stamped after it. With `after` (the `X-Next-Cursor` of the previous page): "
    "the first `limit` poses after that page. Follow the cursor to read every pose once.",
    responses={**_404, 200: {"headers": _PAGE_HEADERS}},
)
async def pose_history(
    sensor_id: SensorId,
    svc: Svc,
    request: Request,
    since: Annotated[
        datetime | None, Query(description="Start after this instant (`stamp`, ISO 8601)")
    ] = None,
    after: Annotated[
        str | None,
        Query(max_length=64, description="Cursor from a previous page's `X-Next-Cursor`"),
    ] = None,
    limit: Annotated[int, Query(ge=1, le=100_000, description="Page size")] = 100,
) -> Response:
    if since is not None and after is not None:
        raise InputError("pass either since or after, not both")
    page = svc.pipeline(sensor_id).poses_page(since=since, after=after, limit=limit)
    link = request.url.remove_query_params(["since", "after"]).include_query_params(
        after=page.next, limit=limit
    )
    headers = {
        "X-Next-Cursor": page.next,
        "X-History-Gap": "true" if page.gap else "false",
        "Link": f'<{link.path}?{link.query}>; rel="next"',
    }
    return Response(page.body, media_type="application/json", headers=headers)


#: What the owner-only routes answer besides their own (with ``cluster:``).
_OWNER_ONLY: dict[int | str, dict[str, Any]] = {
    200: {"headers": {
        "X-Roompose-Instance": {
            "description": "With `cluster`: the instance that carried the command out.",
            "schema": {"type": "string"},
        },
        "X-Roompose-Forwarded-By": {
            "description": "With `cluster`, when the command was forwarded: the instance "
            "that received it and forwarded it to the owner.",
            "schema": {"type": "string"},
        },
    }},
    503: {"model": ErrorOut, "description": "With `cluster`: the instance polling the sensor "
          "did not answer the forwarded command in time (`owner_unreachable`)"},
}
_FORWARDED = (
    " With `cluster`, any instance takes it: one that does not poll the sensor forwards it "
    "to the one that does (once) and returns that instance's answer, which names it in "
    "`X-Roompose-Instance` (the forwarding instance in `X-Roompose-Forwarded-By`). 409 while "
    "no live instance polls the sensor, or for a forwarded command that reached a non-owner."
)


@router.post(
    "/sensors/{sensor_id}/initial-pose",
    response_model=InitialPoseOut,
    summary="Seed tracking from a known vehicle pose",
    description="The pose of the vehicle in the active room's frame." + _FORWARDED,
    dependencies=[auth.operator],
    responses={**_404, **_OWNER_ONLY,
               409: {"model": ErrorOut,
                     "description": "No room active, or no instance polls it now"}},
)
async def initial_pose(
    sensor_id: SensorId, body: InitialPoseIn, svc: Svc, request: Request
) -> InitialPoseOut | Response:
    if (answer := await at_owner(request, svc, sensor_id)) is not None:
        return answer
    await svc.set_initial_pose(
        sensor_id, body.x, body.y, body.theta, body.sigma_xy, body.sigma_theta
    )
    return InitialPoseOut(sensor=sensor_id, accepted=True)


@router.put(
    "/sensors/{sensor_id}/room",
    response_model=ActiveRoomOut,
    summary="Activate a stored room for a sensor (switches between two frames)",
    description="The track restarts in the room's frame." + _FORWARDED,
    dependencies=[auth.operator],
    responses={404: {"model": ErrorOut, "description": "Unknown sensor or room"},
               **_OWNER_ONLY,
               409: {"model": ErrorOut, "description": "No instance polls this sensor now"}},
)
async def activate_room(
    sensor_id: SensorId, body: RoomActivateIn, svc: Svc, request: Request
) -> ActiveRoomOut | Response:
    if (answer := await at_owner(request, svc, sensor_id)) is not None:
        return answer
    ref = await svc.activate_room(sensor_id, body.room_id)
    return ActiveRoomOut(sensor=sensor_id, room_id=ref)


@router.post(
    "/sensors/{sensor_id}/odometry",
    response_model=OdometryOut,
    summary="Feed the vehicle's odometry (one sample or a batch); see docs/odometry.md",
    description="Each sample: `stamp` (integer ms of the sensor clock, or an ISO 8601 time) "
    "and either `vx, vy, omega` (vehicle frame, m/s and rad/s) or a cumulative odometry pose "
    "`x, y, theta` (m, rad). A malformed body is a 422; samples that are well-formed but "
    "bad (not finite, stamps going back, jumps) are counted in `rejected` with their reason."
    + _FORWARDED,
    dependencies=[auth.operator],
    responses={**_404, **_OWNER_ONLY,
               409: {"model": ErrorOut, "description": "No instance polls this sensor now"}},
)
async def feed_odometry(
    sensor_id: SensorId, body: OdometryIn, svc: Svc, request: Request
) -> OdometryOut | Response:
    if (answer := await at_owner(request, svc, sensor_id)) is not None:
        return answer
    return OdometryOut.of(svc.feed_odometry(sensor_id, body.to_inputs()))
