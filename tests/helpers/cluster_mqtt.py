"""Who published what about which sensor, read from a private mosquitto's own log, and the
VDA 5050 ``connection`` states a subscriber saw: the MQTT checks of the cluster test.

Each instance has its own client id (``roompose-{name}``, its will holders that id plus
``-wN``), so the broker's log (``log_type all``) names the publisher of every message and the
check needs nothing from roompose itself.
"""

from __future__ import annotations

import asyncio
import json
import re
from pathlib import Path
from typing import Any

from tests.helpers.mqtt import Broker, Collector, retained
from tests.helpers.service import wait_for

#: How long the owners must stay steady for one "only the owner publishes" window.
WINDOW_S = 3.0
PUBLISH = re.compile(r"Received PUBLISH from (\S+) \(d\d, q\d, r(\d), m\d+, '([^']+)'")
#: What the collector subscribes to: the VDA 5050 ``connection`` topic of every sensor
#: (``{interface}/{major}/{manufacturer}/{serial}/connection``). Only these are read from it;
#: everything else is judged from the broker's log, so the test's own event loop (which also
#: runs the emulators) is not made to parse every pose of twelve sensors.
CONNECTION_TOPICS = "+/+/+/+/connection"


def sensor_of(topic: str) -> str | None:
    """``roompose/{sensor}/…`` or ``{interface}/{major}/{manufacturer}/{serial}/…`` (the
    serial number defaults to the sensor id)."""
    parts = topic.split("/")
    if parts[0] == "roompose":
        return parts[1] if len(parts) > 2 else None
    return parts[3] if len(parts) > 4 else None


def instance_of(client_id: str) -> str:
    """``roompose-a`` and its will holders ``roompose-a-w3`` → ``a``."""
    return client_id.split("-")[1]


def publishes(log: Path, start: int, end: int | None = None) -> list[tuple[str, str, str]]:
    """(instance, sensor, topic) of every PUBLISH the broker logged between two offsets."""
    data = log.read_bytes()[start:end].decode(errors="replace")
    out = []
    for m in PUBLISH.finditer(data):
        sensor = sensor_of(m.group(3))
        if m.group(1).startswith("roompose-") and sensor is not None:
            out.append((instance_of(m.group(1)), sensor, m.group(3)))
    return out


def not_by_owner(pubs: list[tuple[str, str, str]], owner: dict[str, str]) -> list[Any]:
    return [p for p in pubs if owner.get(p[1]) != p[0]]


def connection_states(col: Collector, sensor: str, since: float) -> list[tuple[float, str]]:
    return [(t, json.loads(p)["connectionState"]) for t, tp, p, _ in col.messages
            if t >= since and tp.endswith(f"/{sensor}/connection")]


def last_state(col: Collector, sensor: str) -> str | None:
    st = connection_states(col, sensor, 0.0)
    return st[-1][1] if st else None


async def steady_window(broker: Broker, owner: dict[str, str]) -> None:
    """For ``WINDOW_S`` with the owners steady: every sensor published, each only by its
    owner."""
    start = broker.log.stat().st_size
    await asyncio.sleep(WINDOW_S)
    pubs = publishes(broker.log, start)
    assert not_by_owner(pubs, owner) == [], not_by_owner(pubs, owner)[:5]
    assert {p[1] for p in pubs if p[2].endswith("/visualization")} == set(owner), pubs[-5:]


async def retained_online(broker: Broker, col: Collector, sensor: str) -> None:
    """The retained ``connection`` message of ``sensor`` (what a fleet manager connecting now
    reads) says ``ONLINE``."""
    topic = next(tp for _, tp, _, _ in col.messages if tp.endswith(f"/{sensor}/connection"))
    raw = await retained(broker.port, topic)
    assert raw is not None and json.loads(raw)["connectionState"] == "ONLINE", (sensor, raw)


async def online_after(col: Collector, broker: Broker, sensors: set[str], since: float,
                       down: str, timeout: float) -> dict[str, float]:
    """For each sensor: its connection went ``down`` then ``ONLINE`` after ``since`` and the
    retained message is ``ONLINE``; returns the seconds between the two (the collector's
    clock)."""
    gaps: dict[str, float] = {}
    for s in sorted(sensors):
        async def back(s: str = s) -> bool:
            st = connection_states(col, s, since)
            downs = [t for t, x in st if x == down]
            return bool(downs) and any(x == "ONLINE" and t >= downs[0] for t, x in st)

        await wait_for(back, timeout=timeout, interval=0.1)
        st = connection_states(col, s, since)
        t_down = next(t for t, x in st if x == down)
        gaps[s] = next(t for t, x in st if x == "ONLINE" and t >= t_down) - t_down
        await retained_online(broker, col, s)
    return gaps
