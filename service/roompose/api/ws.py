"""``WS /api/v1/ws/poses?sensor=``: pose messages as produced, latest-value per client.

Each client has its own bus subscription holding at most the newest unsent pose per sensor,
so a slow client skips poses instead of slowing the pipeline or other clients.
"""

from __future__ import annotations

import asyncio
import contextlib
import json

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect

from roompose.api.auth import ws_allowed

router = APIRouter(tags=["stream"])


@router.websocket("/ws/poses")
async def pose_stream(
    ws: WebSocket,
    sensor: str | None = Query(default=None, description="Only this sensor's poses"),
) -> None:
    svc = ws.app.state.service
    # Accept first, then close with an application code: a browser sees the code and reason
    # (a refused handshake only shows as a generic failure).
    await ws.accept()
    if not ws_allowed(ws):
        await ws.close(code=4401, reason="a valid bearer token is required")
        return
    if svc is None or (sensor is not None and sensor not in svc.pipelines):
        await ws.close(code=4404, reason=f"unknown sensor {sensor!r}")
        return
    sub = svc.bus.subscribe(sensor)
    svc.ws_clients += 1

    async def pump() -> None:
        async for msg in sub:
            await ws.send_text(json.dumps(msg.to_json(), separators=(",", ":")))

    async def drain() -> None:
        # Reading notices the client going away; anything it sends is ignored.
        with contextlib.suppress(WebSocketDisconnect):
            while True:
                await ws.receive_text()

    try:
        # Send the current pose(s) first so a client sees something at once.
        for p in svc.pipelines.values():
            if sensor is None or p.id == sensor:
                m = p.current_pose()
                if m is not None:
                    await ws.send_text(json.dumps(m.to_json(), separators=(",", ":")))
        tasks = [asyncio.create_task(pump()), asyncio.create_task(drain())]
        _done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in pending:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        sub.close()
        svc.ws_clients -= 1
