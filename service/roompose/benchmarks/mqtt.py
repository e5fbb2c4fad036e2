"""MQTT benchmark: broker-side throughput of the bridge for 32 sensors at 8 Hz.

A private mosquitto on a free loopback port; the real :class:`MqttBridge` fed through a real
:class:`PoseBus` with 32 sensors × 8 Hz of pose messages (visualization + roompose pose topic
each, 512 messages/s offered); a separate subscriber client counts what the broker delivers
and measures bus publish → subscriber receive latency. Subscriber and bridge share one event
loop (one core), so the latency includes their contention — a pessimistic figure.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from roompose.mqtt.bridge import MqttBridge
    from roompose.poses import PoseBus

SENSORS = 32
RATE_HZ = 8.0
#: ticks before measuring starts (connection warm-up, first allocations)
WARMUP_TICKS = 4


def find_mosquitto() -> str | None:
    """The broker binary on PATH or in the sbin folders Debian installs it to."""
    found = shutil.which("mosquitto")
    if found:
        return found
    for cand in ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto"):
        if os.access(cand, os.X_OK):
            return cand
    return None


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_broker(binary: str, workdir: Path) -> tuple[subprocess.Popen[bytes], int]:
    port = _free_port()
    conf = workdir / "mosquitto.conf"
    lines = [f"listener {port} 127.0.0.1", "allow_anonymous true", "persistence false"]
    if os.geteuid() == 0:
        lines.append("user root")
    conf.write_text("\n".join(lines) + "\n")
    proc = subprocess.Popen(
        [binary, "-c", str(conf)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        stdin=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return proc, port
        except OSError:
            time.sleep(0.02)
    proc.kill()
    raise RuntimeError("mosquitto did not start")


@dataclass
class _Receipts:
    """The measured ticks' messages: when each was published, and what the subscriber got."""

    sent_at: dict[tuple[str, str], float] = field(default_factory=dict)  # (sensor, stamp) -> monotonic
    latencies: list[float] = field(default_factory=list)  # s, publish -> receive
    received: dict[str, int] = field(default_factory=lambda: {"visualization": 0, "pose": 0})


async def _run(port: int, seconds: float) -> dict[str, Any]:
    from roompose.mqtt.bridge import MqttBridge
    from roompose.mqtt.config import MqttSettings, Vda5050Identity
    from roompose.poses import PoseBus

    sensors = [f"s{i:02d}" for i in range(SENSORS)]
    serial_of = {s: f"SN-{s}" for s in sensors}
    bus = PoseBus()
    bridge = MqttBridge(
        MqttSettings(url=f"mqtt://127.0.0.1:{port}", queue_size=4096),
        bus,
        {s: Vda5050Identity(manufacturer="bench", serial_number=serial_of[s]) for s in sensors},
    )
    receipts = _Receipts()
    ready = asyncio.Event()
    bridge_task = asyncio.create_task(bridge.run())
    sub_task = asyncio.create_task(
        _subscribe(port, {v: k for k, v in serial_of.items()}, receipts, ready))
    await asyncio.wait_for(ready.wait(), 10)
    while not bridge.status()["connected"]:
        await asyncio.sleep(0.01)
    offered, elapsed_offer, published0, dropped0 = await _offer(bus, bridge, sensors, seconds, receipts)
    await asyncio.sleep(0.5)  # let the tail arrive
    st = bridge.status()
    for t in (bridge_task, sub_task):
        t.cancel()
    await asyncio.gather(bridge_task, sub_task, return_exceptions=True)
    lat = np.asarray(receipts.latencies) * 1e3
    delivered = receipts.received["visualization"] + receipts.received["pose"]
    return {
        "sensors": SENSORS,
        "rate_hz": RATE_HZ,
        "seconds": round(elapsed_offer, 3),
        "offered_msgs": offered,
        "offered_msgs_per_s": round(offered / elapsed_offer, 1),
        "delivered_msgs": delivered,
        "delivered_msgs_per_s": round(delivered / elapsed_offer, 1),
        "delivered_ratio": round(delivered / offered, 4) if offered else 0.0,
        "published_by_bridge": st["published"] - published0,
        "dropped": st["dropped"] - dropped0,
        "latency_ms_p50": round(float(np.percentile(lat, 50)), 3) if lat.size else None,
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 3) if lat.size else None,
        "latency_ms_max": round(float(lat.max()), 3) if lat.size else None,
        # other load on the machine inflates the latency tail; keep it next to the figures
        "loadavg_1m": round(os.getloadavg()[0], 2),
    }


