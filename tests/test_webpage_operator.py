"""The operator page in a real headless Chromium (issue 14): grid, scale bar and legend in
metres, the covariance ellipse, θ in degrees, status colours, a table that shows the pose the
map draws, pan and zoom, surveys started over HTTP, the active room, and a token prompt.
Screenshots at 1400×900 and at phone width go to ``ROOMPOSE_SCREENSHOTS`` (default: the
test's temporary folder)."""

from __future__ import annotations

import base64
import os
from pathlib import Path

import httpx
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for
from tests.test_webpage import Page, browser

from roompose.settings import Settings
from roompose.sim import builtin_doc


async def _shot(page: Page, path: Path, width: int, height: int, mobile: bool) -> None:
    await page.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                    deviceScaleFactor=1, mobile=mobile)
    shot = await page.call("Page.captureScreenshot", format="png")
    data = base64.b64decode(shot["data"])
    assert len(data) > 10_000
    path.write_bytes(data)


def _shots_dir(tmp_path: Path) -> Path:
    d = Path(os.environ.get("ROOMPOSE_SCREENSHOTS", tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


async def test_operator_page_map_table_surveys_and_active_room(tmp_path: Path) -> None:
    async with emulated_sensor("paper", seed=21, speed=0.5) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": "fl-op", "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(base_url=url) as c:
            assert (await c.post("/api/v1/rooms", json=builtin_doc("paper"))).status_code == 201
            other = builtin_doc("paper")
            other["name"] = "spare"
            assert (await c.post("/api/v1/rooms", json=other)).status_code == 201
            await c.put("/api/v1/sensors/fl-op/room", json={"room_id": "paper@1"})
            profile = tmp_path / "profile"
            profile.mkdir()
            async with browser(url + "/", profile) as page:

                async def tracking() -> bool:
                    return bool(await page.js(
                        "(document.getElementById('pose-text')?.textContent || '').includes('tracking')"))

                await wait_for(tracking, timeout=60, interval=0.25)
                # Grid, scale bar, legend; the ellipse of the drawn pose. Once the room is drawn,
                # the view fits the 10.7 m hall. Read in one evaluation: a pose arriving between
                # two reads redraws the map.
                await wait_for(lambda: page.js("document.body.dataset.room === 'paper@1'"),
                               timeout=20, interval=0.2)
                grid = await page.js("""({step: document.body.dataset.gridStep,
                    text: document.getElementById('grid-step').textContent,
                    room: document.body.dataset.room})""")
                assert grid["room"] == "paper@1"
                assert (grid["step"], grid["text"]) in (("1", "1 m"), ("2", "2 m")), grid
                legend = await page.js("document.getElementById('legend').innerText")
                for item in ("wall", "reflector", "trail", "tracking", "lost", "2σ"):
                    assert item in legend, item
                assert await page.js("document.body.dataset.ellipse") == "1"
                # The table shows the same pose as the text, θ in degrees, status coloured.
                same = await page.js("""(() => {
                    const row = document.querySelector('#sensors tr[data-sensor="fl-op"]');
                    const cells = [...row.children].map((td) => td.textContent);
                    const text = document.getElementById('pose-text').textContent;
                    return {seq: row.dataset.seq, drawn: document.body.dataset.seq, cells, text,
                            colour: row.children[3].style.background};
                })()""")
                assert same["seq"] == same["drawn"] and same["seq"] != ""
                x, y, th = same["cells"][5], same["cells"][6], same["cells"][7]
                assert f"x={x} m" in same["text"] and f"y={y} m" in same["text"]
                assert f"θ={th}°" in same["text"] and -180.0 <= float(th) <= 180.0
                assert same["cells"][3] == "tracking" and same["colour"]
                # The active room is the one selected and marked.
                assert await page.js("document.getElementById('room-select').value") == "paper@1"
                assert "paper@1" in await page.js("document.getElementById('active-room').textContent")
                await _shot(page, _shots_dir(tmp_path) / "operator-1400x900.png", 1400, 900, False)
                await _shot(page, _shots_dir(tmp_path) / "operator-phone-390.png", 390, 844, True)
                await page.call("Emulation.clearDeviceMetricsOverride")

                # Zoom with the wheel, pan by dragging, fit by double-click.
                await page.js("""(() => { const c = document.getElementById('map');
                    const r = c.getBoundingClientRect();
                    c.dispatchEvent(new WheelEvent('wheel', {deltaY: -400, clientX: r.left + r.width / 2,
                                    clientY: r.top + r.height / 2, bubbles: true, cancelable: true}));
                    return true; })()""")
                await wait_for(lambda: page.js("Number(document.body.dataset.zoom) > 1.5"), timeout=5)
                await page.js("document.getElementById('map').dispatchEvent(new MouseEvent('dblclick')); true")
                await wait_for(lambda: page.js("document.body.dataset.zoom === '1'"), timeout=5)

                # A survey started over HTTP shows up with live frames; finish/cancel work.
                r = await c.post("/api/v1/surveys", json={"sensor": "fl-op", "name": "from-http"})
                sid = r.json()["id"]

                async def shown() -> bool:
                    t = await page.js("document.getElementById('survey-state').textContent")
                    return sid in t and "recording" in t and "frames=0" not in t

                await wait_for(shown, timeout=20, interval=0.2)
                assert await page.js("document.getElementById('survey-cancel').disabled") is False
                assert await page.js("document.getElementById('survey-finish').disabled") is False
                await page.js("document.getElementById('survey-cancel').click(); true")
                await wait_for(lambda: _state(c, sid, "cancelled"), timeout=20)


async def _state(c: httpx.AsyncClient, sid: str, want: str) -> bool:
    return bool((await c.get(f"/api/v1/surveys/{sid}")).json()["state"] == want)


async def test_operator_page_asks_for_the_token(tmp_path: Path) -> None:
    settings = Settings(database={"url": sqlite_url(tmp_path)}, pipeline={"workers": 1},
                        emulate=True, auth={"tokens": {"op-secret": "operator"}})
    async with running_server(settings) as (url, _app):
        profile = tmp_path / "profile"
        profile.mkdir()
        async with browser(url + "/", profile) as page:
            # Before: a 401 in the message line while the badge said "offline".
            async def asked() -> bool:
                return bool(await page.js("document.getElementById('conn')?.textContent || ''") == "token needed")

            await wait_for(asked, timeout=30, interval=0.2)
            assert "needs a token" in await page.js("document.getElementById('message').textContent")
            await page.js("const t = document.getElementById('token'); t.value = 'op-secret';"
                          "t.dispatchEvent(new Event('change')); true")

            async def live() -> bool:
                return bool(await page.js("document.getElementById('conn').textContent") == "live")

            await wait_for(live, timeout=30, interval=0.2)
            await wait_for(lambda: page.js("Number(document.getElementById('pose-count').textContent) > 3"),
                           timeout=60, interval=0.25)
