"""MQTT with several instances: two (then three) real ``roompose serve`` processes on one
throw-away PostgreSQL database and one private mosquitto, four emulated NAV-350s.

Who published what is read from the broker's own log (each instance has its own client id,
its will holders that id plus ``-wN``), so the check needs nothing from roompose itself:
every message about a sensor comes from the instance that owns it, while the owners are
steady, after a graceful hand-over (a joining instance) and after a crash (``kill -9``).
The retained ``connection`` topic of each sensor says ``ONLINE`` again after each move: a
hand-over shows ``OFFLINE`` (from the old owner) then ``ONLINE`` (from the new), a crash the
broker's ``CONNECTIONBROKEN`` will then ``ONLINE``, and a frozen owner's late will is answered
by the new owner's ``ONLINE``.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from tests.helpers.cluster import Cluster, emulators, seed_room
from tests.helpers.mqtt import Broker, Collector, retained
from tests.helpers.service import require_pg, throwaway_pg, wait_for
from tests.test_cluster import LAST_SEEN, all_tracking, consistent_owners

from roompose.cluster.placement import place

pytestmark = pytest.mark.slow

N = 4
START_S = 150.0  # hang bounds on a loaded machine, not timings
MOVE_S = 60.0
WINDOW_S = 3.0
PUBLISH = re.compile(r"Received PUBLISH from (\S+) \(d\d, q\d, r(\d), m\d+, '([^']+)'")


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


LAST: dict[str, Any] = {}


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


async def settle(client: httpx.AsyncClient, cl: Cluster) -> dict[str, str]:
    """The owners once every live instance agrees on them, they are the placement's for the
    live instances (bounded-load hashing: with 4 sensors over a, b, c it is 0 / 2 / 2; the
    same counts alone would also match the moment before a joining instance takes its
    share), and every sensor tracks everywhere."""
    ids = [f"fl-{k:02d}" for k in range(N)]
    want = place(ids, [i.name for i in cl.live()])

    async def ok() -> dict[str, str] | None:
        cl.check_alive()
        m = await consistent_owners(client, cl)
        if m != want:
            LAST["owners"] = m
            return None
        return m if await all_tracking(client, cl, set(ids)) else None

    found: dict[str, str] = await wait_for(ok, timeout=START_S, interval=0.25)
    return found


async def online_after(col: Collector, broker: Broker, sensors: set[str], since: float,
                       down: str) -> dict[str, float]:
    """For each sensor: its connection went ``down`` then ``ONLINE`` after ``since`` and the
    retained message is ``ONLINE``; returns the seconds between the two (the collector's
    clock)."""
    gaps: dict[str, float] = {}
    for s in sorted(sensors):
        async def back(s: str = s) -> bool:
            st = connection_states(col, s, since)
            downs = [t for t, x in st if x == down]
            return bool(downs) and any(x == "ONLINE" and t >= downs[0] for t, x in st)

        await wait_for(back, timeout=MOVE_S, interval=0.1)
        st = connection_states(col, s, since)
        t_down = next(t for t, x in st if x == down)
        gaps[s] = next(t for t, x in st if x == "ONLINE" and t >= t_down) - t_down
        topic = next(tp for _, tp, _, _ in col.messages if tp.endswith(f"/{s}/connection"))
        raw = await retained(broker.port, topic)
        assert raw is not None and json.loads(raw)["connectionState"] == "ONLINE", raw
    return gaps


async def test_only_the_owner_publishes_a_sensor_and_its_connection_follows(
    tmp_path: Path,
) -> None:
    require_pg()
    broker = Broker(tmp_path)
    with broker.conf.open("a") as f:
        f.write("log_type all\n")  # every PUBLISH with its client id
    broker.start()
    cl: Cluster | None = None
    try:
        async with throwaway_pg() as db, emulators(N) as emus:
            await seed_room(db)
            sensors = [{"id": f"fl-{k:02d}", "host": "127.0.0.1", "port": e.address[1],
                        "room": "paper"} for k, e in enumerate(emus)]
            mqtt = {"url": broker.url, "keepalive": 5,
                    "publish": {"state": True, "connection": True}}
            cl = Cluster(db, sensors, tmp_path, extra={"mqtt": mqtt})
            await run_phases(cl, broker)
    except BaseException:
        if cl is not None:
            print(cl.logs())
        print("last owners seen:", LAST, "statuses:", LAST_SEEN)
        raise
    finally:
        if cl is not None:
            cl.close()
        broker.kill()


async def run_phases(cl: Cluster, broker: Broker) -> None:
    async with httpx.AsyncClient() as client, Collector(broker.port, ["#"]) as col:
        for name in ("a", "b"):
            cl.start(name)
        owner = await settle(client, cl)
        await steady_window(broker, owner)
        for s in owner:  # the owner's holder said ONLINE when it took the sensor
            await wait_for(lambda s=s: last_state(col, s) == "ONLINE", timeout=MOVE_S)

        # A third instance joins: sensors are handed over (a → b, a → c, b → c), each old
        # owner saying OFFLINE before the new one says ONLINE.
        t_join = time.monotonic()
        offset = broker.log.stat().st_size
        cl.start("c")
        after = await settle(client, cl)
        moved = {s for s, o in after.items() if o != owner[s]}
        assert moved and "c" in after.values(), (owner, after)
        gaps = await online_after(col, broker, moved, t_join, "OFFLINE")
        print(f"\nhand-over OFFLINE → ONLINE: {gaps}")
        handed = [p for p in publishes(broker.log, offset) if p[1] in moved
                  and p[2].endswith("/connection")]
        for s in moved:  # the old owner's OFFLINE and the new one's ONLINE, nobody else's
            assert {p[0] for p in handed if p[1] == s} == {owner[s], after[s]}, handed
        await steady_window(broker, after)

        # kill -9 of c: the broker says CONNECTIONBROKEN (c's wills), the new owners ONLINE.
        victims = {s for s, o in after.items() if o == "c"}
        t_kill = time.monotonic()
        cl.kill("c")
        final = await settle(client, cl)
        gaps = await online_after(col, broker, victims, t_kill, "CONNECTIONBROKEN")
        print(f"crash CONNECTIONBROKEN → ONLINE: {gaps}")
        await steady_window(broker, final)
        await frozen_owner(client, cl, broker, col, final)


async def frozen_owner(client: httpx.AsyncClient, cl: Cluster, broker: Broker,
                       col: Collector, owner: dict[str, str]) -> None:
    """SIGSTOP of b past the lease and the broker's keepalive (5 s, so 7.5 s): its sensors
    move to a, which says ONLINE; then the broker fires b's wills over it. a's holders answer
    with ONLINE again, before b wakes. After SIGCONT b takes its share back; the owners alone
    publish."""
    theirs = {s for s, o in owner.items() if o == "b"}
    t_stop = time.monotonic()
    cl.stop("b")
    for s in sorted(theirs):
        async def answered(s: str = s) -> bool:
            st = connection_states(col, s, t_stop)
            broken = [t for t, x in st if x == "CONNECTIONBROKEN"]
            return bool(broken) and any(x == "ONLINE" and t > broken[-1] for t, x in st)

        # b's will comes once the broker gives up on it (about 7.5 s); ONLINE follows it
        await wait_for(answered, timeout=MOVE_S, interval=0.1)
        st = connection_states(col, s, t_stop)
        broken = [t for t, x in st if x == "CONNECTIONBROKEN"]
        online = [t for t, x in st if x == "ONLINE"]
        late = online[0] < broken[-1]  # the will came after a's ONLINE: answered
        print(f"{s}: will {broken[-1] - t_stop:.1f} s after SIGSTOP, "
              f"{'after' if late else 'before'} the new owner's ONLINE")
        raw = await retained(broker.port, f"uagv/v2/roompose/{s}/connection")
        assert raw is not None and json.loads(raw)["connectionState"] == "ONLINE", raw
    assert cl.instances["b"].stopped  # all of it said while b was still frozen
    cl.cont("b")
    final = await settle(client, cl)
    assert final == owner
    for s in sorted(theirs):
        await wait_for(lambda s=s: last_state(col, s) == "ONLINE", timeout=MOVE_S)
    await steady_window(broker, final)
