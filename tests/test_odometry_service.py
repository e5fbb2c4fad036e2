"""End to end: odometry into the service over REST and MQTT, with an emulated NAV-350 on TCP.

Odometry is the emulator's true trajectory (the odometry frame = the room frame here), fed
ahead of the scans so that the frames' stamps are covered: samples are accepted and counted,
the localizer gets them (``frames_with_odometry``), the vehicle's velocity reaches the device
as ``mNPOSSetSpeed``, and malformed or bad samples are refused with reasons on both paths.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime, timedelta
from typing import Any

import aiomqtt
import httpx
import numpy as np
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for

from roompose.settings import Settings
from roompose.sim import builtin_doc

broker = mqtt_helpers.broker
SENSOR = "fl-1"
OP = {"Authorization": "Bearer op-secret"}
VIEW = {"Authorization": "Bearer view-secret"}


def _truth_samples(emu: Any, stamp0_ms: int, seconds: float, step_ms: int = 40) -> list[dict]:
    """Cumulative odometry poses from the emulator's trajectory, every ``step_ms``."""
    sim = emu.sim
    stamps = np.arange(stamp0_ms, stamp0_ms + int(seconds * 1000), step_ms)
    t = (stamps - sim.stamp0_ms) / 1000.0 + sim.t0
    poses = sim.trajectory.pose_at(t)
    return [
        {"stamp": int(s), "x": float(p[0]), "y": float(p[1]), "theta": float(p[2])}
        for s, p in zip(stamps, poses, strict=True)
    ]


async def _tracking(http: httpx.AsyncClient, sensor: str, after_seq: int = -1) -> dict:
    """A tracking pose newer than ``after_seq``."""

    async def ok() -> dict | None:
        r = await http.get(f"/api/v1/sensors/{sensor}/pose")
        if r.status_code != 200:
            return None
        m = r.json()
        return m if m["status"] == "tracking" and m["seq"] > after_seq else None

    return await wait_for(ok, 60)


