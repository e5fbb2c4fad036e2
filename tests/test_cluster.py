"""Three (then four) real ``roompose serve`` processes on one throw-away PostgreSQL database,
twelve emulated NAV-350s: ownership 4/4/4, fencing across SIGSTOP, failover after kill -9,
a joining instance, poses on every instance, never two sessions on one device."""

from __future__ import annotations

import asyncio
import json
import statistics
import time
from typing import Any

import httpx
import pytest
import websockets
from tests.helpers.cluster import (
    LEASE_S,
    Cluster,
    emulators,
    get_json,
    overlaps,
    owners,
    seed_room,
)
from tests.helpers.service import require_pg, throwaway_pg, wait_for

pytestmark = pytest.mark.slow

N = 12
# Generous: these bound a hang on a loaded machine (instances take 10-40 s to start there);
# they time nothing. The speed targets (failover within 5 s, poses shared within 200 ms) are
# measured by `roompose bench --only cluster` (figures in docs/scaling.md), not asserted here.
START_S = 150.0
MOVE_S = 60.0


async def consistent_owners(client: httpx.AsyncClient, cl: Cluster) -> dict[str, str] | None:
    """sensor → owner when every live instance reports the same complete map, else None."""
    views = await asyncio.gather(*(owners(client, i) for i in cl.live()), return_exceptions=True)
    first: dict[str, str | None] | None = None
    for v in views:
        if isinstance(v, BaseException) or any(o is None for o in v.values()):
            return None
        if first is not None and v != first:
            return None
        first = v
    return {s: str(o) for s, o in first.items()} if first else None


def counts(owner_map: dict[str, str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for o in owner_map.values():
        out[o] = out.get(o, 0) + 1
    return out


LAST_SEEN: dict[str, dict[str, str]] = {}


async def all_tracking(client: httpx.AsyncClient, cl: Cluster, sensors: set[str]) -> bool:
    """Every sensor in ``sensors`` tracking (so not stale) on every live instance."""
    cl.check_alive()
    good = True
    for inst in cl.live():
        try:
            poses = await get_json(client, f"{inst.url}/api/v1/poses")
        except (httpx.HTTPError, OSError) as exc:
            LAST_SEEN[inst.name] = {"error": type(exc).__name__}
            good = False
            continue
        LAST_SEEN[inst.name] = {p["sensor"]: p["status"] for p in poses}
        ok = {p["sensor"] for p in poses if p["status"] == "tracking"}
        good = good and sensors <= ok
    return good


async def spread(client: httpx.AsyncClient, cl: Cluster, want: list[int]) -> dict[str, str]:
    async def ok() -> dict[str, str] | None:
        cl.check_alive()
        m = await consistent_owners(client, cl)
        if m is None or sorted(counts(m).values()) != want:
            return None
        if set(counts(m)) != {i.name for i in cl.live()}:
            return None
        return m

    result: dict[str, str] = await wait_for(ok, timeout=START_S, interval=0.25)
    return result


async def ws_arrivals(url: str, seconds: float) -> dict[tuple[str, int, str], float]:
    """(sensor, seq, stamp) → arrival time (monotonic) of every pose streamed for ``seconds``."""
    out: dict[tuple[str, int, str], float] = {}
    seen: set[str] = set()
    async with websockets.connect(url.replace("http", "ws") + "/api/v1/ws/poses") as ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), left)
            except TimeoutError:
                break
            m = json.loads(raw)
            if m["sensor"] not in seen:
                seen.add(m["sensor"])  # the current pose every client gets first: not a delay
                continue
            out.setdefault((m["sensor"], int(m["seq"]), m["stamp"]), time.monotonic())
    return out


