"""MQTT commands are held to the HTTP rules (issue 13, item 6): the same numeric limits, an
option to keep initPosition to the sensor's configured room, and a rate limit."""

from __future__ import annotations

import asyncio
import json
import time

import aiomqtt
import httpx
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker
from tests.helpers.service import box_room, running_server, sqlite_url, wait_for

from roompose.settings import Settings

broker = mqtt_helpers.broker
SENSOR = "demo"
TOPIC = f"uagv/v2/roompose/{SENSOR}/instantActions"


def init_msg(action: str, x: float, y: float, theta: float, map_id: str | None) -> str:
    params = [{"key": "x", "value": x}, {"key": "y", "value": y}, {"key": "theta", "value": theta}]
    if map_id:
        params.append({"key": "mapId", "value": map_id})
    return json.dumps({
        "headerId": 1, "timestamp": "2026-12-13T08:00:00.00Z", "version": "2.1.0",
        "manufacturer": "roompose", "serialNumber": SENSOR,
        "actions": [{"actionType": "initPosition", "actionId": action, "blockingType": "HARD",
                     "actionParameters": params}],
    })


async def test_mqtt_init_position_limits_rooms_and_rate(broker: Broker, tmp_path) -> None:
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        pipeline={"workers": 1},
        emulate=True,
        mqtt={"url": broker.url, "init_position_rooms": "configured"},
    )
    async with running_server(settings) as (url, app), httpx.AsyncClient(
        base_url=url, timeout=30
    ) as http:
        svc = app.state.service
        bridge = svc.adapters["mqtt"].bridge
        await wait_for(lambda: bridge.status()["connected"], 30)
        assert (await http.post("/api/v1/rooms", json=box_room("other"))).status_code == 201
        pipe = svc.pipelines[SENSOR]
        await wait_for(lambda: pipe.counters.localized > 8, 60)
        room0 = pipe.room.ref
        async with aiomqtt.Client("127.0.0.1", broker.port) as c:
            # An anonymous initPosition naming another room switched it before.
            await c.publish(TOPIC, init_msg("a1", 0.0, 0.0, 0.0, "other"), qos=1)
            # |x| = 10^6 was accepted over MQTT while HTTP stops at 1000.
            await c.publish(TOPIC, init_msg("a2", 1e6, 0.0, 0.0, None), qos=1)
            await wait_for(lambda: bridge.init_failures >= 2, 20)
            assert pipe.room.ref == room0
            failed = {a.action_id: a for a in bridge.vehicles[SENSOR].action_states
                      if a.status == "FAILED"}
            assert "configured" in failed["a1"].description, failed
            assert "1000" in failed["a2"].description, failed

            # A flood: 3 000 in a burst stalled the sensor for 2.3 s before.
            n0, applied0 = pipe.counters.localized, bridge.init_positions
            t0 = time.monotonic()
            for k in range(3000):
                await c.publish(TOPIC, init_msg(f"f{k}", 0.0, 0.0, 0.0, None), qos=0)
            await wait_for(lambda: bridge.received >= 3000, 30)
            flood_s = time.monotonic() - t0
            await asyncio.sleep(1.0)
            applied = bridge.init_positions - applied0
            # The token bucket lets through its burst (2 x rate) and then the rate for as long
            # as the flood lasted: a fixed 60 failed at load 11, where the flood took ~7 s and
            # 89-95 went through (20 + 10/s x 7 s), exactly what the bucket allows.
            per_s = bridge.settings.init_position_rate
            allowed = 2 * per_s + per_s * flood_s + 1
            assert applied <= allowed, (applied, allowed, flood_s)
            assert bridge.rate_limited >= 3000 - allowed, (bridge.rate_limited, allowed)
            assert bridge.status()["init_rate_limited"] == bridge.rate_limited
            # The sensor kept localizing through the flood.
            rate = (pipe.counters.localized - n0) / (time.monotonic() - t0)
            assert rate > 4, rate
