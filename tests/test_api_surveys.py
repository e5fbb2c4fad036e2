"""Surveys over HTTP on emulated drives, and the bad-input cases that need live sensors."""

from __future__ import annotations

import asyncio
import itertools
import math

import httpx
import pytest
from tests.conftest import free_port
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from roompose.settings import Settings
from roompose.sim import builtin_doc

SURVEY_FRAMES = 120


async def _survey(c: httpx.AsyncClient, sid: str) -> dict:
    r = await c.get(f"/api/v1/surveys/{sid}")
    assert r.status_code == 200, r.text
    return r.json()


async def test_survey_builds_a_room_the_sensor_localizes_in(tmp_path) -> None:
    async with emulated_sensor("paper", seed=3, speed=1.0) as emu, emulated_sensor(
        "pillars", seed=4, speed=0.5
    ) as other:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[
                {"id": "surveyor", "host": "127.0.0.1", "port": emu.address[1]},
                {"id": "worker", "host": "127.0.0.1", "port": other.address[1]},
            ],
            pipeline={"workers": 2},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            # The other sensor tracks in its room the whole time.
            r = await c.post("/api/v1/rooms", json=builtin_doc("pillars"))
            await c.put("/api/v1/sensors/worker/room", json={"room_id": r.json()["id"]})

            r = await c.post("/api/v1/surveys", json={"sensor": "surveyor", "name": "Surveyed Hall"})
            assert r.status_code == 201, r.text
            sid = r.json()["id"]
            assert r.json()["state"] == "recording"
            again = await c.post("/api/v1/surveys", json={"sensor": "surveyor", "name": "x"})
            assert again.status_code == 409

            async def recorded() -> bool:
                return (await _survey(c, sid))["frames"] >= SURVEY_FRAMES

            await wait_for(recorded, timeout=60, interval=0.2)
            mid = await _survey(c, sid)
            assert 0 < mid["coverage"] <= 1
            r = await c.post(f"/api/v1/surveys/{sid}/finish")
            assert r.status_code == 202, r.text
            assert r.json()["state"] == "building"
            seq_before = (await c.get("/api/v1/sensors/worker/pose")).json()["seq"]

            async def built() -> dict | None:
                s = await _survey(c, sid)
                return s if s["state"] in ("done", "failed") else None

            done = await wait_for(built, timeout=150, interval=0.3)
            assert done["state"] == "done", done  # the error says why the builder failed
            assert done["room_id"] == "surveyed-hall@1" and done["progress"] == 1.0
            # Tracking of the other sensor went on while the room was built.
            seq_after = (await c.get("/api/v1/sensors/worker/pose")).json()["seq"]
            assert seq_after > seq_before + 8

            room = (await c.get("/api/v1/rooms/surveyed-hall")).json()
            assert room["source"] == "survey" and room["document"]["meta"]["frames"] >= SURVEY_FRAMES
            assert len(room["document"]["points"]) > 100

            r = await c.put("/api/v1/sensors/surveyor/room", json={"room_id": "surveyed-hall"})
            assert r.status_code == 200 and r.json()["room_id"] == "surveyed-hall@1"

            # The surveyed room has its own (standard) frame, so compare what is frame-free:
            # the distances between poses must match the true distances.
            poses: list[dict] = []

            async def tracked() -> bool:
                hist = (
                    await c.get("/api/v1/sensors/surveyor/poses", params={"limit": 400})
                ).json()
                poses[:] = [
                    m for m in hist
                    if m["room_id"] == "surveyed-hall@1" and m["status"] == "tracking"
                    and m["quality"] >= 0.5
                ]
                return len(poses) >= 24

            await wait_for(tracked, timeout=60, interval=0.25)
            errs = []
            for a, b in itertools.combinations(poses[-24:], 2):
                ta = emu.truth_for_stamp(a["sensor_ts_ms"])
                tb = emu.truth_for_stamp(b["sensor_ts_ms"])
                d_est = math.hypot(a["x"] - b["x"], a["y"] - b["y"])
                d_true = math.hypot(ta.x - tb.x, ta.y - tb.y)
                errs.append(abs(d_est - d_true))
            errs.sort()
            assert errs[len(errs) // 2] < 0.02, errs[len(errs) // 2]
            assert errs[int(0.9 * len(errs))] < 0.05


async def test_bad_input_with_live_sensors(tmp_path) -> None:
    async with emulated_sensor("paper", seed=5, speed=0.5) as emu, emulated_sensor(
        "pillars", seed=6, speed=0.5
    ) as doomed:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[
                {"id": "live", "host": "127.0.0.1", "port": emu.address[1]},
                {"id": "doomed", "host": "127.0.0.1", "port": doomed.address[1]},
                # Nothing listens there: a sensor that never delivers a frame.
                {"id": "ghost", "host": "127.0.0.1", "port": free_port()},
            ],
            pipeline={"workers": 1},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            r = await c.post("/api/v1/rooms", json=builtin_doc("paper"))
            await c.put("/api/v1/sensors/live/room", json={"room_id": "paper"})
            rooms_before = (await c.get("/api/v1/rooms")).json()

            # Deleting the active room: 409, the room stays.
            r = await c.delete("/api/v1/rooms/paper")
            assert r.status_code == 409 and r.json()["error"] == "conflict"
            # Unknown rooms and versions.
            assert (await c.put("/api/v1/sensors/live/room", json={"room_id": "nope"})).status_code == 404
            assert (await c.put("/api/v1/sensors/live/room", json={"room_id": "paper@9"})).status_code == 404
            # No room on ghost: an initial pose has nothing to seed.
            r = await c.post("/api/v1/sensors/ghost/initial-pose", json={"x": 0, "y": 0, "theta": 0})
            assert r.status_code == 409
            r = await c.post("/api/v1/sensors/live/initial-pose", json={"x": 1, "y": 1, "theta": 0})
            assert r.status_code == 200 and r.json()["accepted"] is True
            assert (await c.get("/api/v1/sensors/ghost/pose")).status_code == 404

            # Finishing a survey with no frames: 409 and it keeps recording; cancel ends it.
            r = await c.post("/api/v1/surveys", json={"sensor": "ghost", "name": "empty"})
            ghost_sid = r.json()["id"]
            r = await c.post(f"/api/v1/surveys/{ghost_sid}/finish")
            assert r.status_code == 409
            assert (await _survey(c, ghost_sid))["state"] == "recording"
            r = await c.post(f"/api/v1/surveys/{ghost_sid}/cancel")
            assert r.status_code == 200 and r.json()["state"] == "cancelled"
            assert (await c.post(f"/api/v1/surveys/{ghost_sid}/cancel")).status_code == 409
            assert (await c.post(f"/api/v1/surveys/{ghost_sid}/finish")).status_code == 409

            # The emulator dies mid-survey: the survey fails, nothing is stored.
            r = await c.post("/api/v1/surveys", json={"sensor": "doomed", "name": "never"})
            sid = r.json()["id"]

            async def some_frames() -> bool:
                return (await _survey(c, sid))["frames"] >= 10

            await wait_for(some_frames, timeout=30, interval=0.1)
            await doomed.stop()

            async def failed() -> bool:
                return (await _survey(c, sid))["state"] == "failed"

            await wait_for(failed, timeout=30, interval=0.1)
            assert "disconnected" in (await _survey(c, sid))["error"]
            assert (await c.post(f"/api/v1/surveys/{sid}/finish")).status_code == 409
            assert (await c.get("/api/v1/rooms")).json() == rooms_before
            assert "never" not in {r["id"] for r in (await c.get("/api/v1/rooms")).json()}

            # WebSocket for an unknown sensor is refused with a 4404 close.
            ws_url = url.replace("http", "ws") + "/api/v1/ws/poses?sensor=nope"
            with pytest.raises(ConnectionClosed) as ei:
                async with connect(ws_url) as ws:
                    await asyncio.wait_for(ws.recv(), 5)
            assert ei.value.rcvd is not None and ei.value.rcvd.code == 4404

            # A room switch lands between two frames: the history changes room once, in order.
            await c.post("/api/v1/rooms", json=builtin_doc("pillars"))
            seq_switch = (await c.get("/api/v1/sensors/live/pose")).json()["seq"]
            r = await c.put("/api/v1/sensors/live/room", json={"room_id": "pillars"})
            assert r.status_code == 200 and r.json()["room_id"] == "pillars@1"

            async def switched() -> bool:
                m = (await c.get("/api/v1/sensors/live/pose")).json()
                return bool(m["room_id"] == "pillars@1")

            await wait_for(switched, timeout=30, interval=0.1)
            hist = (await c.get("/api/v1/sensors/live/poses", params={"limit": 1000})).json()
            rooms = [m["room_id"] for m in hist if m["seq"] >= seq_switch]
            first_new = rooms.index("pillars@1")
            assert set(rooms[:first_new]) <= {"paper@1"} and set(rooms[first_new:]) == {"pillars@1"}
            # Now paper is free to delete; pillars is not.
            assert (await c.delete("/api/v1/rooms/paper")).status_code == 204
            assert (await c.delete("/api/v1/rooms/pillars")).status_code == 409

            # The live sensor carried on through all of it.
            # (A frame the scan did not confirm, e.g. under load right after the switch, coasts.)
            assert (await c.get("/api/v1/sensors/live/pose")).json()["status"] in (
                "tracking", "coasting", "relocalizing", "initializing",
            )
            st = (await c.get("/api/v1/sensors/doomed")).json()
            assert st["connected"] is False
