"""The bridge of one instance among several (``owns`` given), against a real mosquitto: it
speaks only for the sensors it owns, says ONLINE when it takes one and OFFLINE when it lets
one go (``release``), and answers a broken message on an owned sensor's connection topic
(another client's late will) with ONLINE again."""

from __future__ import annotations

import asyncio
import json

import aiomqtt
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker, Collector, retained
from tests.helpers.service import wait_for
from tests.test_mqtt_bridge import Producer, _bridge, _stop

from roompose.mqtt.config import MqttPublishers, MqttSettings
from roompose.poses import PoseBus

broker = mqtt_helpers.broker


def conn(sensor: str) -> str:
    return f"uagv/v2/roompose/{sensor}/connection"


async def state_of(port: int, sensor: str) -> str | None:
    raw = await retained(port, conn(sensor), timeout=1.0)
    return None if raw is None else str(json.loads(raw)["connectionState"])


def sensors_seen(col: Collector, since: int, kind: str) -> set[str]:
    return {tp.split("/")[3] for _, tp, _, _ in col.messages[since:] if tp.endswith(kind)}


async def test_only_owned_sensors_are_spoken_for_and_wills_follow_ownership(
    broker: Broker,
) -> None:
    owned = {"s1"}
    bus = PoseBus()
    settings = MqttSettings(url=broker.url, publish=MqttPublishers(connection=True))
    async with Collector(broker.port, ["#"]) as col:
        bridge, task = await _bridge(settings, bus, sensors={"s1": None, "s2": None},
                                     owns=lambda s: s in owned)
        try:
            prod = Producer(bus, ["s1", "s2"])
            await wait_for(lambda: bridge.status()["will_holders_connected"].get("s1:connection"),
                           timeout=10)
            mark = len(col.messages)
            await prod.run(8)
            await wait_for(lambda: "s1" in sensors_seen(col, mark, "/visualization"), timeout=5)
            assert sensors_seen(col, mark, "/visualization") == {"s1"}
            assert not any("/s2/" in tp for _, tp, _, _ in col.messages)
            assert bridge.status()["not_owned"] >= 8
            assert await state_of(broker.port, "s1") == "ONLINE"

            # Let s1 go (as the cluster does before releasing its lease): OFFLINE, then silence.
            owned.discard("s1")
            await bridge.release("s1")
            assert await state_of(broker.port, "s1") == "OFFLINE"
            assert await retained(broker.port, "roompose/s1/status") == b"offline"
            mark = len(col.messages)
            await prod.run(8)
            await asyncio.sleep(0.3)
            assert sensors_seen(col, mark, "/visualization") == set()

            # Take s2: ONLINE at once (within a poll), then its poses.
            owned.add("s2")
            await wait_for(lambda: bridge.status()["will_holders_connected"].get("s2:connection"),
                           timeout=10)
            mark = len(col.messages)
            await prod.run(8)
            await wait_for(lambda: "s2" in sensors_seen(col, mark, "/visualization"), timeout=5)
            assert await state_of(broker.port, "s2") == "ONLINE"

            # Another client's will lands on s2's connection topic: answered with ONLINE.
            async with aiomqtt.Client("127.0.0.1", broker.port) as other:
                await other.publish(conn("s2"), json.dumps({"connectionState": "CONNECTIONBROKEN"}),
                                    qos=1, retain=True)

            async def online_again() -> bool:
                return await state_of(broker.port, "s2") == "ONLINE"

            await wait_for(online_again, timeout=10, interval=0.2)
        finally:
            await _stop(task)
    assert await state_of(broker.port, "s2") == "OFFLINE"  # shut down cleanly
    assert await state_of(broker.port, "s1") == "OFFLINE"  # not spoken for since its release
