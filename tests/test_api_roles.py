"""Roles, table-driven: every mutating route and the WebSocket, for no, a wrong, a viewer and an
operator token, on a real server with a real store.

Planted bug this catches (issue 18): ``DELETE /rooms/{id}`` without the operator-role
dependency let a viewer token delete rooms (204). Any mutating route that loses
``dependencies=[auth.operator]`` fails here, and a new mutating route that is not in the table
fails ``test_the_table_covers_every_mutating_route``.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from tests.conftest import free_port
from tests.helpers.service import box_room, running_server, sqlite_url
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from roompose.settings import Settings

OP = {"Authorization": "Bearer op-secret"}
VIEW = {"Authorization": "Bearer view-secret"}
WRONG = {"Authorization": "Bearer not-a-token"}
MUTATING = {"post", "put", "patch", "delete"}
UNAUTHORIZED = {"error": "unauthorized", "detail": "a valid bearer token is required"}
FORBIDDEN = {
    "error": "forbidden", "detail": "the viewer role may not do this; an operator token is needed"
}


@dataclass(frozen=True)
class Case:
    method: str
    #: OpenAPI path template; ``{survey}`` and ``{room}`` are filled in at run time.
    template: str
    path: str
    body: Any
    #: What the operator gets in the control run (in table order, which sets up the state).
    operator_status: int


# Operator control run, in this order, on a ghost sensor (configured, never connected) and the
# rooms ``roles`` and ``doomed`` plus one recording survey set up beforehand. Statuses measured
# on the current service: finish of a survey with 0 frames is 409 (the handler ran).
CASES = (
    Case("POST", "/api/v1/rooms", "/api/v1/rooms", box_room("roles-2"), 201),
    Case("PUT", "/api/v1/sensors/{sensor_id}/room", "/api/v1/sensors/ghost/room",
         {"room_id": "roles"}, 200),
    Case("POST", "/api/v1/sensors/{sensor_id}/initial-pose", "/api/v1/sensors/ghost/initial-pose",
         {"x": 0.5, "y": -0.25, "theta": 0.1}, 200),
    Case("POST", "/api/v1/sensors/{sensor_id}/odometry", "/api/v1/sensors/ghost/odometry",
         {"stamp": 5, "vx": 0.1, "omega": 0.0}, 200),
    Case("POST", "/api/v1/surveys/{survey_id}/finish", "/api/v1/surveys/{survey}/finish", None, 409),
    Case("POST", "/api/v1/surveys/{survey_id}/cancel", "/api/v1/surveys/{survey}/cancel", None, 200),
    Case("POST", "/api/v1/surveys", "/api/v1/surveys", {"sensor": "ghost", "name": "again"}, 201),
    Case("DELETE", "/api/v1/rooms/{room_id}", "/api/v1/rooms/doomed", None, 204),
)


@pytest.fixture
async def server(tmp_path) -> AsyncIterator[tuple[str, httpx.AsyncClient]]:
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        auth={"tokens": {"op-secret": "operator", "view-secret": "viewer"}},
        sensors=[{"id": "ghost", "host": "127.0.0.1", "port": free_port()}],
        pipeline={"workers": 1},
    )
    async with running_server(settings) as (url, _app), httpx.AsyncClient(
        base_url=url, timeout=30
    ) as c:
        yield url, c


async def _state(c: httpx.AsyncClient, survey: str) -> Any:
    """Everything a mutating call could change, as the operator sees it."""
    rooms = (await c.get("/api/v1/rooms", headers=OP)).json()
    sensor = (await c.get("/api/v1/sensors/ghost", headers=OP)).json()
    s = (await c.get(f"/api/v1/surveys/{survey}", headers=OP)).json()
    return (
        [(r["id"], r["version"]) for r in rooms],
        sensor["active_room"],
        (s["state"], s["frames"]),
    )


async def test_the_table_covers_every_mutating_route(server) -> None:
    _url, c = server
    spec = (await c.get("/openapi.json")).json()
    routes = {
        (m.upper(), p) for p, ops in spec["paths"].items() for m in ops if m in MUTATING
    }
    table = {(k.method, k.template) for k in CASES}
    assert routes == table, (
        "add the new mutating route to CASES in tests/test_api_roles.py "
        f"(missing {sorted(routes - table)}, stale {sorted(table - routes)})"
    )


async def test_every_mutating_route_needs_an_operator(server) -> None:
    _url, c = server
    for doc in (box_room("roles"), box_room("doomed")):
        assert (await c.post("/api/v1/rooms", json=doc, headers=OP)).status_code == 201
    r = await c.post("/api/v1/surveys", json={"sensor": "ghost", "name": "first"}, headers=OP)
    assert r.status_code == 201, r.text
    survey = r.json()["id"]
    before = await _state(c, survey)
    assert before == ([("doomed", 1), ("roles", 1)], None, ("recording", 0))

    refused: list[str] = []
    for k in CASES:
        path = k.path.format(survey=survey)
        for who, headers, status, body in (
            ("no token", {}, 401, UNAUTHORIZED),
            ("a wrong token", WRONG, 401, UNAUTHORIZED),
            ("a viewer", VIEW, 403, FORBIDDEN),
        ):
            r = await c.request(k.method, path, json=k.body, headers=headers)
            if r.status_code != status or r.json() != body:
                refused.append(f"{k.method} {path} by {who}: {r.status_code} {r.text[:120]}")
            if await _state(c, survey) != before:
                refused.append(f"{k.method} {path} by {who} changed the state")
                before = await _state(c, survey)
    assert refused == []

    # The control: the same calls with the operator token pass the role check and do their work.
    got = []
    for k in CASES:
        r = await c.request(k.method, k.path.format(survey=survey), json=k.body, headers=OP)
        got.append((k.method, k.template, r.status_code))
    assert got == [(k.method, k.template, k.operator_status) for k in CASES]
    rooms = (await c.get("/api/v1/rooms", headers=VIEW)).json()
    assert [(r["id"], r["version"]) for r in rooms] == [("roles", 1), ("roles-2", 1)]
    assert (await c.get("/api/v1/sensors/ghost", headers=VIEW)).json()["active_room"] == "roles@1"
    assert (await c.get(f"/api/v1/surveys/{survey}", headers=VIEW)).json()["state"] == "cancelled"


async def _ws_close_code(url: str, **kwargs: Any) -> int:
    with pytest.raises(ConnectionClosed) as ei:
        async with connect(url, **kwargs) as ws:
            await asyncio.wait_for(ws.recv(), 10)
    assert ei.value.rcvd is not None
    return ei.value.rcvd.code


async def test_websocket_needs_a_valid_token_of_either_role(server) -> None:
    url, _c = server
    ws = url.replace("http", "ws", 1) + "/api/v1/ws/poses"
    assert await _ws_close_code(ws) == 4401
    assert await _ws_close_code(ws + "?token=not-a-token") == 4401
    assert await _ws_close_code(ws, additional_headers=WRONG) == 4401
    # Only a bearer token counts: another scheme whose text after 7 characters is a valid token
    # is refused (mutation survivor: the scheme check of ws_allowed replaced by "always").
    basic = {"Authorization": "Basic  op-secret"}
    assert await _ws_close_code(ws + "?sensor=nope", additional_headers=basic) == 4401
    # A valid token gets past the check: an unknown sensor is then 4404, not 4401.
    assert await _ws_close_code(ws + "?sensor=nope&token=view-secret") == 4404
    assert await _ws_close_code(ws + "?sensor=nope", additional_headers=OP) == 4404
    # And the stream stays open for both roles (a ping is answered).
    for kwargs in ({"uri": ws + "?sensor=ghost&token=view-secret"},
                   {"uri": ws + "?sensor=ghost", "additional_headers": OP}):
        async with connect(**kwargs) as conn:
            await asyncio.wait_for(await conn.ping(), 10)
