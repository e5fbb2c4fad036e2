"""Access to the running service from a request."""

from __future__ import annotations

from fastapi import HTTPException, Request

from roompose.runtime.service import Service


def service(request: Request) -> Service:
    svc: Service | None = request.app.state.service
    if svc is None or not svc.ready_event.is_set():
        raise HTTPException(503, "the service is starting")
    return svc
