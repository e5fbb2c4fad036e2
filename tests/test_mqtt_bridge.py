"""The MQTT bridge against a real, private mosquitto broker."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from typing import Any

import aiomqtt
import jsonschema
import numpy as np
import pytest
from tests.conftest import free_port
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker, Collector, hard_kill, spawn_bridge, wait_retained

from roompose.core.types import Pose2D, PoseEstimate
from roompose.mqtt import bridge as bridge_module
from roompose.mqtt.bridge import MqttBridge
from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.mqtt.payloads import InitPosition
from roompose.poses import PoseBus, PoseMessage, pose_message

broker = mqtt_helpers.broker
auth_broker = mqtt_helpers.auth_broker
tls_broker = mqtt_helpers.tls_broker

VIS = "uagv/v2/Acme/FL-07/visualization"
ACTIONS = "uagv/v2/Acme/FL-07/instantActions"
IDENT = {"fl-07": Vda5050Identity(manufacturer="Acme", serial_number="FL-07")}


def _schema(shared_dir, name: str) -> jsonschema.Draft202012Validator:
    doc = json.loads((shared_dir / "vda5050/2.1.0" / f"{name}.schema").read_text())
    return jsonschema.Draft202012Validator(doc)


class Producer:
    """Stands in for the pipeline: publishes a pose per sensor every period onto the bus."""

    def __init__(self, bus: PoseBus, sensors: list[str], period: float = 0.125, seed: int = 1):
        self.bus = bus
        self.sensors = sensors
        self.period = period
        self.rng = np.random.default_rng(seed)
        self.sent: dict[str, list[dict[str, Any]]] = {s: [] for s in sensors}
        self.seq = 0

    def one(self) -> None:
        for s in self.sensors:
            a = self.rng.normal(size=(3, 3)) * 0.02
            est = PoseEstimate(
                Pose2D(*self.rng.uniform(-5, 5, 2), self.rng.uniform(-3.1, 3.1)),
                a @ a.T,
                "tracking",
                quality=float(self.rng.uniform(0.5, 1)),
                stamp_ms=self.seq * 125,
            )
            msg = pose_message(est, sensor=s, seq=self.seq, stamp=time.time(), room_id="hall-a@1")
            self.bus.publish(msg)
            self.sent[s].append(msg.to_json())
        self.seq += 1

    async def run(self, n: int) -> None:
        start = time.monotonic()
        for i in range(n):
            self.one()
            await asyncio.sleep(max(0.0, start + (i + 1) * self.period - time.monotonic()))


async def _bridge(
    settings: MqttSettings, bus: PoseBus, **kw: Any
) -> tuple[MqttBridge, asyncio.Task]:
    bridge = MqttBridge(settings, bus, kw.pop("sensors", IDENT), **kw)
    task = asyncio.create_task(bridge.run())
    deadline = time.monotonic() + 10
    while not bridge.status()["connected"]:
        assert time.monotonic() < deadline, bridge.status()
        await asyncio.sleep(0.02)
    return bridge, task


async def _stop(task: asyncio.Task) -> None:
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)


async def test_visualization_every_pose_valid_and_matching(broker: Broker, shared_dir) -> None:
    validator = _schema(shared_dir, "visualization")
    bus = PoseBus()
    bridge, task = await _bridge(MqttSettings(url=broker.url), bus)
    try:
        async with Collector(broker.port, ["uagv/#", "roompose/#"]) as col:
            prod = Producer(bus, ["fl-07"])
            await prod.run(24)  # 3 s at 8 Hz
            await col.wait_for(
                lambda: len(col.on(VIS)) >= 24 and len(col.on("roompose/fl-07/pose")) >= 24
            )
        vis = col.json_on(VIS)
        poses = col.json_on("roompose/fl-07/pose")
    finally:
        await _stop(task)
    # every pose produced at the sensor rate arrived once, in order, at the same rate
    assert len(vis) == 24 and bridge.status()["dropped"] == 0
    assert [v["headerId"] for v in vis] == list(range(vis[0]["headerId"], vis[0]["headerId"] + 24))
    for v, sent in zip(vis, prod.sent["fl-07"], strict=True):
        validator.validate(v)
        p = v["agvPosition"]
        assert (p["x"], p["y"]) == (sent["x"], sent["y"])
        assert math.isclose(p["theta"], sent["theta"], abs_tol=1e-12)
        assert p["mapId"] == "hall-a@1" and p["positionInitialized"] is True
        assert v["timestamp"] == sent["stamp"]
    assert poses == prod.sent["fl-07"]  # the roompose topic carries the pose message as is


async def test_visualization_max_rate(broker: Broker) -> None:
    bus = PoseBus()
    bridge, task = await _bridge(MqttSettings(url=broker.url, visualization_max_hz=2.0), bus)
    try:
        async with Collector(broker.port, [VIS, "roompose/fl-07/pose"]) as col:
            prod = Producer(bus, ["fl-07"], period=0.02)  # device stamps stay 125 ms apart
            await prod.run(16)
            await col.wait_for(lambda: len(col.on("roompose/fl-07/pose")) >= 16)
            await asyncio.sleep(0.2)
    finally:
        await _stop(task)
    vis = col.json_on(VIS)
    # 2 s of poses at 8 Hz (device stamps 125 ms apart), limited to 2 Hz: every 4th passes
    sent = prod.sent["fl-07"]
    assert [v["timestamp"] for v in vis] == [sent[i]["stamp"] for i in (0, 4, 8, 12)]
    assert bridge.status()["throttled"] == 12


async def test_init_position_reaches_the_callback(broker: Broker, shared_dir) -> None:
    got: list[tuple[str, InitPosition]] = []

    async def on_init(sensor: str, init: InitPosition) -> None:
        if init.map_id == "nowhere":
            raise LookupError("no stored room 'nowhere'")
        got.append((sensor, init))

    bus = PoseBus()
    settings = MqttSettings(url=broker.url, publish={"state": True}, state_max_hz=50)
    bridge, task = await _bridge(settings, bus, on_init_position=on_init)
    state_topic = "uagv/v2/Acme/FL-07/state"
    try:
        async with (
            Collector(broker.port, [state_topic]) as col,
            aiomqtt.Client("127.0.0.1", broker.port) as ctl,
        ):
            base = {
                "timestamp": "2026-12-13T08:00:00.00Z",
                "version": "2.1.0",
                "manufacturer": "Acme",
                "serialNumber": "FL-07",
            }
            await ctl.publish(ACTIONS, b"{broken", qos=1)
            await ctl.publish(
                ACTIONS,
                json.dumps(
                    {
                        **base,
                        "headerId": 1,
                        "actions": [
                            {"actionType": "startPause", "actionId": "p", "blockingType": "HARD"},
                            {
                                "actionType": "initPosition",
                                "actionId": "a1",
                                "blockingType": "HARD",
                                "actionParameters": [
                                    {"key": "x", "value": "2.5"},
                                    {"key": "y", "value": "-1.25"},
                                    {"key": "theta", "value": "1.5"},
                                    {"key": "mapId", "value": "hall-b"},
                                    {"key": "lastNodeId", "value": "n4"},
                                ],
                            },
                            {
                                "actionType": "initPosition",
                                "actionId": "a2",
                                "blockingType": "HARD",
                                "actionParameters": [
                                    {"key": "x", "value": 0},
                                    {"key": "y", "value": 0},
                                    {"key": "theta", "value": 0},
                                    {"key": "mapId", "value": "nowhere"},
                                ],
                            },
                        ],
                    }
                ),
                qos=1,
            )
            await col.wait_for(lambda: bridge.status()["init_failures"] == 1 and len(got) == 1)
            await asyncio.sleep(0.05)
            Producer(bus, ["fl-07"]).one()

            def finished() -> bool:
                states = col.json_on(state_topic)
                return (
                    bool(states)
                    and "agvPosition" in states[-1]
                    and {a["actionId"] for a in states[-1]["actionStates"]} == {"a1", "a2"}
                )

            await col.wait_for(finished)
            states = col.json_on(state_topic)
    finally:
        await _stop(task)
    assert got == [("fl-07", InitPosition(2.5, -1.25, 1.5, "hall-b", "n4", "a1"))]
    st = bridge.status()
    assert st["malformed"] == 1 and st["init_positions"] == 2
    validator = _schema(shared_dir, "state")
    for s in states:
        validator.validate(s)
    last = states[-1]
    assert {a["actionId"]: a["actionStatus"] for a in last["actionStates"]} == {
        "a1": "FINISHED",
        "a2": "FAILED",
    }
    assert last["lastNodeId"] == "n4" and "agvPosition" in last


async def test_broker_restart_mid_stream(broker: Broker) -> None:
    bus = PoseBus()
    bridge, task = await _bridge(MqttSettings(url=broker.url), bus)
    prod = Producer(bus, ["fl-07"])
    rest_view: list[int] = []  # another bus consumer, like the REST history

    async def other_consumer() -> None:
        with bus.subscribe() as sub:
            async for m in sub:
                rest_view.append(m.seq)

    other = asyncio.create_task(other_consumer())
    feeding = asyncio.create_task(prod.run(10_000))
    try:
        async with Collector(broker.port, [VIS]) as col:
            await col.wait_for(lambda: len(col.on(VIS)) >= 8)
            seq_at_kill = prod.seq
            broker.kill()
            await asyncio.sleep(1.0)
            # the pipeline kept going while the broker was away (8 expected at 8 Hz)
            assert prod.seq - seq_at_kill >= 4
            broker.start()
            restarted = time.monotonic()
            n_before = len(col.on(VIS))
            # the collector reconnects by itself; the bridge must publish again within 5 s
            await col.wait_for(lambda: len(col.on(VIS)) >= n_before + 8, timeout=8)
            first_after = col.on(VIS)[n_before][0]
    finally:
        feeding.cancel()
        other.cancel()
        await _stop(task)
    assert first_after - restarted < 5.0
    assert bridge.status()["reconnects"] >= 1
    # every pose reached the other consumer, outage included: nothing waited for the network
    assert rest_view == list(range(rest_view[0], prod.seq))
    assert rest_view[0] <= seq_at_kill


async def test_status_online_will_offline_on_hard_kill(broker: Broker) -> None:
    sensors = {"fl-07": "FL-07", "fl-08": "FL-08"}
    proc = spawn_bridge(broker.url, sensors)
    try:
        for s in sensors:
            await wait_retained(broker.port, f"roompose/{s}/status", b"online")
        hard_kill(proc)
        # the broker fires every connection's will when the process dies
        for s in sensors:
            await wait_retained(broker.port, f"roompose/{s}/status", b"offline")
        proc = spawn_bridge(broker.url, sensors)
        for s in sensors:
            await wait_retained(broker.port, f"roompose/{s}/status", b"online")
    finally:
        hard_kill(proc)


async def test_clean_shutdown_says_offline(broker: Broker) -> None:
    bus = PoseBus()
    _, task = await _bridge(MqttSettings(url=broker.url), bus)
    await wait_retained(broker.port, "roompose/fl-07/status", b"online")
    await _stop(task)
    await wait_retained(broker.port, "roompose/fl-07/status", b"offline", timeout=3)


class AckedClient:
    """Stands in for an aiomqtt client: a publish waits for the broker's acknowledgement with
    ``asyncio.wait_for``, as aiomqtt's does."""

    def __init__(self) -> None:
        self.acks: list[asyncio.Future[None]] = []
        self.waiting = asyncio.Event()

    async def publish(self, topic: str, payload: Any, qos: int = 0, retain: bool = False,
                      timeout: float | None = None) -> None:
        ack: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self.acks.append(ack)
        self.waiting.set()
        await asyncio.wait_for(ack, 10)


