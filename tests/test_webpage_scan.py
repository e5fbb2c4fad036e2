"""The operator page draws the chosen sensor's latest scan over the room (issue 14, item 12),
in a real headless Chromium. Screenshots at 1400×900 and at phone width go to
``ROOMPOSE_SCREENSHOTS`` (default: the test's temporary folder)."""

from __future__ import annotations

from pathlib import Path

import httpx
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for
from tests.test_webpage import browser
from tests.test_webpage_operator import _shot, _shots_dir

from roompose.settings import Settings
from roompose.sim import builtin_doc

#: Canvas pixels in the scan colour (#d6336c) exactly: the inside of each 3 px dot.
COUNT_SCAN_PIXELS = """(() => {
    const c = document.getElementById('map');
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) if (d[i] === 214 && d[i + 1] === 51 && d[i + 2] === 108) n++;
    return n;
})()"""


async def test_operator_page_draws_the_latest_scan(tmp_path: Path) -> None:
    async with emulated_sensor("paper", seed=31, speed=0.5) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": "fl-scan", "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(base_url=url) as c:
            assert (await c.post("/api/v1/rooms", json=builtin_doc("paper"))).status_code == 201
            await c.put("/api/v1/sensors/fl-scan/room", json={"room_id": "paper@1"})
            profile = tmp_path / "profile"
            profile.mkdir()
            async with browser(url + "/", profile) as page:
                await wait_for(lambda: page.js("Number(document.body?.dataset.scanPoints || 0) > 300"),
                               timeout=60, interval=0.25)
                # The drawn scan follows the poses: its seq moves on.
                first = int(await page.js("document.body.dataset.scanSeq"))
                await wait_for(lambda: page.js(f"Number(document.body.dataset.scanSeq) > {first}"),
                               timeout=20, interval=0.1)
                # Drawn under the walls, a fitted scan keeps a few hundred exact pixels of its
                # colour (294 in one run under load); none before the page drew scans.
                assert await page.js(COUNT_SCAN_PIXELS) > 100
                assert "latest scan" in await page.js("document.getElementById('legend').innerText")
                await _shot(page, _shots_dir(tmp_path) / "scan-1400x900.png", 1400, 900, False)
                await _shot(page, _shots_dir(tmp_path) / "scan-phone-390.png", 390, 844, True)
