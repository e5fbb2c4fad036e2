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

from roompose.cluster.routing import FORWARDED_BY, INSTANCE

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


def odometry_seen(status: dict[str, Any]) -> int:
    """Odometry samples a sensor's pipeline on one instance has taken or rejected."""
    o = status.get("odometry") or {}
    return int(o.get("accepted", 0)) + sum(int(v) for v in (o.get("rejected") or {}).values())


async def commands_reach_the_owner(
    client: httpx.AsyncClient, cl: Cluster, placed: dict[str, str], db: str
) -> None:
    """A room switch, an initial pose and odometry sent to a non-owner are carried out by the
    owner (its state changes, its answer names it); a forwarded command at a non-owner is a
    409 naming the owner, never forwarded again."""
    from roompose.sim import builtin_doc
    from roompose.store import RoomStore

    sid = "fl-03"
    owner = cl.instances[placed[sid]]
    other = next(i for i in cl.live() if i.name != owner.name)
    store = RoomStore(db)
    await store.open()
    try:  # the same hall as a second version: the track survives the switch
        doc = builtin_doc("paper")
        await store.put_room({**doc, "meta": {**doc.get("meta", {}), "note": "v2"}},
                             room_id="paper", source="test")
    finally:
        await store.close()
    pose = await get_json(client, f"{owner.url}/api/v1/sensors/{sid}/pose")
    url = f"{other.url}/api/v1/sensors/{sid}"

    def by_owner(r: httpx.Response) -> None:
        assert r.status_code == 200, r.text
        assert r.headers[INSTANCE] == owner.name, r.headers
        assert r.headers[FORWARDED_BY] == other.name, r.headers

    r = await client.put(f"{url}/room", json={"room_id": "paper@2"}, timeout=10)
    by_owner(r)
    assert r.json()["room_id"] == "paper@2"
    assert (await get_json(client, f"{owner.url}/api/v1/sensors/{sid}"))["active_room"] == "paper@2"
    r = await client.post(f"{url}/initial-pose", timeout=10, json={
        "x": pose["x"], "y": pose["y"], "theta": pose["theta"], "sigma_xy": 0.5})
    by_owner(r)
    assert r.json()["accepted"] is True

    mine = odometry_seen(await get_json(client, f"{owner.url}/api/v1/sensors/{sid}"))
    theirs = odometry_seen(await get_json(client, f"{other.url}/api/v1/sensors/{sid}"))
    r = await client.post(f"{url}/odometry", timeout=10, json={
        "stamp": int(pose["sensor_ts_ms"]), "vx": 0.0, "vy": 0.0, "omega": 0.0})
    by_owner(r)
    assert odometry_seen(await get_json(client, f"{owner.url}/api/v1/sensors/{sid}")) == mine + 1
    assert odometry_seen(await get_json(client, f"{other.url}/api/v1/sensors/{sid}")) == theirs

    # One hop only: a command already forwarded that lands on a non-owner is refused.
    r = await client.put(f"{url}/room", json={"room_id": "paper@1"},
                         headers={FORWARDED_BY: "elsewhere"})
    assert r.status_code == 409 and owner.url in r.text, r.text
    assert r.headers[INSTANCE] == other.name
    # Back to the first version (through the non-owner again); the owner acts unforwarded.
    by_owner(await client.put(f"{url}/room", json={"room_id": "paper@1"}, timeout=10))
    r = await client.put(f"{owner.url}/api/v1/sensors/{sid}/room", json={"room_id": "paper@1"})
    assert r.status_code == 200 and r.headers[INSTANCE] == owner.name
    assert FORWARDED_BY not in r.headers
    r = await client.delete(f"{owner.url}/api/v1/rooms/paper@2")
    assert r.status_code == 204, r.text


async def unreachable_or_moved(client: httpx.AsyncClient, cl: Cluster, frozen: str,
                               sensor: str) -> None:
    """A command for a frozen instance's sensor, sent to another just after the freeze: the
    owner cannot answer (503 naming it) unless the sensor has already moved (then a live
    instance carries it out). Either way never a hang, never the frozen instance acting."""
    other = next(i for i in cl.live() if i.name != frozen)
    url = f"{other.url}/api/v1/sensors/{sensor}"
    pose = await get_json(client, f"{url}/pose")
    # Odometry: harmless to the track wherever it lands.
    r = await client.post(f"{url}/odometry", timeout=30, json={
        "stamp": int(pose["sensor_ts_ms"]), "vx": 0.0, "vy": 0.0, "omega": 0.0})
    if r.status_code == 503:
        body = r.json()
        assert body["error"] == "owner_unreachable" and body["owner"] == frozen, body
        assert body["owner_url"] == cl.instances[frozen].url and "Retry-After" in r.headers
        print(f"\ncommand for a frozen owner: 503 ({body['detail'][:80]}...)")
    else:
        assert r.status_code == 200 and r.headers[INSTANCE] != frozen, (r.status_code, r.text)
        print(f"\ncommand for a frozen owner: already moved, done by {r.headers[INSTANCE]}")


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
                # Commands work on any instance: a non-owner forwards them to the owner.
                await commands_reach_the_owner(client, cl, placed, db)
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
                await unreachable_or_moved(client, cl, "b", min(b_owned))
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