async def test_the_sender_stops_when_cancelled_as_its_publish_is_acknowledged() -> None:
    """Python 3.11's ``asyncio.wait_for`` returns instead of raising when the cancellation comes
    with the result. The sender went back to its outbox for good then, its connection's
    shutdown waited on it, and a cluster instance given SIGTERM never exited."""
    bridge = MqttBridge(MqttSettings(url=f"mqtt://127.0.0.1:{free_port()}"), PoseBus(), IDENT)
    bridge._outbox.put("roompose/fl-07/pose", bridge_module._Out(b"{}"))
    client = AckedClient()
    sender = asyncio.create_task(bridge._send(client))
    await client.waiting.wait()
    client.acks[0].set_result(None)  # the ack and the cancellation in one loop iteration
    sender.cancel()
    done, _ = await asyncio.wait({sender}, timeout=2)
    assert sender in done, "the sender ran on after its cancellation"
    assert sender.cancelled()


async def test_wrong_credentials(auth_broker: Broker, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="roompose.mqtt")
    bus = PoseBus()
    bad = MqttSettings(url=auth_broker.url, username="agv", password="wrong", reconnect_max_s=0.5)
    bridge = MqttBridge(bad, bus, IDENT)
    task = asyncio.create_task(bridge.run())
    try:
        deadline = time.monotonic() + 10
        while bridge.status()["connect_failures"] < 3:
            assert time.monotonic() < deadline, bridge.status()
            Producer(bus, ["fl-07"]).one()  # poses keep flowing meanwhile
            await asyncio.sleep(0.05)
        st = bridge.status()
        assert st["connected"] is False and not task.done()
        assert "credentials" in st["last_error"]
        lines = [r.getMessage() for r in caplog.records if r.name == "roompose.mqtt"]
        assert any("credentials" in m and auth_broker.url in m for m in lines), lines
        assert all("wrong" not in m for m in lines)  # no password in the log
    finally:
        await _stop(task)
    # the right credentials work on the same broker
    good = MqttSettings(url=auth_broker.url, username="agv", password="right-password")
    bridge, task = await _bridge(good, bus)
    await _stop(task)


