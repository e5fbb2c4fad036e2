"""The operator page in a real headless Chromium: it draws the active room and live poses from
the WebSocket, and its survey buttons drive the HTTP API."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import json
import shutil
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for
from websockets.asyncio.client import connect

from roompose.settings import Settings
from roompose.sim import builtin_doc

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--remote-debugging-port=0",
    "--window-size=1400,900",
]


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    pytest.fail("no Chromium found: install it (`apt-get install -y chromium`; .ci/run does)")


class Page:
    """A minimal Chrome DevTools Protocol client for one page."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self._ids = itertools.count(1)

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        mid = next(self._ids)
        await self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = json.loads(await asyncio.wait_for(self.ws.recv(), 30))
            if msg.get("id") == mid:
                if "error" in msg:
                    raise AssertionError(msg["error"])
                return dict(msg["result"])

    async def js(self, expr: str) -> Any:
        res = await self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in res:
            raise AssertionError(res["exceptionDetails"])
        return res["result"].get("value")


@contextlib.asynccontextmanager
async def browser(url: str, profile: Path) -> AsyncIterator[Page]:
    proc = await asyncio.create_subprocess_exec(
        _chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", url,
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
    )
    try:
        port_file = profile / "DevToolsActivePort"
        await wait_for(lambda: port_file.is_file() and port_file.read_text().strip(), timeout=60)
        port = int(port_file.read_text().split()[0])
        async with httpx.AsyncClient() as c:

            async def page_target() -> str | None:
                targets = (await c.get(f"http://127.0.0.1:{port}/json")).json()
                pages = [t for t in targets if t.get("type") == "page" and t["url"].startswith(url)]
                return pages[0]["webSocketDebuggerUrl"] if pages else None

            ws_url = await wait_for(page_target, timeout=30)
        async with connect(ws_url, max_size=None) as ws:
            yield Page(ws)
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.terminate()
        try:
            await asyncio.wait_for(proc.wait(), 10)
        except TimeoutError:
            proc.kill()
            await proc.wait()


async def test_operator_page_draws_live_poses_and_runs_a_survey(tmp_path: Path) -> None:
    async with emulated_sensor("paper", seed=12, speed=0.5) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": "fl-web", "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(base_url=url) as c:
            r = await c.post("/api/v1/rooms", json=builtin_doc("paper"))
            assert r.status_code == 201
            await c.put("/api/v1/sensors/fl-web/room", json={"room_id": "paper"})
            profile = tmp_path / "chromium-profile"
            profile.mkdir()
            async with browser(url + "/", profile) as page:

                async def poses_drawn() -> bool:
                    n = await page.js("Number(document.getElementById('pose-count')?.textContent || 0)")
                    return bool(n and n >= 10)

                await wait_for(poses_drawn, timeout=60, interval=0.25)
                # Where things must be painted, from the room document and the pose (not from
                # the page's own drawing code): the page fits the walls' bounding box plus 0.5 m
                # (the trail stays inside the walls) into the 900 × 640 canvas, y up.
                outer = np.array(builtin_doc("paper")["walls"][0], dtype=float)
                x0, y0 = (float(v) for v in outer.min(axis=0) - 0.5)
                x1, y1 = (float(v) for v in outer.max(axis=0) + 0.5)
                scale = min(900 / (x1 - x0), 640 / (y1 - y0))
                # One synchronous evaluation: the pose and the pixels are read with no redraw
                # in between.
                got = await page.js(
                    f"""(() => {{ const c = document.getElementById('map');
                       const g = c.getContext('2d');
                       const px = (x, y) => Array.from(g.getImageData(
                         Math.round((x - ({x0!r})) * {scale!r}),
                         Math.round(c.height - (y - ({y0!r})) * {scale!r}), 1, 1).data);
                       const p = state.poses['fl-web'];
                       const t = state.trail;
                       return {{size: [c.width, c.height], pose: [p.x, p.y, p.status],
                         trail: [Math.min(...t.map(q => q[0])), Math.min(...t.map(q => q[1])),
                                 Math.max(...t.map(q => q[0])), Math.max(...t.map(q => q[1]))],
                         marker: px(p.x, p.y), wall: px({float(outer[0][0])!r}, {float(outer[0][1])!r}),
                         tracking: STATUS_COLOUR.tracking}}; }})()"""
                )
                assert got["size"] == [900, 640]
                tx0, ty0, tx1, ty1 = got["trail"]
                assert outer[:, 0].min() < tx0 and tx1 < outer[:, 0].max(), got["trail"]
                assert outer[:, 1].min() < ty0 and ty1 < outer[:, 1].max(), got["trail"]
                # The marker (a 7 px disc in the page's colour for `tracking`) sits on the pose;
                # a wall corner is stroked in #1d2330.
                assert got["pose"][2] == "tracking"
                rgb = [int(got["tracking"][i : i + 2], 16) for i in (1, 3, 5)]
                assert got["marker"] == [*rgb, 255], got
                assert got["wall"][3] > 128 and max(got["wall"][:3]) < 0x50, got
                text = await page.js("document.getElementById('pose-text').textContent")
                assert text.startswith("fl-web ") and "paper@1" in text
                table = await page.js("document.getElementById('sensors').innerText")
                assert "fl-web" in table and "paper@1" in table and "up" in table
                assert await page.js("document.getElementById('conn').textContent") == "live"
                shot = await page.call("Page.captureScreenshot", format="png")
                assert base64.b64decode(shot["data"])[:8] == b"\x89PNG\r\n\x1a\n"
                (tmp_path / "operator-page.png").write_bytes(base64.b64decode(shot["data"]))

                # Survey controls go through the API.
                await page.js(
                    "document.getElementById('survey-name').value = 'web-survey';"
                    "document.getElementById('survey-start').click(); true"
                )

                async def recording() -> bool:
                    t = await page.js("document.getElementById('survey-state').textContent")
                    return "recording" in t

                await wait_for(recording, timeout=20, interval=0.2)
                await page.js("document.getElementById('survey-cancel').click(); true")

                async def cancelled() -> bool:
                    t = await page.js("document.getElementById('survey-state').textContent")
                    return "cancelled" in t

                await wait_for(cancelled, timeout=20, interval=0.2)
            assert (await c.get("/api/v1/rooms")).json()[0]["id"] == "paper"
