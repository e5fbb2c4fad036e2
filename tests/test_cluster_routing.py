"""Commands routed to the owner: the pure decision, and the forwarder over real sockets (an
HTTP server that answers, one that accepts and never answers, a closed port)."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest
import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import JSONResponse
from starlette.routing import Route
from tests.helpers.service import wait_for

from roompose.api.forward import Forwarder
from roompose.cluster.routing import (
    FORWARDED_BY,
    INSTANCE,
    Forward,
    Local,
    Refuse,
    route_command,
)
from roompose.errors import OwnerUnreachable


def decide(**kw: Any) -> Any:
    args: dict[str, Any] = {"me": "a", "owns": False, "owner": "b", "owner_url": "http://b:1",
                            "forwarded": False}
    args.update(kw)
    return route_command("fl-01", **args)


def test_the_owner_acts_forwarded_or_not() -> None:
    assert decide(owns=True) == Local()
    assert decide(owns=True, forwarded=True) == Local()


def test_a_non_owner_forwards_to_the_live_owner() -> None:
    assert decide() == Forward("b", "http://b:1")


def test_a_forwarded_command_at_a_non_owner_is_refused_naming_its_view() -> None:
    r = decide(forwarded=True)
    assert isinstance(r, Refuse)
    assert "b at http://b:1" in r.reason and "forwarded" in r.reason


@pytest.mark.parametrize(
    "kw",
    [{"owner": None, "owner_url": None},  # no owner yet
     {"owner": "b", "owner_url": None},   # its heartbeat lapsed: not among the live
     {"owner": "a", "owner_url": "http://a:1"}],  # our own lease just lapsed
)
def test_no_live_owner_is_a_refusal_not_a_forward(kw: dict[str, Any]) -> None:
    assert isinstance(decide(**kw), Refuse)


# --- the forwarder, over real sockets ------------------------------------------------------

SEEN: list[dict[str, Any]] = []


async def _echo(request: Request) -> JSONResponse:
    SEEN.append({"method": request.method, "path": request.url.path,
                 "query": request.url.query, "body": await request.body(),
                 "headers": dict(request.headers)})
    return JSONResponse({"error": "conflict", "detail": "x"}, status_code=409,
                        headers={INSTANCE: "owner-1", "Retry-After": "7", "X-Other": "no"})


@contextlib.asynccontextmanager
async def http_server() -> AsyncIterator[str]:
    app = Starlette(routes=[Route("/{p:path}", _echo, methods=["GET", "PUT", "POST"])])
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    task = asyncio.create_task(server.serve(sockets=[sock]))
    try:
        await wait_for(lambda: server.started, timeout=30)
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 30)
        sock.close()


async def test_the_owners_status_body_and_name_come_back_with_the_callers_token() -> None:
    SEEN.clear()
    fwd = Forwarder("a", 5.0)
    try:
        async with http_server() as url:
            a = await fwd.send(
                Forward("owner-1", url + "/"), "PUT", "/api/v1/sensors/fl-01/room", "x=1",
                b'{"room_id":"r"}',
                {"authorization": "Bearer t0k", "content-type": "application/json",
                 "cookie": "c", "origin": "http://evil"},
            )
    finally:
        await fwd.close()
    assert a.status == 409 and b'"conflict"' in a.body
    h = dict(a.headers)
    assert h[INSTANCE.lower()] == "owner-1" and h[FORWARDED_BY.lower()] == "a"
    assert h["retry-after"] == "7" and "x-other" not in h
    (req,) = SEEN
    assert (req["method"], req["path"], req["query"]) == ("PUT", "/api/v1/sensors/fl-01/room", "x=1")
    assert req["body"] == b'{"room_id":"r"}'
    assert req["headers"]["authorization"] == "Bearer t0k"
    assert req["headers"][FORWARDED_BY.lower()] == "a"
    # Only what the owner needs: not the caller's cookies nor its Origin.
    assert "cookie" not in req["headers"] and "origin" not in req["headers"]
    assert fwd.forwarded == 1 and fwd.failed == 0


async def test_an_owner_that_accepts_and_never_answers_is_unreachable_after_the_timeout() -> None:
    held: list[asyncio.StreamWriter] = []

    async def silent(_r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        held.append(w)  # read nothing, answer nothing (a frozen process's socket)

    server = await asyncio.start_server(silent, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    fwd = Forwarder("a", 0.5)
    t0 = time.monotonic()
    try:
        with pytest.raises(OwnerUnreachable) as exc:
            await fwd.send(Forward("b", f"http://127.0.0.1:{port}"), "POST", "/x", "", b"{}",
                           {})
    finally:
        took = time.monotonic() - t0
        await fwd.close()
        for w in held:
            w.close()
        server.close()
    assert exc.value.owner == "b" and str(port) in exc.value.url
    assert "no answer" in str(exc.value)
    assert took < 10  # bounded by the timeout, not by the silent peer (a hang bound only)
    assert fwd.failed == 1


async def test_an_owner_whose_port_is_closed_is_unreachable() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again on leaving: nothing listens there
    fwd = Forwarder("a", 2.0)
    try:
        with pytest.raises(OwnerUnreachable, match="ConnectError"):
            await fwd.send(Forward("b", f"http://127.0.0.1:{port}"), "PUT", "/x", "", b"", {})
    finally:
        await fwd.close()
