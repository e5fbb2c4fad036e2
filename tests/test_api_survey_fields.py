"""A survey's fields keep one meaning each: `coverage` is the recorded share of the
recommended drive from start to finish; the boundary share the builder reports is
`boundary_coverage` (before, `coverage` silently switched to it at finish)."""

from __future__ import annotations

import httpx
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for

from roompose.settings import Settings

RECOMMENDED = 640


async def test_coverage_keeps_its_meaning_and_boundary_coverage_is_separate(tmp_path) -> None:
    async with emulated_sensor("paper", seed=8, speed=1.0) as emu:
        settings = Settings(database={"url": sqlite_url(tmp_path)}, pipeline={"workers": 1},
                            sensors=[{"id": "sv", "host": "127.0.0.1", "port": emu.address[1]}])
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            sid = (await c.post("/api/v1/surveys", json={"sensor": "sv", "name": "Fields"})).json()["id"]

            async def recorded() -> dict | None:
                s = (await c.get(f"/api/v1/surveys/{sid}")).json()
                return s if s["frames"] >= 40 else None

            mid = await wait_for(recorded, timeout=60, interval=0.2)
            assert mid["coverage"] == round(mid["frames"] / RECOMMENDED, 4)
            assert mid["boundary_coverage"] is None
            assert (await c.post(f"/api/v1/surveys/{sid}/finish")).status_code == 202

            async def done() -> dict | None:
                s = (await c.get(f"/api/v1/surveys/{sid}")).json()
                return s if s["state"] in ("done", "failed") else None

            end = await wait_for(done, timeout=180, interval=0.5)
            assert end["state"] == "done", end
            # Before: 1.0 here (the boundary share) after 0.0x while recording.
            assert end["coverage"] == round(end["frames"] / RECOMMENDED, 4) < 0.5
            assert end["boundary_coverage"] is not None and 0.0 <= end["boundary_coverage"] <= 1.0
            room = (await c.get(f"/api/v1/rooms/{end['room_id']}")).json()["document"]
            assert abs(room["meta"]["coverage"] - end["boundary_coverage"]) < 1e-3
            listed = (await c.get("/api/v1/surveys", params={"sensor": "sv"})).json()[0]
            assert listed["coverage"] == end["coverage"]