async def test_cluster_of_instances_owns_each_sensor_once(tmp_path: Any) -> None:
    require_pg()
    async with throwaway_pg() as db, emulators(N) as emus:
        await seed_room(db)
        sensors = [
            {"id": f"fl-{k:02d}", "host": "127.0.0.1", "port": emu.address[1], "room": "paper"}
            for k, emu in enumerate(emus)
        ]
        ids = {s["id"] for s in sensors}
        cl = Cluster(db, sensors, tmp_path)
        try:
            for name in ("a", "b", "c"):
                cl.start(name)
            async with httpx.AsyncClient() as client:
                # 4 / 4 / 4, every sensor tracking, seen the same on every instance.
                t0 = time.monotonic()
                placed = await spread(client, cl, [4, 4, 4])
                print(f"\n4/4/4 after {time.monotonic() - t0:.1f} s")
                await wait_for(lambda: all_tracking(client, cl, ids), timeout=START_S)
                print(f"all tracking after {time.monotonic() - t0:.1f} s")

                # Shared everywhere: the poses a's WebSocket streams for its own sensors reach
                # b's WebSocket too, not just the first (both streams read here, one clock).
                a, b = cl.instances["a"], cl.instances["b"]
                got_a, got_b = await asyncio.gather(ws_arrivals(a.url, 3.0), ws_arrivals(b.url, 3.0))
                a_owned = {s for s, o in placed.items() if o == "a"}
                delays = [
                    got_b[k] - t for k, t in got_a.items() if k[0] in a_owned and k in got_b
                ]
                own_a = [k for k in got_a if k[0] in a_owned]
                assert len(own_a) >= 8, len(own_a)
                assert len(delays) >= len(own_a) // 2, (len(delays), len(own_a))
                delays.sort()
                p95 = delays[int(0.95 * (len(delays) - 1))]
                print(f"\ncross-instance delay: median {statistics.median(delays) * 1000:.1f} ms, "
                      f"p95 {p95 * 1000:.1f} ms, max {delays[-1] * 1000:.1f} ms, n={len(delays)}")
                # Commands go to the owner: another instance answers 409 naming it.
                owner_03 = cl.instances[placed["fl-03"]]
                other = next(i for i in cl.live() if i.name != placed["fl-03"])
                r = await client.put(f"{other.url}/api/v1/sensors/fl-03/room",
                                     json={"room_id": "paper"})
                assert r.status_code == 409 and owner_03.url in r.text, r.text
                r = await client.put(f"{owner_03.url}/api/v1/sensors/fl-03/room",
                                     json={"room_id": "paper"})
                assert r.status_code == 200, r.text
                for inst in cl.live():
                    poses = await get_json(client, f"{inst.url}/api/v1/poses")
                    assert {p["sensor"] for p in poses} == ids
                    one = await get_json(client, f"{inst.url}/api/v1/sensors/fl-03/pose")
                    assert one["sensor"] == "fl-03"

                # SIGSTOP past the lease: b's sensors move; on SIGCONT b sends nothing more to
                # them, and later takes its fair share back.
                b_owned = {s for s, o in placed.items() if o == "b"}
                cl.stop("b")
                t_stop = time.monotonic()
                moved = await spread(client, cl, [6, 6])
                assert not {s for s, o in moved.items() if o == "b"}
                await wait_for(lambda: all_tracking(client, cl, b_owned), timeout=MOVE_S)
                await asyncio.sleep(max(0.0, t_stop + LEASE_S + 1.0 - time.monotonic()))
                n_b_sessions = {s: len(emus[int(s[3:])].sessions()) for s in b_owned}
                old = {
                    s: [x.index for x in emus[int(s[3:])].sessions()
                        if x.closed is None and x.opened < t_stop]
                    for s in b_owned
                }
                t_cont = time.monotonic()
                cl.cont("b")
                await asyncio.sleep(1.5)
                for s in b_owned:
                    for span in emus[int(s[3:])].sessions():
                        if span.index in old[s]:
                            assert span.last_request is not None and span.last_request < t_cont, (
                                f"{s}: the fenced instance sent a request after SIGCONT"
                            )
                assert n_b_sessions  # b's sessions were all there to check
                await spread(client, cl, [4, 4, 4])
                await wait_for(lambda: all_tracking(client, cl, ids), timeout=START_S)

                # A fourth instance takes about a quarter.
                cl.start("d")
                placed = await spread(client, cl, [3, 3, 3, 3])
                await wait_for(lambda: all_tracking(client, cl, ids), timeout=START_S)

                # kill -9: the victim's sensors are tracking on the others (timed by the script).
                victim = {s for s, o in placed.items() if o == "d"}
                cl.kill("d")
                t_kill = time.monotonic()

                async def taken_over() -> bool:
                    m = await consistent_owners(client, cl)
                    if m is None or any(m[s] == "d" for s in victim):
                        return False
                    return await all_tracking(client, cl, victim)

                await wait_for(taken_over, timeout=MOVE_S, interval=0.1)
                print(f"failover after kill -9: {time.monotonic() - t_kill:.2f} s "
                      f"for {len(victim)} sensors")
                await spread(client, cl, [4, 4, 4])

            # Over the whole test no device ever had two sessions talking to it at once.
            for k, emu in enumerate(emus):
                assert overlaps(emu.sessions()) == [], f"fl-{k:02d}: {emu.sessions()}"
        except BaseException:
            from tests.helpers.cluster import dump_logs

            print(dump_logs(cl))
            print("last statuses seen:", LAST_SEEN)
            raise
        finally:
            cl.close()
