"""``GET /sensors/{id}/scan`` (issue 14, item 12): the scan behind the latest pose, in the room
frame, lies on the room's walls; it is decimated on request, 404 without a localized pose."""

from __future__ import annotations

import asyncio

import httpx
import numpy as np
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for

from roompose.core.room import parse_room
from roompose.settings import Settings
from roompose.sim import builtin_doc


def wall_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance (m) of each point (n, 2) to the nearest segment (m, 4)."""
    a, b = segments[None, :, :2], segments[None, :, 2:]
    p = points[:, None, :]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d: np.ndarray = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=1)
    return d


async def test_latest_scan_lies_on_the_walls_of_the_room(tmp_path) -> None:
    # A turning drive (60°/s): without de-skew the end of a 5 m beam is 0.6 m off.
    async with emulated_sensor("paper", seed=5, speed=0.8, yaw_rate=1.047) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": "fl-s", "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            # No room yet: no localized scan.
            await wait_for(lambda: _connected(c), timeout=30)
            r = await c.get("/api/v1/sensors/fl-s/scan")
            assert r.status_code == 404 and r.json()["error"] == "not_found", r.text
            assert (await c.get("/api/v1/sensors/nope/scan")).status_code == 404
            doc = builtin_doc("paper")
            assert (await c.post("/api/v1/rooms", json=doc)).status_code == 201
            assert (await c.put("/api/v1/sensors/fl-s/room", json={"room_id": "paper"})).status_code == 200
            segs = parse_room(doc).segments()

            async def tracked_scan() -> dict | None:
                r = await c.get("/api/v1/sensors/fl-s/scan")
                if r.status_code != 200 or r.json()["status"] != "tracking":
                    return None
                return r.json()

            # The first poses after activation are the localizer converging: sample after.
            await wait_for(tracked_scan, timeout=60, interval=0.2)
            await asyncio.sleep(1.0)
            dists = []
            for _ in range(5):
                scan = await wait_for(tracked_scan, timeout=60, interval=0.2)
                pose = (await c.get("/api/v1/sensors/fl-s/pose")).json()
                assert scan["room_id"] == "paper@1" and scan["sensor"] == "fl-s"
                assert scan["seq"] <= pose["seq"]
                pts = np.array(scan["points"])
                assert 500 <= len(pts) <= 1440 and scan["decimation"] == 1
                assert scan["returns"] == len(pts)
                dists.append(wall_distance(pts, segs))
            d = np.concatenate(dists)
            # Within the localizer's error and the emulator's range noise of the walls: measured
            # median 7-9 mm, 90th percentile 19-37 mm (load 12); without the de-skew 14 / 79 mm.
            assert np.median(d) < 0.03, np.median(d)
            assert np.percentile(d, 90) < 0.05, np.percentile(d, 90)

            r = await c.get("/api/v1/sensors/fl-s/scan", params={"max_points": 100})
            assert r.status_code == 200
            small = r.json()
            assert len(small["points"]) <= 100 and small["decimation"] >= 2
            assert small["returns"] > 100
            assert (await c.get("/api/v1/sensors/fl-s/scan", params={"max_points": 0})).status_code == 422


async def _connected(c: httpx.AsyncClient) -> bool:
    return bool((await c.get("/api/v1/sensors/fl-s")).json()["connected"])
