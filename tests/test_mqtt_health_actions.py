"""The AGV controller's view over a real broker: initPosition outcomes on
``roompose/{sensor}/actions``, and a sensor that is unplugged turning its retained status to
``offline`` with an uninitialized visualization — the real service with an emulated NAV-350."""

from __future__ import annotations

import json
import math
from typing import Any

import aiomqtt
import httpx
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker, Collector, wait_retained
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for

from roompose.settings import Settings
from roompose.sim import builtin_doc

broker = mqtt_helpers.broker

SENSOR = "fl-07"
BASE = f"uagv/v2/roompose/{SENSOR}"
ACTIONS = f"roompose/{SENSOR}/actions"


async def _send(port: int, action_id: str, params: dict[str, Any]) -> None:
    msg = {
        "headerId": 1, "timestamp": "2026-12-13T08:00:00.00Z", "version": "2.1.0",
        "manufacturer": "roompose", "serialNumber": SENSOR,
        "actions": [{
            "actionType": "initPosition", "actionId": action_id, "blockingType": "HARD",
            "actionParameters": [{"key": k, "value": v} for k, v in params.items()],
        }],
    }
    async with aiomqtt.Client("127.0.0.1", port) as c:
        await c.publish(f"{BASE}/instantActions", json.dumps(msg), qos=1)


def _results(col: Collector, action_id: str) -> list[str]:
    return [m["result"] for m in col.json_on(ACTIONS) if m["action_id"] == action_id]


async def test_init_position_outcomes_and_unplugged_sensor(broker: Broker, tmp_path) -> None:
    async with emulated_sensor("paper", seed=5, speed=0.5) as emu:
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": SENSOR, "host": "127.0.0.1", "port": emu.address[1]}],
            pipeline={"workers": 1},
            mqtt={"url": broker.url},
        )
        async with running_server(settings) as (url, _app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as http, Collector(broker.port, [f"{BASE}/#", f"roompose/{SENSOR}/#"]) as col:
            room = (await http.post("/api/v1/rooms", json=builtin_doc("paper"))).json()
            await http.put(f"/api/v1/sensors/{SENSOR}/room", json={"room_id": room["ref"]})

            async def tracking() -> Any:
                r = await http.get(f"/api/v1/sensors/{SENSOR}/pose")
                return r.json() if r.status_code == 200 and r.json()["status"] == "tracking" else None

            pose = await wait_for(tracking, timeout=60)
            await wait_retained(broker.port, f"roompose/{SENSOR}/status", b"online")

            # Rejected (no x) and failed (unknown map): before, invisible without `state`.
            await _send(broker.port, "bad", {"y": "1.0", "theta": "0.0"})
            await _send(broker.port, "nomap", {"x": "0", "y": "0", "theta": "0", "mapId": "nope"})
            await col.wait_for(lambda: _results(col, "bad") and _results(col, "nomap"), 20)
            assert _results(col, "bad") == ["rejected"]
            assert _results(col, "nomap") == ["failed"]
            failed = next(m for m in col.json_on(ACTIONS) if m["action_id"] == "nomap")
            assert "nope" in failed["reason"] and failed["stamp"].endswith("Z")

            # The true pose: accepted, then confirmed by tracking.
            await _send(broker.port, "good", {"x": str(pose["x"]), "y": str(pose["y"]),
                                              "theta": str(pose["theta"])})
            await col.wait_for(lambda: len(_results(col, "good")) == 2, 30)
            assert _results(col, "good") == ["accepted", "confirmed"]

            # A seed far from the truth (the hall's other side, turned round): the scan does
            # not fit it, relocalization wins, and the controller is told so.
            far = (-pose["x"] * 0.5 - 2.0 * math.copysign(1, pose["x"]), -pose["y"] * 0.5,
                   math.remainder(pose["theta"] + math.pi, math.tau))
            await _send(broker.port, "wrong", {"x": str(far[0]), "y": str(far[1]),
                                               "theta": str(far[2])})
            await col.wait_for(lambda: len(_results(col, "wrong")) == 2, 40)
            assert _results(col, "wrong") == ["accepted", "overridden"]
            last = next(m for m in col.json_on(ACTIONS)
                        if m["action_id"] == "wrong" and m["result"] == "overridden")
            assert math.hypot(last["pose"]["x"] - far[0], last["pose"]["y"] - far[1]) > 2.0

            # Unplug the sensor: retained status offline, last visualization uninitialized.
            seen = len(col.on(f"{BASE}/visualization"))
            await emu.stop()
            await wait_retained(broker.port, f"roompose/{SENSOR}/status", b"offline", timeout=20)
            await col.wait_for(lambda: len(col.on(f"{BASE}/visualization")) > seen, 10)
            vis = col.json_on(f"{BASE}/visualization")[-1]
            assert vis["agvPosition"]["positionInitialized"] is False
            assert col.json_on(f"roompose/{SENSOR}/pose")[-1]["status"] == "stale"

            async def rest_stale() -> bool:
                r = await http.get(f"/api/v1/sensors/{SENSOR}/pose")
                return bool(r.json()["status"] == "stale")

            await wait_for(rest_stale, timeout=10)  # REST agrees once stale_after_s passed