async def test_unreachable_broker_retries(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="roompose.mqtt")
    bus = PoseBus()
    url = f"mqtt://127.0.0.1:{free_port()}"
    bridge = MqttBridge(MqttSettings(url=url, reconnect_max_s=0.3), bus, IDENT)
    task = asyncio.create_task(bridge.run())
    try:
        deadline = time.monotonic() + 10
        while bridge.status()["connect_failures"] < 3:
            assert time.monotonic() < deadline, bridge.status()
            Producer(bus, ["fl-07"]).one()
            await asyncio.sleep(0.05)
        st = bridge.status()
        assert st["connected"] is False and not task.done() and st["last_error"]
        assert any(url in r.getMessage() and "retrying" in r.getMessage() for r in caplog.records)
        # bounded: latest value per topic, so two topics of one sensor at most
        assert st["queued"] <= 2 and st["dropped"] > 0
    finally:
        await _stop(task)


async def test_mqtts_with_client_certificate(tls_broker: Broker) -> None:
    f = tls_broker.tls_files
    bus = PoseBus()
    good = MqttSettings(
        url=tls_broker.url, ca_file=f["ca.pem"], cert_file=f["client.pem"], key_file=f["client.key"]
    )
    bridge, task = await _bridge(good, bus)
    got: list[dict] = []
    try:
        tls = aiomqtt.TLSParameters(
            ca_certs=str(f["ca.pem"]), certfile=str(f["client.pem"]), keyfile=str(f["client.key"])
        )
        async with aiomqtt.Client("127.0.0.1", tls_broker.port, tls_params=tls) as sub:
            await sub.subscribe(VIS)
            feeding = asyncio.create_task(Producer(bus, ["fl-07"]).run(80))
            async with asyncio.timeout(10):
                async for m in sub.messages:
                    got.append(json.loads(bytes(m.payload)))  # type: ignore[arg-type]
                    if len(got) >= 3:
                        break
            feeding.cancel()
    finally:
        await _stop(task)
    assert got and got[0]["agvPosition"]["x"] is not None
    # an unknown CA, or no client certificate: the error says which, retries, no crash.
    # Measured (3 runs, same each time): the CA case fails the TLS verification; without a
    # client certificate (TLS 1.3 checks it after the handshake) the CONNACK never comes.
    for bad, why in (
        (good.model_copy(update={"ca_file": f["other_ca.pem"]}),
         "[SSL: CERTIFICATE_VERIFY_FAILED] certificate verify failed"),
        (good.model_copy(update={"cert_file": None, "key_file": None}),
         "broker did not answer"),
    ):
        fast = bad.model_copy(update={"reconnect_max_s": 0.3, "timeout_s": 1.0})
        bridge = MqttBridge(fast, bus, IDENT)
        task = asyncio.create_task(bridge.run())
        try:
            deadline = time.monotonic() + 10
            while bridge.status()["connect_failures"] < 2:
                assert time.monotonic() < deadline, bridge.status()
                await asyncio.sleep(0.05)
            assert str(bridge.status()["last_error"]).startswith(why), bridge.status()
            assert not task.done()
        finally:
            await _stop(task)


