"""Hostile NAV-350s on loopback next to a healthy one (issue 13, item 3): a reflector flood,
counts that exceed the data, and a device that stalls mid-frame. The healthy sensor must keep
its rate, and the hostile ones must back off with the current reason in their state."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from typing import Any

import httpx
from tests.helpers.nav350 import FakeNav350, pose_answer
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for

from roompose import nav350
from roompose.settings import Settings
from roompose.sim import builtin_doc

#: The issue's floor for the healthy sensor (the emulator runs at 8 Hz).
MIN_HEALTHY_RATE = 7.5
WINDOW_S = 6.0


class FloodNav(FakeNav350):
    """Answers every poll with 65 535 reflectors (CoLa B, 917 KB on the wire: under the framer's 1 MiB limit)."""

    blob: bytes = b""

    async def _poll(self, msg: nav350.Message, w: asyncio.StreamWriter) -> bytes | None:
        self.polls += 1
        if not FloodNav.blob:
            ans = pose_answer(1)
            refl = tuple(
                nav350.Reflector((k, -k), None, None) for k in range(65_535)
            )
            flood = dataclasses.replace(ans, landmarks=nav350.LandmarkData(1, refl))
            FloodNav.blob = nav350.encode(flood, "B")
        return FloodNav.blob


class AbsurdNav(FakeNav350):
    """Every poll answer declares 60 000 DIST1 values it does not carry (valid checksum)."""

    async def _poll(self, msg: nav350.Message, w: asyncio.StreamWriter) -> bytes | None:
        self.polls += 1
        return self._corrupt(self._enc(pose_answer(self.polls)))


class MidFrameStallNav(FakeNav350):
    """Sends half of every poll answer, then nothing (the connection stays open)."""

    async def _poll(self, msg: nav350.Message, w: asyncio.StreamWriter) -> bytes | None:
        self.polls += 1
        body = self._enc(pose_answer(self.polls))
        w.write(body[: len(body) // 2])
        await w.drain()
        return None  # stall


async def test_hostile_sensors_do_not_starve_a_healthy_one(tmp_path) -> None:
    flood, absurd, stall = FloodNav("B"), AbsurdNav("B"), MidFrameStallNav("B")
    for d in (flood, absurd, stall):
        await d.start()
    try:
        async with emulated_sensor("paper", seed=3) as emu:
            bad = {"flood": flood, "absurd": absurd, "stall": stall}
            sensors: list[dict[str, Any]] = [
                {"id": "good", "host": "127.0.0.1", "port": emu.address[1]},
                *({"id": k, "host": "127.0.0.1", "port": d.port, "dialect": "B"}
                  for k, d in bad.items()),
            ]
            settings = Settings(
                database={"url": sqlite_url(tmp_path)},
                sensors=sensors,
                pipeline={"workers": 2},
            )
            async with running_server(settings) as (url, app), httpx.AsyncClient(
                base_url=url, timeout=30
            ) as c:
                r = await c.post("/api/v1/rooms", json=builtin_doc("paper"))
                assert r.status_code == 201
                r = await c.put("/api/v1/sensors/good/room", json={"room_id": "paper"})
                assert r.status_code == 200
                good = app.state.service.pipelines["good"]
                await wait_for(lambda: good.counters.localized > 8, timeout=60)
                await wait_for(lambda: flood.polls > 0 and absurd.polls > 0, timeout=30)

                n0, t0, polls0 = good.counters.localized, time.monotonic(), absurd.polls
                worst_rest = 0.0
                while time.monotonic() - t0 < WINDOW_S:
                    q0 = time.perf_counter()
                    assert (await c.get("/api/v1/sensors")).status_code == 200
                    worst_rest = max(worst_rest, time.perf_counter() - q0)
                    await asyncio.sleep(0.1)
                rate = (good.counters.localized - n0) / (time.monotonic() - t0)
                assert rate >= MIN_HEALTHY_RATE, f"healthy sensor at {rate:.2f} poses/s"
                # Before: re-polled ~2 900 times a second with no backoff.
                assert absurd.polls - polls0 < 40, absurd.polls - polls0

                for sid in bad:
                    st = (await c.get(f"/api/v1/sensors/{sid}")).json()["connection"]
                    assert st["state"] != "streaming", (sid, st)
                    assert st["counters"]["reconnects"] >= 1, (sid, st)
                    assert st["last_error"], (sid, st)
                flood_err = (await c.get("/api/v1/sensors/flood")).json()["connection"]
                assert "numReflectors" in flood_err["last_error"], flood_err
                stall_err = (await c.get("/api/v1/sensors/stall")).json()["connection"]
                assert "no answer" in stall_err["last_error"], stall_err
                # REST stayed responsive (it took 150-560 ms during a flood before); generous
                # for the loaded 2-core machine, where a healthy call takes ~5-30 ms.
                assert worst_rest < 0.5, worst_rest
    finally:
        for d in (flood, absurd, stall):
            await d.stop()
