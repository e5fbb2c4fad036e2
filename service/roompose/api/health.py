"""``/livez``, ``/readyz`` and ``/metrics`` (outside the API prefix, no token needed)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST

from roompose.api.schemas import Health, Readiness

router = APIRouter(tags=["health"])


@router.get("/livez", response_model=Health, summary="The process is alive")
async def livez() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Readiness,
    summary="Ready: sensors connected, rooms loaded, recent poses (and MQTT when configured)",
    responses={503: {"model": Readiness, "description": "Not ready (reasons per sensor)"}},
)
async def readyz(request: Request) -> JSONResponse:
    svc = request.app.state.service
    # ``mqtt`` is null when no MQTT output is composed (the documented Readiness shape)
    body = {"ready": False, "sensors": {}} if svc is None else svc.readiness()
    body.setdefault("mqtt", None)
    return JSONResponse(body, status_code=200 if body["ready"] else 503)


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
)
async def metrics(request: Request) -> Response:
    svc = request.app.state.service
    data = svc.metrics.render() if svc is not None else b""
    return Response(data, media_type=CONTENT_TYPE_LATEST)