async def test_publishers_and_prefixes_follow_the_settings(broker: Broker) -> None:
    settings = MqttSettings(
        url=broker.url,
        roompose_prefix="site7/rp",
        vda5050_interface="fleet",
        publish={"visualization": False, "status": False, "instant_actions": False},
    )
    bus = PoseBus()
    bridge, task = await _bridge(settings, bus)
    try:
        async with Collector(broker.port, ["#"]) as col:
            prod = Producer(bus, ["fl-07"])
            # not from pose_message (NaN not mapped to null): its payload fails and is skipped
            bus.publish(PoseMessage(
                sensor="fl-07", seq=0, stamp="", sensor_ts_ms=0, x=float("nan"), y=0.0,
                theta=0.0, covariance=None, quality=0.0, status="lost", room_id=None,
                matched_ratio=0.0, latency_ms=None,
            ))
            await asyncio.sleep(0.05)  # let the bridge read it before a newer pose replaces it
            await prod.run(8)
            await col.wait_for(lambda: len(col.on("site7/rp/fl-07/pose")) >= 8)
            async with aiomqtt.Client("127.0.0.1", broker.port) as ctl:
                await ctl.publish("fleet/v2/Acme/FL-07/instantActions", b'{"actions": []}', qos=1)
            await asyncio.sleep(0.3)
    finally:
        await _stop(task)
    topics = {tp for _, tp, _, _ in col.messages}
    # only the pose topic (and the controller's own instantActions message) went out
    assert topics == {"site7/rp/fl-07/pose", "fleet/v2/Acme/FL-07/instantActions"}
    assert bridge.status()["received"] == 0  # not subscribed
    assert bridge.status()["payload_errors"] == 1
    assert all(b"NaN" not in p for _, _, p, _ in col.messages)
