"""The HTTP API on a real server with a real SQLite store (no sensors needed here)."""

from __future__ import annotations

import asyncio
import copy
import json
from collections.abc import AsyncIterator

import httpx
import pytest
from tests.helpers.service import (
    box_room,
    database_url,
    metric_samples,
    running_server,
    sqlite_url,
)
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from roompose.settings import Settings


@pytest.fixture(params=["sqlite", "postgresql"])
async def api(request, tmp_path) -> AsyncIterator[httpx.AsyncClient]:
    async with database_url(request.param, tmp_path) as db:
        settings = Settings(
            database={"url": db},
            http={"max_upload_bytes": 64 * 1024},
            pipeline={"workers": 1},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            yield c


async def test_room_crud_and_versions(api: httpx.AsyncClient) -> None:
    r = await api.post("/api/v1/rooms", json=box_room("Hall A"))
    assert r.status_code == 201, r.text
    body = r.json()
    assert (body["id"], body["version"]) == ("hall-a", 1)
    doc2 = box_room("Hall A")
    doc2["landmarks"][0]["y"] = -2.0
    r2 = await api.post("/api/v1/rooms", json=doc2)
    assert r2.json()["version"] == 2 and r2.json()["checksum"] != body["checksum"]
    lst = (await api.get("/api/v1/rooms")).json()
    assert [(x["id"], x["version"]) for x in lst] == [("hall-a", 2)]
    got = (await api.get("/api/v1/rooms/hall-a", params={"version": 1})).json()
    assert got["document"]["landmarks"][0]["y"] == -3.0
    assert (await api.delete("/api/v1/rooms/hall-a")).status_code == 204
    r404 = await api.get("/api/v1/rooms/hall-a")
    assert r404.status_code == 404 and r404.json()["error"] == "not_found"


async def test_bad_uploads_change_nothing(api: httpx.AsyncClient) -> None:
    assert (await api.post("/api/v1/rooms", json=box_room("keep"))).status_code == 201
    before = (await api.get("/api/v1/rooms")).json()

    # Malformed JSON.
    r = await api.post(
        "/api/v1/rooms", content=b'{"format": "roompose.room/1", "name": ',
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422 and r.json()["path"] == "$"

    # Valid JSON, invalid room: the error names the JSON path.
    bad = box_room("keep")
    bad["walls"][1] = [[0, 0], [1, 1], [1, 0], [0, 1]]  # a bow tie
    r = await api.post("/api/v1/rooms", json=bad)
    assert r.status_code == 422, r.text
    assert r.json() == {"error": "invalid_room", "detail": r.json()["detail"], "path": "$.walls[1]"}
    extra = copy.deepcopy(box_room("keep"))
    extra["colour"] = "red"
    r = await api.post("/api/v1/rooms", json=extra)
    assert r.status_code == 422 and r.json()["path"] == "$.colour"

    # Too large: by Content-Length, and streamed without one.
    huge = box_room("keep")
    huge["points"] = [[0.001 * i, 0.0, 0.01] for i in range(5000)]
    r = await api.post("/api/v1/rooms", json=huge)
    assert r.status_code == 413 and r.json()["error"] == "payload_too_large"

    async def chunks() -> AsyncIterator[bytes]:
        blob = json.dumps(huge).encode()
        for i in range(0, len(blob), 8192):
            yield blob[i : i + 8192]

    r = await api.post(
        "/api/v1/rooms", content=chunks(), headers={"content-type": "application/json"}
    )
    assert r.status_code == 413
    assert (await api.get("/api/v1/rooms")).json() == before


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
async def test_non_finite_points_are_a_422_naming_the_value(api: httpx.AsyncClient, token: str) -> None:
    """Planted bug (issue 18): non-finite values in ``points`` accepted by the parser, so
    ``POST /rooms`` with NaN answered 500. Python's JSON reader takes ``NaN``/``Infinity`` (and
    reads ``1e999`` as inf), so each must be refused with the value's JSON path."""
    doc = json.dumps(box_room("finite"))
    body = doc[:-1] + f', "points": [[0.5, 1.0, 0.01], [1.0, {token}, 0.01]]}}'
    r = await api.post(
        "/api/v1/rooms", content=body.encode(), headers={"content-type": "application/json"}
    )
    assert r.status_code == 422, r.text
    assert (r.json()["error"], r.json()["path"]) == ("invalid_room", "$.points[1][1]")
    assert (await api.get("/api/v1/rooms")).json() == []


async def test_unknown_things_are_404_json(api: httpx.AsyncClient) -> None:
    for path in ("/api/v1/sensors/nope", "/api/v1/sensors/nope/pose", "/api/v1/surveys/s-x"):
        r = await api.get(path)
        assert r.status_code == 404, path
        assert r.json()["error"] == "not_found"
    r = await api.put("/api/v1/sensors/nope/room", json={"room_id": "x"})
    assert r.status_code == 404
    r = await api.post("/api/v1/surveys", json={"sensor": "nope", "name": "x"})
    assert r.status_code == 404
    r = await api.post("/api/v1/sensors/nope/initial-pose", json={"x": 0, "y": 0})
    assert r.status_code == 422 and r.json()["error"] == "invalid_request"
    assert (await api.get("/api/v1/sensors")).json() == []
    assert (await api.get("/api/v1/poses")).json() == []


async def test_health_and_metrics(api: httpx.AsyncClient) -> None:
    assert (await api.get("/livez")).json() == {"status": "ok"}
    ready = await api.get("/readyz")
    assert ready.status_code == 200 and ready.json()["ready"] is True
    m = await api.get("/metrics")
    assert m.status_code == 200
    samples = metric_samples(m.text)
    # No sensors, no streams, no restarts: the live counters are there, at exactly zero, and no
    # per-sensor series exists.
    assert samples[("roompose_worker_restarts_total", ())] == 0.0
    assert samples[("roompose_ws_clients", ())] == 0.0
    assert [k for k in samples if dict(k[1]).get("sensor") is not None] == []


async def test_tokens_and_roles(tmp_path) -> None:
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        auth={"tokens": {"op-secret": "operator", "view-secret": "viewer"}},
        pipeline={"workers": 1},
    )
    async with running_server(settings) as (url, _app), httpx.AsyncClient(base_url=url) as c:
        doc = box_room("auth")
        assert (await c.get("/api/v1/rooms")).status_code == 401
        bad = await c.get("/api/v1/rooms", headers={"Authorization": "Bearer nope"})
        assert bad.status_code == 401 and bad.json()["error"] == "unauthorized"
        view = {"Authorization": "Bearer view-secret"}
        op = {"Authorization": "Bearer op-secret"}
        assert (await c.get("/api/v1/rooms", headers=view)).status_code == 200
        r = await c.post("/api/v1/rooms", json=doc, headers=view)
        assert r.status_code == 403 and r.json()["error"] == "forbidden"
        assert (await c.post("/api/v1/rooms", json=doc, headers=op)).status_code == 201
        # The WebSocket takes the token as ?token= (browsers cannot set headers).
        ws_url = url.replace("http", "ws") + "/api/v1/ws/poses"
        with pytest.raises(ConnectionClosed) as ei:
            async with connect(ws_url) as ws:
                await asyncio.wait_for(ws.recv(), 5)
        assert ei.value.rcvd is not None and ei.value.rcvd.code == 4401
        async with connect(ws_url + "?token=view-secret") as ws:
            with pytest.raises(TimeoutError):  # open, and nothing to say without sensors
                await asyncio.wait_for(ws.recv(), 0.5)
        # Health stays open for probes.
        assert (await c.get("/livez")).status_code == 200
        # CORS is off by default: no allow-origin header.
        pre = await c.options(
            "/api/v1/rooms",
            headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "GET"},
        )
        assert "access-control-allow-origin" not in pre.headers