async def _subscribe(port: int, sensor_of: dict[str, str], receipts: _Receipts,
                     ready: asyncio.Event) -> None:
    """The separate subscriber: counts the measured messages the broker delivers and their
    latency; ``sensor_of`` maps a VDA 5050 serial number back to its sensor."""
    import aiomqtt

    async with aiomqtt.Client("127.0.0.1", port, max_queued_incoming_messages=0) as c:
        await c.subscribe("uagv/v2/bench/+/visualization")
        await c.subscribe("roompose/+/pose")
        ready.set()
        async for m in c.messages:
            now = time.monotonic()
            body = json.loads(bytes(m.payload))
            vis = str(m.topic).endswith("/visualization")
            if vis:
                key = (sensor_of.get(body.get("serialNumber"), ""), body.get("timestamp"))
            else:
                key = (body.get("sensor"), body.get("stamp"))
            t0 = receipts.sent_at.get(key)
            if t0 is not None:  # only messages of the measured ticks count
                receipts.received["visualization" if vis else "pose"] += 1
                receipts.latencies.append(now - t0)


async def _offer(bus: PoseBus, bridge: MqttBridge, sensors: list[str], seconds: float,
                 receipts: _Receipts) -> tuple[int, float, int, int]:
    """Publish every sensor's poses at ``RATE_HZ`` for ``seconds`` after the warm-up; returns
    the messages offered, the measured seconds and the bridge's published / dropped counters
    when measuring began."""
    from roompose.core.types import Pose2D, PoseEstimate
    from roompose.poses import pose_message

    rng = np.random.default_rng(5)
    period = 1.0 / RATE_HZ
    n_ticks = int(seconds * RATE_HZ) + WARMUP_TICKS
    offered = 0
    start = time.monotonic()
    base_wall = time.time()
    for k in range(n_ticks):
        if k == WARMUP_TICKS:
            measured_from = time.monotonic()
            published0 = bridge.status()["published"]
            dropped0 = bridge.status()["dropped"]
        for i, s in enumerate(sensors):
            # stagger sensors over the period, as real sensors are not phase-locked
            target = start + k * period + i * period / SENSORS
            delay = target - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            xy = rng.uniform(-5, 5, 2)
            est = PoseEstimate(
                Pose2D(float(xy[0]), float(xy[1]), float(rng.uniform(-3, 3))),
                np.eye(3) * 1e-4,
                "tracking",
                quality=0.9,
                stamp_ms=k * 125,
            )
            msg = pose_message(
                est, sensor=s, seq=k, stamp=base_wall + k * period + i * 1e-3, room_id="bench@1"
            )
            if k >= WARMUP_TICKS:
                receipts.sent_at[(s, msg.stamp)] = time.monotonic()
                offered += 2
            bus.publish(msg)
    return offered, time.monotonic() - measured_from, published0, dropped0


def run(quick: bool = False) -> dict[str, Any]:
    binary = find_mosquitto()
    if binary is None:
        return {"error": "mosquitto not found (apt-get install mosquitto)"}
    with tempfile.TemporaryDirectory(prefix="roompose-mqtt-bench-") as tmp:
        proc, port = _start_broker(binary, Path(tmp))
        try:
            return asyncio.run(_run(port, 2.0 if quick else 20.0))
        finally:
            proc.kill()
            proc.wait(timeout=5)


def table(result: dict[str, Any]) -> str:
    if "error" in result:
        return f"mqtt: {result['error']}"
    r = result
    rows = [
        ("sensors x rate", f"{r['sensors']} x {r['rate_hz']:g} Hz for {r['seconds']} s"),
        ("offered (vis + pose)", f"{r['offered_msgs_per_s']} msg/s ({r['offered_msgs']})"),
        ("delivered to subscriber", f"{r['delivered_msgs_per_s']} msg/s ({r['delivered_msgs']})"),
        ("delivered ratio", f"{r['delivered_ratio']:.4f}"),
        ("dropped in bridge", str(r["dropped"])),
        ("bus -> subscriber p50", f"{r['latency_ms_p50']} ms"),
        ("bus -> subscriber p99", f"{r['latency_ms_p99']} ms"),
        ("bus -> subscriber max", f"{r['latency_ms_max']} ms"),
        ("load average (1 min)", str(r.get("loadavg_1m"))),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(["mqtt (private mosquitto, loopback)"] + [f"  {k:<{w}}  {v}" for k, v in rows])


if __name__ == "__main__":
    import sys

    print(table(run(quick="--quick" in sys.argv)))
