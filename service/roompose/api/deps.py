"""Access to the running service from a request."""

from __future__ import annotations

from fastapi import HTTPException, Request

from roompose.runtime.service import Service


async def service(request: Request) -> Service:
    # async on purpose: FastAPI runs a plain ``def`` dependency in its thread pool, a thread
    # hop on every request of every route, and while the sensors keep the event loop busy each
    # hop waits for the GIL and for a core.
    svc: Service | None = request.app.state.service
    if svc is None or not svc.ready_event.is_set():
        raise HTTPException(503, "the service is starting")
    return svc
