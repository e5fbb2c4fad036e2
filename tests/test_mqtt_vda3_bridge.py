"""VDA 5050 2.1 and 3.0 side by side on one bridge, against a real private mosquitto:
localized / positionInitialized and the FATAL LOCALIZATION_ERROR when lost and back, the
connection topic, every message against its official schema."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

import jsonschema
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker, Collector, wait_retained

from roompose.core.types import PoseStatus
from roompose.mqtt.bridge import MqttBridge
from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.poses import PoseBus, PoseMessage

broker = mqtt_helpers.broker

SENSORS = {
    "fl-07": Vda5050Identity(manufacturer="Acme", serial_number="FL-07"),
    "fl-08": Vda5050Identity(manufacturer="Acme", serial_number="FL-08", version="3.0"),
}
BASE = {"fl-07": "uagv/v2/Acme/FL-07", "fl-08": "uagv/v3/Acme/FL-08"}
FOLDER = {"fl-07": "2.1.0", "fl-08": "3.0"}
POS = {"fl-07": "agvPosition", "fl-08": "mobileRobotPosition"}
FLAG = {"fl-07": "positionInitialized", "fl-08": "localized"}


def _pose(sensor: str, seq: int, status: PoseStatus) -> PoseMessage:
    have = status != "lost"
    return PoseMessage(
        sensor=sensor,
        seq=seq,
        stamp=f"2026-12-15T08:00:{seq // 8 % 60:02d}.{seq % 8 * 125:03d}Z",
        sensor_ts_ms=seq * 125,
        x=1.0 + 0.01 * seq if have else None,
        y=2.0 if have else None,
        theta=0.5 if have else None,
        covariance=((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 1e-5)) if have else None,
        quality=0.9 if status == "tracking" else 0.1,
        status=status,
        room_id="hall-a@2",
        matched_ratio=0.8,
        latency_ms=2.0,
    )


def _has_error(st: dict[str, Any]) -> bool:
    return any(
        e["errorType"] == "LOCALIZATION_ERROR" and e["errorLevel"] == "FATAL" for e in st["errors"]
    )


async def test_lost_and_back_both_versions(broker: Broker, shared_dir) -> None:
    val = {
        (s, name): jsonschema.Draft202012Validator(
            json.loads((shared_dir / "vda5050" / FOLDER[s] / f"{name}.schema").read_text())
        )
        for s in SENSORS
        for name in ("state", "visualization", "connection")
    }
    settings = MqttSettings(
        url=broker.url,
        state_max_hz=0.2,  # slow ticks: every state seen below is one the latch triggered
        publish={"state": True, "connection": True},
    )
    bus = PoseBus()
    bridge = MqttBridge(settings, bus, SENSORS)
    async with Collector(broker.port, ["uagv/#"]) as col:
        task = asyncio.create_task(bridge.run())
        try:
            for s in SENSORS:
                got = json.loads(await _retained(broker, f"{BASE[s]}/connection", "ONLINE"))
                val[(s, "connection")].validate(got)
            seq = 0

            async def feed(status: str, n: int, until: Any) -> None:
                nonlocal seq
                for _ in range(n):
                    for s in SENSORS:
                        bus.publish(_pose(s, seq, status))
                    seq += 1
                    await asyncio.sleep(0.02)
                await col.wait_for(until, timeout=10)

            def states(s: str) -> list[dict[str, Any]]:
                return col.json_on(f"{BASE[s]}/state")

            await feed("tracking", 3, lambda: all(states(s) for s in SENSORS))
            n_before = {s: len(states(s)) for s in SENSORS}
            await feed(
                "lost", 2, lambda: all(any(_has_error(m) for m in states(s)) for s in SENSORS)
            )
            # held while relocalizing (not localized yet)
            await feed("relocalizing", 3, lambda: True)
            await asyncio.sleep(0.3)
            mid = {s: states(s)[-1] for s in SENSORS}
            # ... and every pose's visualization has arrived before the bridge is stopped
            # (the state can come first: cancelling then lost the last one, 9 of 10).
            await feed(
                "tracking",
                2,
                lambda: all(not _has_error(states(s)[-1])
                            and len(col.json_on(f"{BASE[s]}/visualization")) >= seq for s in SENSORS),
            )
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        await col.wait_for(
            lambda: all(
                json.loads(p)["connectionState"] == "OFFLINE"
                for s in SENSORS
                for p in [col.on(f"{BASE[s]}/connection")[-1][1]]
            ),
            timeout=5,
        )
    for s in SENSORS:
        sts = states(s)
        for m in sts:
            val[(s, "state")].validate(m)
        # the error came with the lost pose and went with the tracking one: state was sent at
        # the change, not at the (5 s) tick
        assert len(sts) >= n_before[s] + 2
        assert _has_error(mid[s])
        first_err = next(m for m in sts if _has_error(m))
        assert POS[s] not in first_err  # lost: no position is made up
        assert sts[0][POS[s]][FLAG[s]] is True and not _has_error(sts[0])
        last = sts[-1]
        assert last[POS[s]][FLAG[s]] is True and last["errors"] == []
        vis = col.json_on(f"{BASE[s]}/visualization")
        assert len(vis) >= 10
        for v in vis:
            val[(s, "visualization")].validate(v)
        flags = [v[POS[s]][FLAG[s]] for v in vis if POS[s] in v]
        assert False in flags and flags[-1] is True
        for _, raw in col.on(f"{BASE[s]}/connection"):
            val[(s, "connection")].validate(json.loads(raw))
    # 3.0 visualization refers to the state it follows
    state_ids = {m["headerId"] for m in states("fl-08")} | {0}
    v3 = col.json_on(f"{BASE['fl-08']}/visualization")
    assert all(v["referenceStateHeaderId"] in state_ids for v in v3)
    assert max(v["referenceStateHeaderId"] for v in v3) > 0
    assert "referenceStateHeaderId" not in col.json_on(f"{BASE['fl-07']}/visualization")[0]


async def _retained(broker: Broker, topic: str, state: str, timeout: float = 10.0) -> bytes:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = await mqtt_helpers.retained(broker.port, topic, timeout=0.5)
        if got is not None and json.loads(got).get("connectionState") == state:
            return got
        await asyncio.sleep(0.05)
    raise AssertionError(f"no retained {state} on {topic}")


async def test_status_and_connection_wills_each_get_a_connection(broker: Broker) -> None:
    bus = PoseBus()
    settings = MqttSettings(url=broker.url, publish={"connection": True})
    bridge = MqttBridge(settings, bus, SENSORS)
    task = asyncio.create_task(bridge.run())
    try:
        for s in SENSORS:
            await wait_retained(broker.port, f"roompose/{s}/status", b"online")
            await _retained(broker, f"{BASE[s]}/connection", "ONLINE")
        # 4 wills: the primary carries one, three holders the rest
        assert len(bridge.status()["will_holders_connected"]) == 3
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    for s in SENSORS:
        await wait_retained(broker.port, f"roompose/{s}/status", b"offline", timeout=3)
        await _retained(broker, f"{BASE[s]}/connection", "OFFLINE", timeout=3)


async def test_state_request_and_clear_instant_actions(broker: Broker, shared_dir) -> None:
    import aiomqtt

    from roompose.mqtt.payloads import InitPosition

    validator = jsonschema.Draft202012Validator(
        json.loads((shared_dir / "vda5050/3.0/state.schema").read_text())
    )
    inits: list[InitPosition] = []

    async def on_init(sensor: str, init: InitPosition) -> None:
        inits.append(init)

    settings = MqttSettings(url=broker.url, state_max_hz=0.1, publish={"state": True})
    bridge = MqttBridge(settings, PoseBus(), {"fl-08": SENSORS["fl-08"]}, on_init_position=on_init)
    topic = f"{BASE['fl-08']}/state"

    async def send(*actions: tuple[str, str, dict[str, Any]]) -> None:
        msg = {
            "headerId": 1, "timestamp": "2026-12-15T08:00:00.000Z", "version": "3.0.0",
            "manufacturer": "Acme", "serialNumber": "FL-08",
            "actions": [
                {"actionType": k, "actionId": a, "blockingType": "NONE",
                 "actionParameters": [{"key": pk, "value": pv} for pk, pv in p.items()]}
                for k, a, p in actions
            ],
        }
        async with aiomqtt.Client("127.0.0.1", broker.port) as c:
            await c.publish(f"{BASE['fl-08']}/instantActions", json.dumps(msg), qos=1)

    def ids(st: dict[str, Any]) -> dict[str, str]:
        return {a["actionId"]: a["actionStatus"] for a in st["instantActionStates"]}

    async with Collector(broker.port, [topic]) as col:
        task = asyncio.create_task(bridge.run())
        try:
            await col.wait_for(lambda: bridge.status()["connected"])
            await send(
                ("initializePosition", "i1", {"x": 1.0, "y": 2.0, "theta": 0.0, "mapId": "m"}),
                ("downloadMap", "bad", {"mapId": "m", "mapVersion": "one"}),
            )
            await col.wait_for(lambda: any(ids(m) == {"i1": "FINISHED", "bad": "FAILED"}
                                           for m in col.json_on(topic)))
            n = len(col.json_on(topic))
            await send(("stateRequest", "s1", {}))
            await col.wait_for(lambda: any("s1" in ids(m) for m in col.json_on(topic)[n:]))
            await send(("clearInstantActions", "c1", {}))
            await col.wait_for(lambda: any("c1" in ids(m) for m in col.json_on(topic)))
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    states = col.json_on(topic)
    for m in states:
        validator.validate(m)
    assert [i.action_id for i in inits] == ["i1"]
    answered = next(m for m in states if "s1" in ids(m))
    assert ids(answered) == {"i1": "FINISHED", "bad": "FAILED", "s1": "FINISHED"}
    # the finished and failed ones are gone; only the clear itself is reported
    assert ids(states[-1]) == {"c1": "FINISHED"}
