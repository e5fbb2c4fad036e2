"""The no-token default against what a web page in the operator's browser can send (issue 13,
item 5): foreign Origins, DNS-rebinding Hosts, "simple" content types; the non-loopback bind
refusal; the WebSocket token kept out of the access log."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest
from tests.helpers.service import box_room, running_server, sqlite_url
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from roompose.settings import Settings

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
async def open_api(tmp_path) -> AsyncIterator[httpx.AsyncClient]:
    settings = Settings(database={"url": sqlite_url(tmp_path)}, pipeline={"workers": 1})
    async with running_server(settings) as (url, _app), httpx.AsyncClient(
        base_url=url, timeout=30
    ) as c:
        yield c


async def stored(c: httpx.AsyncClient) -> list[str]:
    return [r["id"] for r in (await c.get("/api/v1/rooms")).json()]


async def test_cross_site_writes_are_refused_without_tokens(open_api: httpx.AsyncClient) -> None:
    c = open_api
    body = json.dumps(box_room("csrf")).encode()
    simple = [
        {"content-type": "text/plain"},
        {"content-type": "application/x-www-form-urlencoded"},
        {"content-type": "multipart/form-data; boundary=x"},
        {"content-type": "application/json; charset=utf-16"},
        {},
    ]
    for headers in simple:
        r = await c.post("/api/v1/rooms", content=body, headers=headers)
        assert r.status_code == 415, (headers, r.text)
        assert r.json()["error"] == "unsupported_media_type"
    evil = {"content-type": "application/json", "origin": "http://evil.example"}
    r = await c.post("/api/v1/rooms", content=body, headers=evil)
    assert r.status_code == 403 and r.json()["error"] == "forbidden"
    # DNS rebinding: the page's own name in Host (and its Origin) reaches loopback.
    rebind = {"content-type": "application/json", "host": "rebind.example",
              "origin": "http://other.example"}
    r = await c.post("/api/v1/rooms", content=body, headers=rebind)
    assert r.status_code == 421 and r.json()["error"] == "misdirected_request"
    r = await c.get("/api/v1/rooms", headers={"host": "rebind.example"})
    assert r.status_code == 421
    assert await stored(c) == []

    # The operator page itself (same origin) and plain clients (no Origin) still work.
    own = {"content-type": "application/json", "origin": str(c.base_url).rstrip("/")}
    assert (await c.post("/api/v1/rooms", content=body, headers=own)).status_code == 201
    r = await c.delete("/api/v1/rooms/csrf", headers={"origin": "http://evil.example"})
    assert r.status_code == 403 and await stored(c) == ["csrf"]
    assert (await c.delete("/api/v1/rooms/csrf")).status_code == 204


async def test_websocket_checks_origin_without_tokens(open_api: httpx.AsyncClient) -> None:
    base = str(open_api.base_url).rstrip("/")
    ws_url = base.replace("http", "ws") + "/api/v1/ws/poses"
    with pytest.raises(InvalidStatus):
        async with connect(ws_url, origin="http://evil.example"):  # type: ignore[arg-type]
            pass
    async with connect(ws_url, origin=base) as ws:  # type: ignore[arg-type]
        with pytest.raises(TimeoutError):  # open; nothing to say without sensors
            await asyncio.wait_for(ws.recv(), 0.3)


async def test_websocket_token_is_not_logged(tmp_path) -> None:
    secret = "s3cret-ws-token-value"
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        auth={"tokens": {secret: "viewer"}},
        pipeline={"workers": 1},
    )
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    keep = Keep()
    async with running_server(settings) as (url, _app):
        # After start (uvicorn set its loggers to warning); uvicorn's loggers do not propagate.
        loggers = [logging.getLogger(n) for n in ("uvicorn.error", "uvicorn.access", "roompose")]
        for lg in loggers:
            lg.setLevel(logging.INFO)
            lg.addHandler(keep)
        try:
            async with connect(url.replace("http", "ws") + f"/api/v1/ws/poses?token={secret}") as ws:
                with pytest.raises(TimeoutError):
                    await asyncio.wait_for(ws.recv(), 0.3)
        finally:
            for lg in loggers:
                lg.removeHandler(keep)
    assert any("/api/v1/ws/poses" in ln for ln in lines), lines
    assert all(secret not in ln for ln in lines), lines


def test_non_loopback_bind_without_tokens_is_refused(tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROOMPOSE_")}
    env.update(
        PYTHONPATH=str(ROOT / "service"),
        ROOMPOSE_DATABASE__URL=sqlite_url(tmp_path),
        ROOMPOSE_EMULATE="false",
    )
    p = subprocess.run(
        [sys.executable, "-m", "roompose.cli", "serve", "--host", "0.0.0.0", "--port", "0"],
        env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "auth.tokens" in lines[0] and "0.0.0.0" in lines[0], p.stderr
