"""End to end: the app under uvicorn, two emulated NAV-350s on loopback TCP (CoLa A and B),
rooms uploaded and activated over HTTP, poses over REST and WebSocket against ground truth;
a restart resumes from the stored last good pose."""

from __future__ import annotations

import asyncio
import gc
import json
import statistics

import httpx
from tests.helpers.service import (
    emulated_sensor,
    metric_samples,
    pose_error,
    running_server,
    sqlite_url,
    wait_for,
)
from websockets.asyncio.client import connect

from roompose.settings import Settings
from roompose.sim import builtin_doc

SCENES = {"fl-a": "paper", "fl-b": "pillars"}


def _good(m: dict) -> bool:
    return m["status"] == "tracking" and m["quality"] >= 0.5


def _p95(sorted_vals: list[float]) -> float:
    return sorted_vals[int(0.95 * (len(sorted_vals) - 1))]


async def test_two_sensors_rest_ws_ground_truth_and_resume(tmp_path) -> None:
    async with emulated_sensor("paper", seed=1, dialect="A", speed=0.5) as emu_a, emulated_sensor(
        "pillars", seed=2, dialect="B", speed=0.5
    ) as emu_b:
        emus = {"fl-a": emu_a, "fl-b": emu_b}
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[
                {"id": sid, "host": "127.0.0.1", "port": emus[sid].address[1]} for sid in emus
            ],
            pipeline={"workers": 2, "save_pose_every_s": 0.5},
        )
        gc.unfreeze()  # whatever an earlier test froze in this process
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            # Start-up froze what it built, so full collections do not stall the event loop.
            assert gc.get_freeze_count() > 10_000
            for sid, scene in SCENES.items():
                r = await c.post("/api/v1/rooms", json=builtin_doc(scene))
                assert r.status_code == 201, r.text
                r = await c.put(f"/api/v1/sensors/{sid}/room", json={"room_id": r.json()["id"]})
                assert r.status_code == 200 and r.json()["room_id"] == f"{scene}@1"

            # WebSocket: poses of both sensors as they are produced.
            ws_url = url.replace("http", "ws") + "/api/v1/ws/poses"
            got: dict[str, list[dict]] = {sid: [] for sid in emus}
            async with connect(ws_url) as ws:

                async def enough() -> bool:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    got[msg["sensor"]].append(msg)
                    return all(
                        sum(m["status"] == "tracking" for m in v) >= 60 for v in got.values()
                    )

                await wait_for(enough, timeout=60, interval=0)
            for sid, msgs in got.items():
                seqs = [m["seq"] for m in msgs]
                assert seqs == sorted(seqs), "frames of a sensor must stay in order"
                assert all(m["room_id"] == f"{SCENES[sid]}@1" for m in msgs)
                tracking = [m for m in msgs if _good(m)][5:]
                errs = [pose_error(m, emus[sid]) for m in tracking]
                dxy = sorted(e[0] for e in errs)
                dth = sorted(e[1] for e in errs)
                # The localizer coasts through a few poorly matched frames with cm errors (it
                # says so in quality); of the confident poses 95 % must be within 1 cm.
                assert _p95(dxy) < 0.01, (sid, _p95(dxy), statistics.median(dxy), dxy[-1])
                assert statistics.median(dxy) < 0.003
                assert _p95(dth) < 0.01
                assert all(m["stamp"].endswith("Z") for m in msgs)

            # A per-sensor stream only carries that sensor.
            async with connect(ws_url + "?sensor=fl-b") as ws:
                only = [json.loads(await asyncio.wait_for(ws.recv(), 10)) for _ in range(5)]
            assert {m["sensor"] for m in only} == {"fl-b"}

            # REST: latest of all, latest of one, bounded history — same accuracy.
            latest = (await c.get("/api/v1/poses")).json()
            st_by_sensor: dict[str, dict] = {}
            assert sorted(m["sensor"] for m in latest) == ["fl-a", "fl-b"]
            for sid in emus:
                one = (await c.get(f"/api/v1/sensors/{sid}/pose")).json()
                assert one["status"] == "tracking" and one["sensor"] == sid
                full = (await c.get(f"/api/v1/sensors/{sid}/poses", params={"limit": 400})).json()
                assert one["seq"] <= full[-1]["seq"]
                rest_err = sorted(
                    pose_error(m, emus[sid])[0] for m in full if _good(m)
                )
                assert len(rest_err) >= 30 and _p95(rest_err) < 0.01
                hist = (await c.get(f"/api/v1/sensors/{sid}/poses", params={"limit": 7})).json()
                assert len(hist) == 7 and hist[-1]["seq"] >= hist[0]["seq"] + 6
                since = hist[2]["stamp"]
                newer = (await c.get(f"/api/v1/sensors/{sid}/poses", params={"since": since})).json()
                assert newer and all(m["stamp"] > since for m in newer)
                st = (await c.get(f"/api/v1/sensors/{sid}")).json()
                st_by_sensor[sid] = st
                assert st["connected"] and st["frames"] > 30 and st["active_room"]
                assert st["resumed_from"] is None
            ready = await c.get("/readyz")
            assert ready.status_code == 200, ready.text
            samples = metric_samples((await c.get("/metrics")).text)
            for sid in emus:
                lab = (("sensor", sid),)
                by_status = {
                    dict(k[1])["status"]: v for k, v in samples.items()
                    if k[0] == "roompose_poses_total" and dict(k[1])["sensor"] == sid
                }
                # Counted after the status read above, so at least as many; every pose is
                # counted once, timed once and localized once, in one step of the pipeline.
                assert by_status["tracking"] >= st_by_sensor[sid]["poses_by_status"]["tracking"] > 30
                total = sum(by_status.values())
                assert samples[("roompose_pose_latency_seconds_count", lab)] == total
                assert samples[("roompose_localize_seconds_count", lab)] == total
                assert samples[("roompose_frames_total", lab)] >= total
                assert samples[("roompose_sensor_connected", lab)] == 1.0
            # Let the saver persist a tracking pose.
            await asyncio.sleep(1.0)

        # Restart on the same database: rooms stay active, tracking resumes from the pose.
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            for sid in emus:
                st = (await c.get(f"/api/v1/sensors/{sid}")).json()
                assert st["active_room"] == f"{SCENES[sid]}@1"
                assert st["resumed_from"] is not None and len(st["resumed_from"]) == 3

            async def tracking_again() -> bool:
                ps = (await c.get("/api/v1/poses")).json()
                return len(ps) == 2 and all(p["status"] == "tracking" for p in ps)

            await wait_for(tracking_again, timeout=30)
            for m in (await c.get("/api/v1/poses")).json():
                assert pose_error(m, emus[m["sensor"]])[0] < 0.05
