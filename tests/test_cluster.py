"""Three (then four, then three again, then three new) real ``roompose serve`` processes on one
throw-away PostgreSQL database and one private mosquitto, twelve emulated NAV-350s.

One cluster, checked in phases, because starting instances is what costs here (10 to 40 s
each on the shared 2-core machine): ownership 4/4/4, poses and commands on every instance and
only the owner publishing a sensor's MQTT messages; fencing and late wills across SIGSTOP; a
joining instance's hand-over (``OFFLINE`` then ``ONLINE``); failover after ``kill -9`` (the
broker's ``CONNECTIONBROKEN`` then ``ONLINE``); a rolling restart of all three with no sensor
more than 5 s without a fresh pose; never two sessions on one device, over all of it. A
failure names its phase.

Who published what is read from the broker's own log (each instance has its own client id),
so the MQTT checks need nothing from roompose itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import statistics
import time
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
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
from tests.helpers.cluster_mqtt import (
    CONNECTION_TOPICS,
    connection_states,
    last_state,
    online_after,
    publishes,
    retained_online,
    steady_window,
)
from tests.helpers.mqtt import Broker, Collector
from tests.helpers.service import require_pg, throwaway_pg, wait_for

from roompose.benchmarks.cluster import longest_gaps, rolling_restart, sensor_configs
from roompose.cluster.placement import place
from roompose.cluster.routing import FORWARDED_BY, INSTANCE

pytestmark = pytest.mark.slow

N = 12
IDS = {f"fl-{k:02d}" for k in range(N)}
# Generous: these bound a hang on a loaded machine (instances take 10-40 s to start there);
# they time nothing. The speed targets (failover within 5 s, poses shared within 200 ms) are
# measured by `roompose bench --only cluster` (figures in docs/scaling.md), not asserted here;
# the one timing asserted is the issue's own: a rolling restart leaves no sensor more than
# ROLL_GAP_S without a fresh pose.
START_S = 150.0
MOVE_S = 60.0
ROLL_GAP_S = 5.0

#: What the instances last answered, printed when the test fails.
LAST_SEEN: dict[str, dict[str, str]] = {}
LAST: dict[str, Any] = {}


@contextlib.contextmanager
def phase(name: str) -> Iterator[None]:
    """A failure inside says which phase it was (in the message pytest summarises); the time
    each phase took is printed (seen with ``-s``)."""
    LAST["phase"] = name
    t0 = time.monotonic()
    try:
        yield
    except (AssertionError, TimeoutError, pytest.fail.Exception) as exc:
        raise AssertionError(f"phase '{name}' failed: {type(exc).__name__}: {exc}") from exc
    except Exception as exc:
        exc.add_note(f"phase '{name}' failed")
        raise
    print(f"phase '{name}': {time.monotonic() - t0:.1f} s")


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


def counts(owner_map: dict[str, str]) -> list[int]:
    """How many sensors each owner has, smallest first."""
    return sorted(list(owner_map.values()).count(o) for o in set(owner_map.values()))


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


async def placed(client: httpx.AsyncClient, cl: Cluster) -> dict[str, str] | None:
    """The owners, once every live instance agrees on them, they are the placement's for the
    live instances (the same counts alone would also match the moment before a joining
    instance takes its share) and every sensor tracks everywhere; else None."""
    cl.check_alive()
    want = place(IDS, [i.name for i in cl.live()])
    m = await consistent_owners(client, cl)
    if m != want:
        LAST["owners"] = m
        return None
    return m if await all_tracking(client, cl, IDS) else None


async def settle(client: httpx.AsyncClient, cl: Cluster, timeout: float) -> dict[str, str]:
    found: dict[str, str] = await wait_for(lambda: placed(client, cl), timeout=timeout,
                                           interval=0.25)
    return found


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


async def test_a_cluster_owns_each_sensor_once_and_survives_failures_and_a_rolling_restart(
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
            sensors = sensor_configs(emus)
            # keepalive 5 s: a frozen instance's wills fire 7.5 s after its last packet,
            # within the SIGSTOP phase
            mqtt = {"url": broker.url, "keepalive": 5,
                    "publish": {"state": True, "connection": True}}
            cl = Cluster(db, sensors, tmp_path, extra={"mqtt": mqtt})
            async with httpx.AsyncClient() as client, \
                    Collector(broker.port, [CONNECTION_TOPICS]) as col:
                await run_phases(client, cl, broker, col, emus, db)
            # Over the whole test, the rolling restart included, no device ever had two
            # sessions talking to it at once.
            with phase("8 never two sessions on one device"):
                for k, emu in enumerate(emus):
                    assert overlaps(emu.sessions()) == [], f"fl-{k:02d}: {emu.sessions()}"
    except BaseException:
        if cl is not None:
            print(cl.logs())
        print("last phase, owners seen:", LAST, "statuses:", LAST_SEEN)
        raise
    finally:
        if cl is not None:
            cl.close()
        broker.kill()


async def run_phases(client: httpx.AsyncClient, cl: Cluster, broker: Broker, col: Collector,
                     emus: list[Any], db: str) -> None:
    with phase("1 start: 4/4/4, all tracking, all ONLINE"):
        for name in ("a", "b", "c"):
            cl.start(name)
        t0 = time.monotonic()
        owner = await settle(client, cl, START_S)
        assert counts(owner) == [4, 4, 4], owner
        print(f"\n4/4/4 and all tracking after {time.monotonic() - t0:.1f} s")
        for s in owner:  # the owner's will holder said ONLINE when it took the sensor
            await wait_for(lambda s=s: last_state(col, s) == "ONLINE", timeout=MOVE_S)
    with phase("2 steady: poses shared, only owners publish"):
        await shared_and_steady(cl, broker, owner)
    with phase("3 commands and poses on any instance"):
        await commands_reach_the_owner(client, cl, owner, db)
        for inst in cl.live():
            poses = await get_json(client, f"{inst.url}/api/v1/poses")
            assert {p["sensor"] for p in poses} == IDS
            one = await get_json(client, f"{inst.url}/api/v1/sensors/fl-03/pose")
            assert one["sensor"] == "fl-03"
    with phase("4 SIGSTOP of b: sensors move, late wills answered, fenced on SIGCONT"):
        await frozen_owner(client, cl, broker, col, emus, owner)
    with phase("5 a fourth instance joins: 3/3/3/3, OFFLINE then ONLINE"):
        joined = await fourth_joins(client, cl, broker, col, owner)
    with phase("6 kill -9 of d: failover, CONNECTIONBROKEN then ONLINE"):
        await killed_owner(client, cl, broker, col, joined)
    with phase("7 rolling restart: no sensor without a fresh pose for more than 5 s"):
        await rolling(client, cl, broker, col)


async def shared_and_steady(cl: Cluster, broker: Broker, owner: dict[str, str]) -> None:
    """One 3 s window, watched three ways at once: the poses a's WebSocket streams for its own
    sensors reach b's WebSocket too, not just the first (both streams read here, one clock);
    and on the broker every sensor is published, each only by its owner."""
    a, b = cl.instances["a"], cl.instances["b"]
    got_a, got_b, _ = await asyncio.gather(ws_arrivals(a.url, 3.0), ws_arrivals(b.url, 3.0),
                                           steady_window(broker, owner))
    a_owned = {s for s, o in owner.items() if o == "a"}
    delays = [got_b[k] - t for k, t in got_a.items() if k[0] in a_owned and k in got_b]
    own_a = [k for k in got_a if k[0] in a_owned]
    assert len(own_a) >= 8, len(own_a)
    assert len(delays) >= len(own_a) // 2, (len(delays), len(own_a))
    delays.sort()
    p95 = delays[int(0.95 * (len(delays) - 1))]
    print(f"cross-instance delay: median {statistics.median(delays) * 1000:.1f} ms, "
          f"p95 {p95 * 1000:.1f} ms, max {delays[-1] * 1000:.1f} ms, n={len(delays)}")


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

    # The first switch loads the new version into the owner's worker: with the hop, 0.7 to
    # 3.0 s on the loaded 2-core machine (load 10 to 14), past forward_timeout_s (2 s). A 503
    # owner_unreachable then is the documented answer to a slow owner (docs/scaling.md), and
    # a room switch or an initial pose is safe to resend, as a client would.
    r = await resent(lambda: client.put(f"{url}/room", json={"room_id": "paper@2"}, timeout=10))
    by_owner(r)
    assert r.json()["room_id"] == "paper@2"
    assert (await get_json(client, f"{owner.url}/api/v1/sensors/{sid}"))["active_room"] == "paper@2"
    r = await resent(lambda: client.post(f"{url}/initial-pose", timeout=10, json={
        "x": pose["x"], "y": pose["y"], "theta": pose["theta"], "sigma_xy": 0.5}))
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
    by_owner(await resent(lambda: client.put(f"{url}/room", json={"room_id": "paper@1"},
                                             timeout=10)))
    r = await client.put(f"{owner.url}/api/v1/sensors/{sid}/room", json={"room_id": "paper@1"})
    assert r.status_code == 200 and r.headers[INSTANCE] == owner.name
    assert FORWARDED_BY not in r.headers
    r = await client.delete(f"{owner.url}/api/v1/rooms/paper@2")
    assert r.status_code == 204, r.text


async def resent(send: Callable[[], Awaitable[httpx.Response]],
                 attempts: int = 3) -> httpx.Response:
    """The answer to a command resent while it is 503 ``owner_unreachable`` (at most
    ``attempts`` sends); the resends are printed (seen with ``-s``)."""
    r = await send()
    for k in range(1, attempts):
        if r.status_code != 503 or r.json().get("error") != "owner_unreachable":
            break
        print(f"resent after a 503 owner_unreachable (attempt {k + 1}): {r.json()['detail'][:60]}")
        r = await send()
    return r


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
        print(f"command for a frozen owner: 503 ({body['detail'][:80]}...)")
    else:
        assert r.status_code == 200 and r.headers[INSTANCE] != frozen, (r.status_code, r.text)
        print(f"command for a frozen owner: already moved, done by {r.headers[INSTANCE]}")


async def late_wills_answered(broker: Broker, col: Collector, theirs: set[str],
                              t_stop: float) -> None:
    """The broker fires the frozen owner's wills once it gives up on it (1.5 × keepalive after
    its last packet, so about 7.5 s); the new owner's holder answers each with ``ONLINE``, and
    ``ONLINE`` is what stays retained."""
    for s in sorted(theirs):
        async def answered(s: str = s) -> bool:
            st = connection_states(col, s, t_stop)
            broken = [t for t, x in st if x == "CONNECTIONBROKEN"]
            return bool(broken) and any(x == "ONLINE" and t > broken[-1] for t, x in st)

        await wait_for(answered, timeout=MOVE_S, interval=0.1)
        st = connection_states(col, s, t_stop)
        broken = [t for t, x in st if x == "CONNECTIONBROKEN"]
        online = [t for t, x in st if x == "ONLINE"]
        late = online[0] < broken[-1]  # the will came after the new owner's ONLINE: answered
        print(f"{s}: will {broken[-1] - t_stop:.1f} s after SIGSTOP, "
              f"{'after' if late else 'before'} the new owner's ONLINE")
        await retained_online(broker, col, s)


async def frozen_owner(client: httpx.AsyncClient, cl: Cluster, broker: Broker, col: Collector,
                       emus: list[Any], owner: dict[str, str]) -> None:
    """SIGSTOP of b past the lease and the broker's keepalive: its sensors move (6/6 on a and
    c), its late wills are answered; on SIGCONT b sends nothing more to its old sessions
    (fencing) and takes its fair share back, and the owners alone publish."""
    theirs = {s for s, o in owner.items() if o == "b"}
    cl.stop("b")
    t_stop = time.monotonic()
    await unreachable_or_moved(client, cl, "b", min(theirs))
    moved = await settle(client, cl, MOVE_S)
    assert counts(moved) == [6, 6] and "b" not in moved.values(), moved
    await late_wills_answered(broker, col, theirs, t_stop)
    assert cl.instances["b"].stopped  # all of that said while b was still frozen
    # Past b's lease for sure (the wills alone take longer), so its sessions are fenced.
    await asyncio.sleep(max(0.0, t_stop + LEASE_S + 1.0 - time.monotonic()))
    old = {s: [x.index for x in emus[int(s[3:])].sessions()
               if x.closed is None and x.opened < t_stop] for s in theirs}
    assert any(old.values()), old  # b's frozen sessions are there to check
    t_cont = time.monotonic()
    cl.cont("b")
    await asyncio.sleep(1.5)
    for s in theirs:
        for span in emus[int(s[3:])].sessions():
            if span.index in old[s]:
                assert span.last_request is not None and span.last_request < t_cont, (
                    f"{s}: the fenced instance sent a request after SIGCONT")
    back = await settle(client, cl, START_S)
    assert back == owner, (owner, back)
    for s in sorted(theirs):
        await wait_for(lambda s=s: last_state(col, s) == "ONLINE", timeout=MOVE_S)
    await steady_window(broker, back)


async def fourth_joins(client: httpx.AsyncClient, cl: Cluster, broker: Broker, col: Collector,
                       owner: dict[str, str]) -> dict[str, str]:
    """d joins and takes about a quarter (3/3/3/3); each sensor handed over shows the old
    owner's ``OFFLINE`` before the new one's ``ONLINE``, from those two alone."""
    t_join = time.monotonic()
    offset = broker.log.stat().st_size
    cl.start("d")
    after = await settle(client, cl, START_S)
    assert counts(after) == [3, 3, 3, 3], after
    moved = {s for s, o in after.items() if o != owner[s]}
    assert moved and "d" in after.values(), (owner, after)
    gaps = await online_after(col, broker, moved, t_join, "OFFLINE", MOVE_S)
    print(f"hand-over OFFLINE → ONLINE: { {s: round(g, 2) for s, g in gaps.items()} }")
    handed = [p for p in publishes(broker.log, offset) if p[1] in moved
              and p[2].endswith("/connection")]
    for s in moved:
        assert {p[0] for p in handed if p[1] == s} == {owner[s], after[s]}, handed
    await steady_window(broker, after)
    return after


async def killed_owner(client: httpx.AsyncClient, cl: Cluster, broker: Broker, col: Collector,
                       owner: dict[str, str]) -> None:
    """kill -9 of d: its sensors track on the others (the time printed, not asserted), the
    broker says ``CONNECTIONBROKEN`` (d's wills) and the new owners ``ONLINE``; back to
    4/4/4, the owners alone publishing."""
    victims = {s for s, o in owner.items() if o == "d"}
    t_kill = time.monotonic()
    cl.kill("d")

    async def taken_over() -> bool:
        m = await consistent_owners(client, cl)
        if m is None or any(m[s] == "d" for s in victims):
            return False
        return await all_tracking(client, cl, victims)

    await wait_for(taken_over, timeout=MOVE_S, interval=0.1)
    print(f"failover after kill -9: {time.monotonic() - t_kill:.2f} s for {len(victims)} sensors")
    final = await settle(client, cl, MOVE_S)
    assert counts(final) == [4, 4, 4], final
    gaps = await online_after(col, broker, victims, t_kill, "CONNECTIONBROKEN", MOVE_S)
    print(f"crash CONNECTIONBROKEN → ONLINE: { {s: round(g, 2) for s, g in gaps.items()} }")
    await steady_window(broker, final)


async def rolling(client: httpx.AsyncClient, cl: Cluster, broker: Broker,
                  col: Collector) -> None:
    """a, b and c in turn stopped with SIGTERM and a new instance started in each one's place,
    the next only once the new one has its share (the placement's) and every sensor tracks
    everywhere (as a Deployment's rolling update waits for readiness). No sensor goes more
    than 5 s without a newer ``tracking`` pose on some instance (each polled every 0.2 s),
    and a fleet manager never sees a broken connection: the stops are orderly, so the
    connection topic says ``OFFLINE`` and then ``ONLINE``, never ``CONNECTIONBROKEN``."""
    t0 = time.monotonic()
    names = [i.name for i in cl.live()]
    assert sorted(names) == ["a", "b", "c"], names

    async def ready() -> bool:
        return await placed(client, cl) is not None

    roll = await rolling_restart(client, cl, names, ready, START_S)
    gaps = longest_gaps(roll["times"])
    worst = max(gaps, key=lambda s: gaps[s])
    start, _end = max(itertools.pairwise(roll["times"][worst]), key=lambda p: p[1] - p[0])
    report = (f"longest gap {gaps[worst]:.2f} s ({worst}, from {start - roll['started']:.1f} s "
              f"into the {roll['took_s']:.1f} s restart; steps {roll['steps']}); median of the "
              f"sensors' longest {statistics.median(gaps.values()):.2f} s")
    print(f"rolling restart: {report}")
    assert gaps[worst] <= ROLL_GAP_S, f"a sensor went without a fresh pose too long: {report}"
    for s in sorted(IDS):
        await wait_for(lambda s=s: last_state(col, s) == "ONLINE", timeout=MOVE_S)
        await retained_online(broker, col, s)
    states = {x for s in IDS for _, x in connection_states(col, s, t0)}
    assert "CONNECTIONBROKEN" not in states and "OFFLINE" in states, states
