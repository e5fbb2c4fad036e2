"""End to end: the service with MQTT configured, the built-in emulated drive, a real broker.

Visualization arrives for every pose and matches REST (and the roompose pose topic carries
the REST messages exactly); ``initPosition`` over MQTT (numbers as strings) first kidnaps the
sensor into another stored room (``mapId``), then relocates it to its true pose in the right
room, and the visualization's ``mapId`` / ``positionInitialized`` follow.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import time

import aiomqtt
import httpx
import jsonschema
import yaml
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker, Collector, wait_retained
from tests.helpers.service import box_room, running_server, sqlite_url, wait_for

from roompose.mqtt.integrity import vouched
from roompose.settings import Settings

broker = mqtt_helpers.broker

SENSOR = "demo"
# the demo sensor has no vda5050 block: default manufacturer, serial number = sensor id
BASE = f"uagv/v2/roompose/{SENSOR}"


async def _send_init(port: int, x: float, y: float, theta: float, map_id: str, action: str) -> None:
    msg = {
        "headerId": 1,
        "timestamp": "2026-12-13T08:00:00.00Z",
        "version": "2.1.0",
        "manufacturer": "roompose",
        "serialNumber": SENSOR,
        "actions": [
            {
                "actionType": "initPosition",
                "actionId": action,
                "blockingType": "HARD",
                "actionParameters": [
                    # numbers as strings, as some fleet managers send them
                    {"key": "x", "value": f"{x:.4f}"},
                    {"key": "y", "value": f"{y:.4f}"},
                    {"key": "theta", "value": f"{theta:.5f}"},
                    {"key": "mapId", "value": map_id},
                    {"key": "lastNodeId", "value": "n1"},
                ],
            }
        ],
    }
    async with aiomqtt.Client("127.0.0.1", port) as c:
        await c.publish(f"{BASE}/instantActions", json.dumps(msg), qos=1)


async def test_service_visualization_and_init_position(
    broker: Broker, tmp_path, shared_dir
) -> None:
    validator = jsonschema.Draft202012Validator(
        json.loads((shared_dir / "vda5050/2.1.0/visualization.schema").read_text())
    )
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        pipeline={"workers": 1},
        emulate=True,
        mqtt={"url": broker.url},
    )
    async with running_server(settings) as (url, app):
        svc = app.state.service
        async with (
            httpx.AsyncClient(base_url=url, timeout=30) as http,
            Collector(broker.port, [f"{BASE}/#", f"roompose/{SENSOR}/#"]) as col,
        ):
            await wait_for(lambda: svc.adapters["mqtt"].bridge.status()["connected"], 30)
            await wait_retained(broker.port, f"roompose/{SENSOR}/status", b"online")
            ready = (await http.get("/readyz")).json()
            assert ready["mqtt"]["connected"] is True

            async def tracking() -> bool:
                r = await http.get(f"/api/v1/sensors/{SENSOR}/pose")
                return r.status_code == 200 and r.json()["status"] == "tracking"

            await wait_for(tracking, 60)
            n0 = len(col.messages)
            await asyncio.sleep(2.0)
            hist = (await http.get(f"/api/v1/sensors/{SENSOR}/poses", params={"limit": 200})).json()
            vis = [json.loads(p) for _, p in col.on(f"{BASE}/visualization")]
            assert len(col.messages) > n0

            # --- every REST pose has its visualization message with the same position
            by_stamp = {v["timestamp"]: v for v in vis}
            recent = [h for h in hist if h["stamp"] in by_stamp]
            assert len(recent) >= 8, (len(hist), len(vis))
            # no REST pose in the window covered by MQTT is missing there (the sensor rate)
            first = min(by_stamp)
            window = [h for h in hist if by_stamp and first <= h["stamp"] <= max(by_stamp)]
            assert len(window) == len(recent)
            for h in recent:
                v = by_stamp[h["stamp"]]
                validator.validate(v)
                p = v["agvPosition"]
                if h["x"] is not None:
                    assert (p["x"], p["y"]) == (h["x"], h["y"])
                    assert math.isclose(p["theta"], h["theta"], abs_tol=1e-9)
                assert p["mapId"] == h["room_id"]
                assert p["positionInitialized"] is vouched(h)
            poses_topic = col.json_on(f"roompose/{SENSOR}/pose")
            rest_by_seq = {h["seq"]: h for h in hist}
            matched = [m for m in poses_topic if m["seq"] in rest_by_seq]
            assert matched and all(m == rest_by_seq[m["seq"]] for m in matched)

            # --- kidnap: initPosition into another stored room (the wrong map) ...
            emu = app.state.system.emulators[0]
            room_ref = hist[-1]["room_id"]
            r = await http.post("/api/v1/rooms", json=box_room("hall-b"))
            assert r.status_code == 201, r.text
            other_ref = f"{r.json()['id']}@{r.json()['version']}"
            await _send_init(broker.port, 0.0, 0.0, 0.0, r.json()["id"], "kid-1")

            async def in_room(ref: str) -> bool:
                m = (await http.get(f"/api/v1/sensors/{SENSOR}/pose")).json()
                return m["room_id"] == ref

            await wait_for(lambda: in_room(other_ref), 15)
            s = (await http.get(f"/api/v1/sensors/{SENSOR}")).json()
            assert s["active_room"] == other_ref

            # ... then initPosition back into the right room at the vehicle's true pose
            good = svc.pipelines[SENSOR].last_good
            t = emu.truth_for_stamp(good.sensor_ts_ms if good else int(hist[-1]["sensor_ts_ms"]))
            t_sent = time.monotonic()
            await _send_init(broker.port, t.x, t.y, t.theta, room_ref.split("@")[0], "kid-2")

            async def relocated() -> bool:
                m = (await http.get(f"/api/v1/sensors/{SENSOR}/pose")).json()
                if m["room_id"] != room_ref or m["status"] != "tracking" or m["x"] is None:
                    return False
                tr = emu.truth_for_stamp(int(m["sensor_ts_ms"]))
                return math.hypot(m["x"] - tr.x, m["y"] - tr.y) < 0.15

            await wait_for(relocated, 15)
            st = svc.adapters["mqtt"].bridge.status()
            assert st["init_positions"] == 2 and st["init_failures"] == 0
            # and MQTT tells the controller the same: the right map, initialized
            await col.wait_for(
                lambda: any(
                    ts > t_sent
                    and json.loads(p).get("agvPosition", {}).get("positionInitialized")
                    and json.loads(p)["agvPosition"]["mapId"] == room_ref
                    for ts, p in col.on(f"{BASE}/visualization")
                ),
                timeout=10,
            )
            maps = {
                json.loads(p).get("agvPosition", {}).get("mapId")
                for _, p in col.on(f"{BASE}/visualization")
            }
            assert {room_ref, other_ref} <= maps
    # clean shutdown
    await wait_retained(broker.port, f"roompose/{SENSOR}/status", b"offline", timeout=5)


async def test_service_with_unreachable_broker_keeps_serving(tmp_path, caplog) -> None:
    from tests.conftest import free_port

    caplog.set_level("WARNING", logger="roompose.mqtt")
    url = f"mqtt://127.0.0.1:{free_port()}"
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        pipeline={"workers": 1},
        emulate=True,
        mqtt={"url": url, "reconnect_max_s": 0.5},
    )
    async with (
        running_server(settings) as (base, app),
        httpx.AsyncClient(base_url=base, timeout=30) as http,
    ):
        svc = app.state.service
        await wait_for(
            lambda: svc.adapters["mqtt"].bridge.status()["connect_failures"] >= 2, 30
        )

        async def posing() -> bool:
            r = await http.get(f"/api/v1/sensors/{SENSOR}/pose")
            return r.status_code == 200 and r.json()["status"] == "tracking"

        await wait_for(posing, 60)  # the pipeline is not held up by the missing broker
        r = await http.get("/readyz")
        body = r.json()
        assert r.status_code != 200 and body["ready"] is False
        assert body["mqtt"]["connected"] is False and "unreachable" in body["mqtt"]["last_error"]
        assert any(url in m.getMessage() for m in caplog.records if m.name == "roompose.mqtt")
        metrics = (await http.get("/metrics")).text
        assert "roompose_mqtt_connected 0.0" in metrics


async def test_hard_killed_service_leaves_offline_via_will(broker: Broker, tmp_path) -> None:
    import subprocess
    import sys

    from tests.conftest import free_port

    cfg = tmp_path / "roompose.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "http": {"host": "127.0.0.1", "port": free_port()},
                "database": {"url": sqlite_url(tmp_path)},
                "mqtt": {"url": broker.url, "keepalive": 5},
                "pipeline": {"workers": 1},
                "emulate": True,
            }
        )
    )
    topic = f"roompose/{SENSOR}/status"

    def serve() -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [sys.executable, "-m", "roompose.cli", "serve", "--config", str(cfg)],
            cwd=tmp_path,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own process group: the kill takes its workers too
        )

    def kill_hard(p: subprocess.Popen[bytes]) -> None:
        # SIGKILL to the whole group, as a container or cgroup kill would: no clean shutdown,
        # only the broker-held will speaks
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=10)

    proc = serve()
    try:
        await wait_retained(broker.port, topic, b"online", timeout=60)
        kill_hard(proc)
        await wait_retained(broker.port, topic, b"offline", timeout=10)
        proc = serve()
        await wait_retained(broker.port, topic, b"online", timeout=60)
    finally:
        kill_hard(proc)
