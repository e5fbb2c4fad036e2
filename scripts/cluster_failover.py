"""Failover and sharing figures of several ``roompose serve`` instances on one PostgreSQL.

    PYTHONPATH=service python scripts/cluster_failover.py [--kills 10] [--sensors 12]

Three instances, twelve emulated NAV-350s, one throw-away database (the test harness of
tests/test_cluster.py). Measures: failover time after ``kill -9`` (until every sensor of the
victim is ``tracking`` on a survivor), poses lost per failover (the gap in a survivor's
WebSocket stream at the nominal 8 Hz), cross-instance delay (the same pose on the owner's and
a non-owner's WebSocket), and database writes per second per sensor (``pg_stat_user_tables``).
Prints one JSON document; run it with the machine's load noted (``uptime``).
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx
import websockets
from tests.helpers.cluster import Cluster, emulators, get_json, owners, seed_room
from tests.helpers.service import throwaway_pg

PERIOD_S = 0.125


async def wait(pred: Any, timeout: float, interval: float = 0.1) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if await pred():
            return time.monotonic() - t0
        await asyncio.sleep(interval)
    raise TimeoutError


async def owner_map(c: httpx.AsyncClient, cl: Cluster) -> dict[str, str] | None:
    views = []
    for i in cl.live():
        try:
            views.append(await owners(c, i))
        except (httpx.HTTPError, OSError):
            return None
    if not views or any(v != views[0] for v in views) or None in views[0].values():
        return None
    return {s: str(o) for s, o in views[0].items()}


async def tracking(c: httpx.AsyncClient, cl: Cluster, sensors: set[str]) -> bool:
    for i in cl.live():
        try:
            poses = await get_json(c, f"{i.url}/api/v1/poses")
        except (httpx.HTTPError, OSError):
            return False
        if not sensors <= {p["sensor"] for p in poses if p["status"] == "tracking"}:
            return False
    return True


async def stream(url: str, out: list[tuple[float, dict[str, Any]]], stop: asyncio.Event) -> None:
    async with websockets.connect(url.replace("http", "ws") + "/api/v1/ws/poses") as ws:
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            out.append((time.monotonic(), json.loads(raw)))


async def db_writes(db: str) -> int:
    import asyncpg

    conn = await asyncpg.connect(db.replace("postgresql+asyncpg://", "postgresql://"))
    try:
        # Counters are flushed by backends at transaction end; a short sleep lets them land.
        await conn.execute("SELECT pg_stat_force_next_flush()")
        v = await conn.fetchval(
            "SELECT coalesce(sum(n_tup_ins + n_tup_upd + n_tup_del), 0) FROM pg_stat_user_tables"
        )
        return int(v)
    finally:
        await conn.close()


async def main(kills: int, n: int) -> dict[str, Any]:
    names = ["a", "b", "c"]
    result: dict[str, Any] = {"sensors": n, "instances": len(names), "load_start": os.getloadavg()}
    async with throwaway_pg() as db, emulators(n) as emus:
        await seed_room(db)
        sensors = [{"id": f"fl-{k:02d}", "host": "127.0.0.1", "port": e.address[1],
                    "room": "paper"} for k, e in enumerate(emus)]
        ids = {s["id"] for s in sensors}
        with tempfile.TemporaryDirectory() as wd:
            cl = Cluster(db, sensors, Path(wd))
            try:
                for name in names:
                    cl.start(name)
                async with httpx.AsyncClient() as c:
                    async def balanced() -> bool:
                        m = await owner_map(c, cl)
                        return m is not None and sorted(
                            list(m.values()).count(i.name) for i in cl.live()
                        ) == sorted([n // len(names)] * len(names)) and await tracking(c, cl, ids)

                    await wait(balanced, 300)
                    # Cross-instance delay: the same pose on a's and b's stream.
                    got: dict[str, list[tuple[float, dict[str, Any]]]] = {"a": [], "b": []}
                    stop = asyncio.Event()
                    tasks = [asyncio.create_task(stream(cl.instances[k].url, got[k], stop))
                             for k in got]
                    w0 = await db_writes(db)
                    t_w0 = time.monotonic()
                    await asyncio.sleep(10)
                    w1 = await db_writes(db)
                    result["db_writes_per_s_per_sensor"] = round(
                        (w1 - w0) / (time.monotonic() - t_w0) / n, 3)
                    stop.set()
                    await asyncio.gather(*tasks)
                    m = await owner_map(c, cl) or {}
                    first_a = {(x["sensor"], x["seq"], x["stamp"]): t for t, x in got["a"]}
                    delays = sorted(
                        t - first_a[k] for t, x in got["b"]
                        if m.get(x["sensor"]) == "a"
                        and (k := (x["sensor"], x["seq"], x["stamp"])) in first_a
                    )[1:]
                    if delays:
                        result["share_delay_ms"] = {
                            "n": len(delays),
                            "median": round(statistics.median(delays) * 1000, 1),
                            "p95": round(delays[int(0.95 * (len(delays) - 1))] * 1000, 1),
                            "max": round(delays[-1] * 1000, 1),
                        }
                    failovers: list[float] = []
                    lost: list[int] = []
                    for k in range(kills):
                        m = await owner_map(c, cl) or {}
                        victim = names[k % len(names)]
                        theirs = {s for s, o in m.items() if o == victim}
                        survivor = next(i for i in cl.live() if i.name != victim)
                        seen: list[tuple[float, dict[str, Any]]] = []
                        stop = asyncio.Event()
                        task = asyncio.create_task(stream(survivor.url, seen, stop))
                        await asyncio.sleep(1.0)
                        cl.kill(victim)
                        t_kill = time.monotonic()

                        async def moved(victim: str = victim, theirs: set[str] = theirs) -> bool:
                            mm = await owner_map(c, cl)
                            return (mm is not None and all(mm[s] != victim for s in theirs)
                                    and await tracking(c, cl, theirs))

                        failovers.append(await wait(moved, 60))
                        await asyncio.sleep(1.0)
                        stop.set()
                        await task
                        for s in theirs:
                            ts = [t for t, x in seen if x["sensor"] == s and x["status"] != "stale"]
                            gap = max((b - a for a, b in itertools.pairwise(ts)
                                       if b > t_kill - 1), default=0.0)
                            lost.append(max(0, round(gap / PERIOD_S) - 1))
                        print(f"kill {k + 1}: {victim} ({len(theirs)} sensors) moved in "
                              f"{failovers[-1]:.2f} s", file=sys.stderr, flush=True)
                        cl.start(victim)
                        await wait(balanced, 300)
                    if failovers:
                        result["failover_s"] = {
                            "kills": len(failovers),
                            "median": round(statistics.median(failovers), 2),
                            "worst": round(max(failovers), 2),
                            "all": [round(f, 2) for f in failovers],
                        }
                        result["poses_lost_per_sensor_per_failover"] = {
                            "median": statistics.median(lost), "worst": max(lost)}
            finally:
                cl.close()
    result["load_end"] = os.getloadavg()
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--sensors", type=int, default=12)
    a = ap.parse_args()
    print(json.dumps(asyncio.run(main(a.kills, a.sensors)), indent=2))
