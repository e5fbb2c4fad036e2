"""Survey coverage on the operator page (issue 14, item 13), in a real headless Chromium:
where a survey drives is drawn live over the sensor's active room, and a finished survey of a
sensor without a room shows the built room (what the survey saw) with the aligned drive.
Screenshots at 1400×900 and at phone width go to ``ROOMPOSE_SCREENSHOTS`` (default: the
test's temporary folder)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import httpx
import numpy as np
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for
from tests.test_hostile_surveys import record_and_finish
from tests.test_webpage import browser
from tests.test_webpage_operator import _shot, _shots_dir

from roompose.settings import Settings
from roompose.sim import builtin_doc

#: Canvas pixels in the drive colour (#2f9e44) exactly.
COUNT_DRIVE_PIXELS = """(() => {
    const c = document.getElementById('map');
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) if (d[i] === 47 && d[i + 1] === 158 && d[i + 2] === 68) n++;
    return n;
})()"""
COUNT_RESULT_PIXELS = COUNT_DRIVE_PIXELS.replace("47 &&", "140 &&").replace(
    "158 &&", "207 &&").replace("=== 68)", "=== 126)")
SURVEY_FRAMES = 48


async def test_survey_drive_and_result_are_drawn(tmp_path: Path) -> None:
    async with contextlib.AsyncExitStack() as stack:
        live = await stack.enter_async_context(emulated_sensor("paper", seed=41, speed=1.0))
        new = await stack.enter_async_context(emulated_sensor("paper", seed=42, speed=1.0))
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": "fl-a", "host": "127.0.0.1", "port": live.address[1]},
                     {"id": "fl-b", "host": "127.0.0.1", "port": new.address[1]}],
            pipeline={"workers": 1},
        )
        url, _app = await stack.enter_async_context(running_server(settings))
        c = await stack.enter_async_context(httpx.AsyncClient(base_url=url, timeout=30))
        assert (await c.post("/api/v1/rooms", json=builtin_doc("paper"))).status_code == 201
        assert (await c.put("/api/v1/sensors/fl-a/room", json={"room_id": "paper@1"})).status_code == 200
        await wait_for(lambda: _pose_tracking(c, "fl-a"), timeout=60, interval=0.2)
        r = await c.post("/api/v1/surveys", json={"sensor": "fl-a", "name": "re-survey"})
        assert r.status_code == 201, r.text
        live_sid = r.json()["id"]
        # fl-b has no room: its survey is of a new hall; it records and builds meanwhile.
        new_sid = await record_and_finish(c, "fl-b", "new-hall", SURVEY_FRAMES)

        # The live survey's drive, in the active room's frame, inside the hall.
        cov = (await c.get(f"/api/v1/surveys/{live_sid}/coverage")).json()
        assert cov["room_id"] == "paper@1"
        assert (await c.get(f"/api/v1/surveys/{new_sid}/coverage")).json()["drive"] == []

        profile = tmp_path / "profile"
        profile.mkdir()
        async with browser(url + "/", profile) as page:
            await page.js("true")
            await wait_for(lambda: page.js("document.getElementById('sensor')?.value === 'fl-a'"),
                           timeout=30, interval=0.2)
            await wait_for(lambda: page.js("Number(document.body.dataset.surveyDrive || 0) >= 5"),
                           timeout=60, interval=0.25)
            assert live_sid in await page.js("document.getElementById('survey-state').textContent")
            assert await page.js(COUNT_DRIVE_PIXELS) > 40
            assert await page.js("document.body.dataset.posesDrawn") == "1"
            cov = (await c.get(f"/api/v1/surveys/{live_sid}/coverage")).json()
            drive = np.array(cov["drive"])
            outer = np.array(builtin_doc("paper")["walls"][0])
            assert len(drive) >= 5
            assert (drive.min(0) > outer.min(0)).all() and (drive.max(0) < outer.max(0)).all()
            assert (np.linalg.norm(np.diff(drive, axis=0), axis=1) >= 0.1 - 1e-9).all()
            assert "survey drive" in await page.js("document.getElementById('legend').innerText")
            await _shot(page, _shots_dir(tmp_path) / "survey-drive-1400x900.png", 1400, 900, False)
            await _shot(page, _shots_dir(tmp_path) / "survey-drive-phone-390.png", 390, 844, True)
            await page.call("Emulation.clearDeviceMetricsOverride")
            await c.post(f"/api/v1/surveys/{live_sid}/cancel")

            # The new hall: built, then drawn with its aligned drive for the room-less sensor.
            async def built() -> dict | None:
                s = (await c.get(f"/api/v1/surveys/{new_sid}")).json()
                return s if s["state"] in ("done", "failed") else None

            done = await wait_for(built, timeout=150, interval=0.5)
            assert done["state"] == "done", done
            cov = (await c.get(f"/api/v1/surveys/{new_sid}/coverage")).json()
            assert cov["room_id"] == done["room_id"] == cov["result"]
            assert len(cov["drive"]) >= SURVEY_FRAMES // 2
            await page.js("const s = document.getElementById('sensor'); s.value = 'fl-b';"
                          "s.dispatchEvent(new Event('change')); true")
            await wait_for(lambda: page.js(f"document.body.dataset.preview === {done['room_id']!r}"),
                           timeout=30, interval=0.2)
            await wait_for(lambda: page.js("Number(document.body.dataset.surveyDrive || 0) >= 10"),
                           timeout=10, interval=0.2)
            assert await page.js(COUNT_DRIVE_PIXELS) > 80
            assert await page.js(COUNT_RESULT_PIXELS) > 300  # the built room's points
            # fl-a's pose is in paper@1, not in the new hall's frame: not drawn over it.
            assert await page.js("document.body.dataset.posesDrawn") == "0"
            assert "done" in await page.js("document.getElementById('survey-state').textContent")
            await _shot(page, _shots_dir(tmp_path) / "survey-result-1400x900.png", 1400, 900, False)
            await _shot(page, _shots_dir(tmp_path) / "survey-result-phone-390.png", 390, 844, True)


async def _pose_tracking(c: httpx.AsyncClient, sensor: str) -> bool:
    r = await c.get(f"/api/v1/sensors/{sensor}/pose")
    return r.status_code == 200 and r.json()["status"] == "tracking"