async def test_rest_odometry_end_to_end(tmp_path) -> None:
    async with emulated_sensor("paper", seed=3, speed=0.5) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": SENSOR, "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
            auth={"tokens": {"op-secret": "operator", "view-secret": "viewer"}},
        )
        async with running_server(settings) as (url, app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as http:
            r = await http.post("/api/v1/rooms", json=builtin_doc("paper"), headers=OP)
            assert r.status_code == 201, r.text
            r = await http.put(
                f"/api/v1/sensors/{SENSOR}/room", json={"room_id": r.json()["id"]}, headers=OP
            )
            assert r.status_code == 200, r.text
            http.headers.update(VIEW)
            latest = await _tracking(http, SENSOR)
            path = f"/api/v1/sensors/{SENSOR}/odometry"
            one = {"stamp": int(latest["sensor_ts_ms"]), "vx": 0.5, "omega": 0.0}

            # --- roles and shape
            assert (await http.post(path, json=one, headers={"Authorization": ""})).status_code == 401
            assert (await http.post(path, json=one)).status_code == 403
            r = await http.post("/api/v1/sensors/nope/odometry", json=one, headers=OP)
            assert r.status_code == 404
            for bad, where in [
                ({"stamp": 5, "vx": 1.0}, "samples.0"),  # no omega
                ({"stamp": 5, "vx": 1.0, "omega": 0.0, "x": 1.0}, "samples.0"),  # both kinds
                ({"stamp": 5.5, "vx": 1.0, "omega": 0.0}, "samples.0.stamp"),
                ({"stamp": "yesterday", "vx": 1.0, "omega": 0.0}, "samples.0.stamp"),
                ({"samples": []}, "samples"),
                ({"stamp": 5, "vx": 1.0, "omega": 0.0, "speed": 2}, "samples.0.speed"),
            ]:
                r = await http.post(path, json=bad, headers=OP)
                assert r.status_code == 422, (bad, r.text)
                body = r.json()
                assert body["error"] == "invalid_request" and body["path"].endswith(where), body

            # --- a batch of true poses covering the next seconds of scans
            stamp0 = int(latest["sensor_ts_ms"])
            samples = _truth_samples(emu, stamp0, 6.0)
            r = await http.post(path, json={"samples": samples}, headers=OP)
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["accepted"] == len(samples) and body["rejected"] == {}
            assert body["results"] == [None] * len(samples)

            pipe = app.state.service.pipelines[SENSOR]
            await wait_for(lambda: pipe.odom_counters.frames_with_odometry >= 8, 20)
            st = (await http.get(f"/api/v1/sensors/{SENSOR}")).json()
            assert st["odometry"]["accepted"] == len(samples)
            assert st["odometry"]["frames_with_odometry"] >= 8
            assert st["odometry"]["last_stamp_ms"] == samples[-1]["stamp"]
            # tracking goes on with odometry (the truth: no disagreement with the scans), and
            # the worker took every frame
            assert st["errors"] == 0 and pipe.counters.errors == 0
            m = await _tracking(http, SENSOR, after_seq=pipe.seq)
            truth = emu.truth_for_stamp(int(m["sensor_ts_ms"]))
            assert math.hypot(m["x"] - truth.x, m["y"] - truth.y) < 0.05

            # --- the velocity reached the device (mNPOSSetSpeed, rate limited to ≤ 8 Hz)
            await wait_for(lambda: emu.speeds_received >= 1, 10)
            conn = st["connection"]["counters"]
            assert conn["speed_refused"] == 0
            assert emu.speeds_received <= len(samples)
            assert st["odometry"]["speeds_forwarded"] == len(samples) - 1  # a pair per velocity
            sp = emu.last_speed
            assert sp is not None and sp.coord_base == 0
            assert 0.2 <= math.hypot(sp.vx, sp.vy) / 1000.0 <= 0.8  # the drive runs at 0.5 m/s

            # --- bad samples: counted reasons, tracking unharmed
            last = samples[-1]
            bad_batch = [
                {**last, "stamp": last["stamp"] + 40, "x": float("nan")},  # not finite
                {**last, "stamp": last["stamp"] - 4000},  # stamp going back
            ]
            # NaN is not strict JSON, but Python and many producers write it: sent as such
            r = await http.post(path, content=json.dumps({"samples": bad_batch}),
                                headers={**OP, "Content-Type": "application/json"})
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["accepted"] == 0 and all(x is not None for x in body["results"])
            assert body["results"] == ["non-finite value", "stamp went back"]
            assert sum(body["rejected"].values()) == 2
            st = (await http.get(f"/api/v1/sensors/{SENSOR}")).json()
            assert sum(st["odometry"]["rejected"].values()) == 2
            metrics = (await http.get("/metrics")).text
            assert f'roompose_odometry_accepted_total{{sensor="{SENSOR}"}} {len(samples)}.0' in metrics
            for reason, n in body["rejected"].items():
                assert (
                    f'roompose_odometry_rejected_total{{reason="{reason}",sensor="{SENSOR}"}} {n}.0'
                    in metrics
                ) or (
                    f'roompose_odometry_rejected_total{{sensor="{SENSOR}",reason="{reason}"}} {n}.0'
                    in metrics
                ), metrics

            # --- ISO times are converted with the sensor's clock offset
            m = await _tracking(http, SENSOR)
            wall = datetime.fromisoformat(m["stamp"].replace("Z", "+00:00"))
            iso = (wall + timedelta(seconds=8)).astimezone(UTC).isoformat()
            r = await http.post(path, json={"stamp": iso, "vx": 0.5, "omega": 0.0}, headers=OP)
            assert r.status_code == 200, r.text
            assert r.json()["accepted"] == 1, r.json()
            got = pipe.odom_counters.last_stamp_ms
            assert got is not None and abs(got - (int(m["sensor_ts_ms"]) + 8000)) <= 50


async def test_mqtt_odometry_end_to_end(broker: Broker, tmp_path) -> None:
    async with emulated_sensor("paper", seed=4, speed=0.5) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": SENSOR, "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
            mqtt={"url": broker.url},
        )
        async with running_server(settings) as (url, app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as http:
            svc = app.state.service
            r = await http.post("/api/v1/rooms", json=builtin_doc("paper"))
            await http.put(f"/api/v1/sensors/{SENSOR}/room", json={"room_id": r.json()["id"]})
            await wait_for(lambda: svc.adapters["mqtt"].bridge.status()["connected"], 30)
            latest = await _tracking(http, SENSOR)
            samples = _truth_samples(emu, int(latest["sensor_ts_ms"]), 5.0)
            topic = f"roompose/{SENSOR}/odometry"
            async with aiomqtt.Client("127.0.0.1", broker.port) as c:
                # a batch, then single samples, then garbage and bad values
                await c.publish(topic, json.dumps({"samples": samples[:60]}), qos=1)
                for s in samples[60:]:
                    await c.publish(topic, json.dumps(s), qos=1)
                await c.publish(topic, b"not json", qos=1)
                await c.publish(topic, json.dumps({"stamp": 1, "vx": 1.0}), qos=1)
                bad = {**samples[-1], "stamp": samples[-1]["stamp"] + 40, "theta": float("nan")}
                await c.publish(topic, json.dumps(bad), qos=1)

            pipe = svc.pipelines[SENSOR]
            await wait_for(lambda: svc.adapters["mqtt"].bridge.status()["odometry_malformed"] >= 2, 10)
            await wait_for(lambda: sum(pipe.odom_counters.rejected.values()) >= 1, 10)
            st = (await http.get(f"/api/v1/sensors/{SENSOR}")).json()
            assert st["odometry"]["accepted"] == len(samples)
            assert sum(st["odometry"]["rejected"].values()) == 1
            mq = svc.adapters["mqtt"].bridge.status()
            assert mq["odometry_messages"] == 1 + (len(samples) - 60) + 3
            assert mq["odometry_malformed"] == 2
            await wait_for(lambda: pipe.odom_counters.frames_with_odometry >= 8, 20)
            await wait_for(lambda: emu.speeds_received >= 1, 10)
            # the bridge and the service are still up, and tracking with the odometry
            seq = pipe.seq
            m = await _tracking(http, SENSOR, after_seq=seq)
            assert pipe.counters.errors == 0
            truth = emu.truth_for_stamp(int(m["sensor_ts_ms"]))
            assert math.hypot(m["x"] - truth.x, m["y"] - truth.y) < 0.05


async def test_odometry_that_sticks_while_the_vehicle_drives_is_ignored_and_counted(tmp_path) -> None:
    """The emulated vehicle drives at 1 m/s; the odometry posted says it stands where it was
    (a stuck encoder). The scan wins: after 8 contradicted frames the localizer ignores the
    odometry, the frames are ``tracking`` on the scan alone with the reason saying so and on
    the true pose, and the sensor's status and ``/metrics`` count the frames ignored."""
    async with emulated_sensor("paper", seed=5, speed=1.0) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": SENSOR, "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
        )
        async with running_server(settings) as (url, app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as http:
            r = await http.post("/api/v1/rooms", json=builtin_doc("paper"))
            assert r.status_code == 201, r.text
            r = await http.put(f"/api/v1/sensors/{SENSOR}/room", json={"room_id": r.json()["id"]})
            assert r.status_code == 200, r.text
            latest = await _tracking(http, SENSOR)
            stamp0 = int(latest["sensor_ts_ms"])
            stuck = [{**s, "x": 0.0, "y": 0.0, "theta": 0.0} for s in _truth_samples(emu, stamp0, 8.0)]
            r = await http.post(f"/api/v1/sensors/{SENSOR}/odometry", json={"samples": stuck})
            assert r.status_code == 200 and r.json()["accepted"] == len(stuck), r.text
            pipe = app.state.service.pipelines[SENSOR]
            await wait_for(lambda: pipe.odom_counters.frames_odometry_ignored >= 4, 30)

            async def tracked_without_odometry() -> dict | None:
                m = (await http.get(f"/api/v1/sensors/{SENSOR}/pose")).json()
                ok = m["status"] == "tracking" and "odometry ignored" in (m.get("reason") or "")
                return m if ok else None

            m = await wait_for(tracked_without_odometry, 20)
            truth = emu.truth_for_stamp(int(m["sensor_ts_ms"]))
            assert math.hypot(m["x"] - truth.x, m["y"] - truth.y) < 0.05, (m, truth)
            sensor = (await http.get(f"/api/v1/sensors/{SENSOR}")).json()
            st = sensor["odometry"]
            # 8 contradicted frames, then 4 ignored: each was published, or fitted unpublished
            # with the next one (late on a busy machine: ``bridged``, not counted with odometry).
            assert st["frames_odometry_ignored"] >= 4, st
            assert st["frames_with_odometry"] + sensor["bridged"] >= 12, (st, sensor["bridged"])
            metrics = (await http.get("/metrics")).text
            line = next(x for x in metrics.splitlines()
                        if x.startswith(f'roompose_odometry_ignored_frames_total{{sensor="{SENSOR}"}}'))
            assert float(line.split()[-1]) >= 4, line
