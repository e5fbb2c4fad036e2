"""Cluster benchmark: three ``roompose serve`` instances on one PostgreSQL, twelve NAV-350s.

- The instances are real ``roompose serve`` processes (this package, cluster defaults: 3 s
  lease renewed every 0.5 s, fenced 0.75 s early) on a throw-away database created on the
  server ``ROOMPOSE_BENCH_PG_URL`` names (default the local ``postgres`` superuser) and
  dropped afterwards.
- The emulated devices run in this process, in step (one simulated drive, one wire encoding
  for all), so twelve of them cost the machine about what one does.
- Failover: ``kill -9`` of one instance, then the time until every sensor it owned is
  ``tracking`` on every live instance and every live instance names the same new owners
  (polled every 0.1 s over HTTP, so the figure includes up to that much of polling). The
  victim is restarted and the spread back to 4/4/4 before the next kill.
- Poses lost per failover: the longest gap in a survivor's WebSocket stream for each of the
  victim's sensors, in 8 Hz scan slots, summed over its sensors.
- Cross-instance delay: the same pose on the owner's and on a non-owner's WebSocket, one clock.
- Database writes per second per sensor: inserts + updates + deletes of
  ``pg_stat_user_tables`` over a 10 s window.
- Rolling restart: each instance in turn stopped with SIGTERM and a new one started in its
  place, the next only once the spread is back and every sensor tracks; the longest time a
  sensor went without a newer ``tracking`` pose on any instance (each polled every 0.2 s).

The harness (:class:`Cluster`, :func:`emulators`, :func:`seed_room`) and the rolling restart
(:func:`rolling_restart`, :func:`fresh_pose_times`, :func:`longest_gaps`) are also what the
cluster integration test drives (it asserts the 5 s bound on the longest gap).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import os
import secrets
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import yaml

import roompose
from roompose.nav350 import Dialect

#: The cluster defaults (cluster settings): a 3 s lease renewed every 0.5 s, fenced 0.75 s early.
LEASE_S = 3.0
RENEW_S = 0.5
MARGIN_S = 0.75
SCAN_PERIOD_S = 0.125
DEFAULT_PG_URL = "postgresql://postgres@127.0.0.1:5432/postgres"

#: The directory holding the ``roompose`` package: the instances run this very code,
#: whatever their working directory.
PACKAGE_ROOT = Path(roompose.__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Instance:
    name: str
    port: int
    proc: subprocess.Popen[bytes]
    log: Path
    stopped: bool = False
    killed: bool = False

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


@dataclass
class Cluster:
    """``roompose serve`` processes sharing one database and one sensor list."""

    db_url: str
    sensors: list[dict[str, Any]]
    workdir: Path
    instances: dict[str, Instance] = field(default_factory=dict)
    #: more of every instance's config (e.g. an ``mqtt`` block: each instance then gets the
    #: client id ``roompose-{name}``, so the broker's log names who published what)
    extra: dict[str, Any] = field(default_factory=dict)

    def start(self, name: str) -> Instance:
        port = free_port()
        cfg = {
            "http": {"host": "127.0.0.1", "port": port},
            "database": {"url": self.db_url},
            "pipeline": {"workers": 1},
            "cluster": {"instance_id": name, "lease_s": LEASE_S, "renew_every_s": RENEW_S,
                        "fence_margin_s": MARGIN_S},
            "sensors": self.sensors,
            **self.extra,
        }
        if "mqtt" in cfg:
            cfg["mqtt"] = {**cfg["mqtt"], "client_id": f"roompose-{name}"}
        path = self.workdir / f"{name}.yaml"
        path.write_text(yaml.safe_dump(cfg))
        log = self.workdir / f"{name}.log"
        # The caller's ROOMPOSE_* settings would override the file's.
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROOMPOSE_")}
        env["PYTHONPATH"] = os.pathsep.join(
            [str(PACKAGE_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
        )
        with log.open("wb") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "roompose.cli", "serve", "--config", str(path)],
                cwd=self.workdir, env=env, stdout=out, stderr=subprocess.STDOUT,
            )
        inst = Instance(name, port, proc, log)
        self.instances[name] = inst
        return inst

    def check_alive(self) -> None:
        """Fail at once, with the logs, when an instance not killed on purpose has exited."""
        for inst in self.instances.values():
            if not inst.killed and inst.proc.poll() is not None:
                raise AssertionError(f"instance {inst.name} exited\n" + self.logs())

    def live(self) -> list[Instance]:
        return [i for i in self.instances.values() if i.proc.poll() is None and not i.stopped]

    def kill(self, name: str) -> None:
        inst = self.instances[name]
        inst.killed = True
        inst.proc.send_signal(signal.SIGKILL)
        inst.proc.wait(10)

    async def terminate(self, name: str, timeout: float = 30.0) -> None:
        """An orderly stop (SIGTERM, as a rolling update sends), waited for without blocking
        the loop (the emulators run in it and must keep serving meanwhile)."""
        inst = self.instances[name]
        inst.killed = True
        inst.proc.send_signal(signal.SIGTERM)
        end = time.monotonic() + timeout
        while inst.proc.poll() is None:
            if time.monotonic() > end:
                raise TimeoutError(f"instance {name} did not stop within {timeout:g} s")
            await asyncio.sleep(0.05)

    def stop(self, name: str) -> None:
        self.instances[name].proc.send_signal(signal.SIGSTOP)
        self.instances[name].stopped = True

    def cont(self, name: str) -> None:
        self.instances[name].proc.send_signal(signal.SIGCONT)
        self.instances[name].stopped = False

    def close(self) -> None:
        for inst in self.instances.values():
            if inst.proc.poll() is None:
                inst.proc.send_signal(signal.SIGCONT)
                inst.proc.send_signal(signal.SIGTERM)
        for inst in self.instances.values():
            try:
                inst.proc.wait(15)
            except subprocess.TimeoutExpired:
                inst.proc.kill()
                inst.proc.wait()

    def logs(self, tail: int = 3000) -> str:
        return "\n".join(
            f"--- {i.name}\n" + i.log.read_text(errors="replace")[-tail:]
            for i in self.instances.values()
        )


def sensor_configs(emus: list[Any]) -> list[dict[str, Any]]:
    """The ``sensors:`` entries for emulated devices: ids ``fl-00``, ``fl-01``, ... on their
    ports, each in the seeded ``paper`` room."""
    return [{"id": f"fl-{k:02d}", "host": "127.0.0.1", "port": e.address[1], "room": "paper"}
            for k, e in enumerate(emus)]


@contextlib.asynccontextmanager
async def emulators(n: int) -> AsyncIterator[list[Any]]:
    """``n`` emulated NAV-350s on their own ports, all driving the same loop in step.

    Each device is a full emulator with its own sessions, mode and session log; only the
    simulated frames (and their encoding) are computed once for all, so twelve devices cost
    the machine what one does and the instances under test get their 8 Hz.
    """
    from roompose.runtime.emulator import NavEmulator
    from roompose.sim import DriveTrajectory, builtin_room

    room = builtin_room("paper")
    # Slow: on a loaded machine the instances may localize at 2 Hz, and tracking without
    # odometry needs the vehicle to move little between two frames.
    traj = DriveTrajectory.through_room(room, speed=0.25, yaw_rate=0.25, seed=1)
    leader = NavEmulator(room, traj, seed=1)

    class Follower(NavEmulator):
        def _answer_bytes(self, k: int, command: str, wait: int, mask: int,
                          dialect: Dialect) -> bytes:
            leader.state.scan_format = self.state.scan_format
            leader.state.pose_format = self.state.pose_format
            leader.state.landmark_format = self.state.landmark_format
            return leader._answer_bytes(k, command, wait, mask, dialect)

    emus: list[NavEmulator] = []
    try:
        await leader.start("127.0.0.1", 0)
        for _ in range(n):
            emu = Follower(room, traj, seed=1)
            await emu.start("127.0.0.1", 0)
            emu._t0 = leader._t0  # the same frame index at the same instant
            emus.append(emu)
        yield emus
    finally:
        for device in [*emus, leader]:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(device.stop(), 5)


async def seed_room(db_url: str) -> None:
    """The built-in paper hall, which every emulated sensor's config names."""
    from roompose.sim import builtin_doc
    from roompose.store import RoomStore

    store = RoomStore(db_url)
    await store.open()
    try:
        await store.ensure_room(builtin_doc("paper"), room_id="paper", source="builtin")
    finally:
        await store.close()


def _with_database(url: str, name: str, scheme: str) -> str:
    parts = urlsplit(url)
    return urlunsplit((scheme, parts.netloc, f"/{name}", parts.query, parts.fragment))


@contextlib.asynccontextmanager
async def throwaway_database(server_url: str) -> AsyncIterator[str]:
    """A fresh database on the PostgreSQL server of ``server_url`` (a ``postgresql://`` URL
    of a role that may create databases); yields its SQLAlchemy URL, drops it afterwards."""
    import asyncpg

    name = "roompose_bench_" + secrets.token_hex(4)
    parts = urlsplit(server_url)
    admin = urlunsplit(("postgresql", *parts[1:]))

    async def execute(sql: str) -> None:
        conn = await asyncpg.connect(admin)
        try:
            await conn.execute(sql)
        finally:
            await conn.close()

    await execute(f'CREATE DATABASE "{name}"')
    try:
        yield _with_database(server_url, name, "postgresql+asyncpg")
    finally:
        await execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


# ---------------------------------------------------------------------------------------
# The measurement


async def _get_json(c: Any, url: str) -> Any:
    r = await c.get(url, timeout=5)
    r.raise_for_status()
    return r.json()


async def _wait(pred: Callable[[], Awaitable[bool]], timeout: float,
                interval: float = 0.1) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if await pred():
            return time.monotonic() - t0
        await asyncio.sleep(interval)
    raise TimeoutError(f"not reached within {timeout:g} s")


async def _owner_map(c: Any, cl: Cluster) -> dict[str, str] | None:
    """sensor → owner when every live instance reports the same complete map, else None."""
    import httpx

    views: list[dict[str, Any]] = []
    for i in cl.live():
        try:
            rows = await _get_json(c, f"{i.url}/api/v1/sensors")
        except (httpx.HTTPError, OSError):
            return None
        views.append({r["id"]: r.get("owner") for r in rows})
    if not views or any(v != views[0] for v in views) or None in views[0].values():
        return None
    return {s: str(o) for s, o in views[0].items()}


async def _tracking(c: Any, cl: Cluster, sensors: set[str]) -> bool:
    import httpx

    for i in cl.live():
        try:
            poses = await _get_json(c, f"{i.url}/api/v1/poses")
        except (httpx.HTTPError, OSError):
            return False
        if not sensors <= {p["sensor"] for p in poses if p["status"] == "tracking"}:
            return False
    return True


async def _stream(url: str, out: list[tuple[float, dict[str, Any]]], stop: asyncio.Event) -> None:
    import websockets

    async with websockets.connect(url.replace("http", "ws") + "/api/v1/ws/poses") as ws:
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            out.append((time.monotonic(), json.loads(raw)))


async def _db_writes(db: str) -> int:
    import asyncpg

    conn = await asyncpg.connect(db.replace("postgresql+asyncpg://", "postgresql://"))
    try:
        # Backends flush their counters at transaction end; this flushes ours too.
        await conn.execute("SELECT pg_stat_force_next_flush()")
        v = await conn.fetchval(
            "SELECT coalesce(sum(n_tup_ins + n_tup_upd + n_tup_del), 0) FROM pg_stat_user_tables"
        )
        return int(v)
    finally:
        await conn.close()


def _stamp(msg: dict[str, Any]) -> datetime:
    return datetime.fromisoformat(str(msg["stamp"]).replace("Z", "+00:00"))


async def fresh_pose_times(c: Any, cl: Cluster, sensors: set[str],
                           stop: asyncio.Event) -> dict[str, list[float]]:
    """sensor → the instants (monotonic) a newer ``tracking`` pose of it was first seen on any
    live instance, each polled every 0.2 s until ``stop``; the start and stop instants open
    and close each list, so a sensor never seen has one gap as long as the watch.

    One poller per instance, each on its own: an instance shutting down (its port still open,
    no answer) must not hold up what the others show."""
    import httpx

    newest: dict[str, datetime] = {}
    seen: dict[str, list[float]] = {s: [time.monotonic()] for s in sensors}

    async def poll(inst: Instance) -> None:
        while not stop.is_set() and inst in cl.live():
            try:
                poses = await asyncio.wait_for(_get_json(c, f"{inst.url}/api/v1/poses"), 1.0)
            except (httpx.HTTPError, OSError, TimeoutError):
                poses = []
            t = time.monotonic()
            for m in poses:
                sid = m["sensor"]
                if sid in seen and m["status"] == "tracking":
                    st = _stamp(m)
                    if sid not in newest or st > newest[sid]:
                        newest[sid] = st
                        seen[sid].append(t)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.2)

    polled: dict[str, asyncio.Task[None]] = {}
    while not stop.is_set():
        for inst in cl.live():
            if inst.name not in polled:
                polled[inst.name] = asyncio.create_task(poll(inst))
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 0.1)
    await asyncio.gather(*polled.values())
    for times in seen.values():
        times.append(time.monotonic())
    return seen


def longest_gaps(times: dict[str, list[float]]) -> dict[str, float]:
    """sensor → the longest interval between two instants of its list (pure)."""
    return {s: max((b - a for a, b in itertools.pairwise(ts)), default=0.0)
            for s, ts in times.items()}


async def rolling_restart(c: Any, cl: Cluster, names: list[str],
                          ready: Callable[[], Awaitable[bool]], timeout: float) -> dict[str, Any]:
    """Each instance of ``names`` in turn stopped with SIGTERM (sessions stopped, leases
    released, as a rolling update's pod deletion does) and a new one, ``{name}2``, started in
    its place; the next only once ``ready()`` (the new one has its share and every sensor
    tracks). ``names`` is updated to the new names. Returns ``times`` (the
    :func:`fresh_pose_times` of every sensor over the whole restart), ``steps`` (per instance:
    how long its stop took, how long until ``ready()`` after it, both in s, and when the stop
    began, s after the restart began), ``started`` (that instant, monotonic) and ``took_s``."""
    stop = asyncio.Event()
    watch = asyncio.create_task(fresh_pose_times(c, cl, {s["id"] for s in cl.sensors}, stop))
    steps: list[dict[str, Any]] = []
    t_roll = time.monotonic()
    try:
        for old in list(names):
            t1 = time.monotonic()
            await cl.terminate(old)
            t2 = time.monotonic()
            new = f"{old}2"
            cl.start(new)
            names[names.index(old)] = new
            await _wait(ready, timeout)
            steps.append({"stopped": old, "at_s": round(t1 - t_roll, 2),
                          "stop_s": round(t2 - t1, 2),
                          "replaced_s": round(time.monotonic() - t2, 2)})
            print(f"rolling: {old} stopped in {t2 - t1:.1f} s, {new} in the spread "
                  f"{time.monotonic() - t2:.1f} s later", file=sys.stderr, flush=True)
    finally:
        took = time.monotonic() - t_roll
        stop.set()
        times = await watch
    return {"times": times, "steps": steps, "took_s": took, "started": t_roll}


def _loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def lost_slots(arrivals: list[float], after: float, period: float = SCAN_PERIOD_S) -> int:
    """Scan slots without a pose in the longest gap of ``arrivals`` ending after ``after``
    (pure): a gap of one period loses nothing."""
    gap = max((b - a for a, b in itertools.pairwise(arrivals) if b > after), default=0.0)
    return max(0, round(gap / period) - 1)


async def _main(kills: int, n: int, share_s: float, pg_url: str) -> dict[str, Any]:
    import httpx

    names = ["a", "b", "c"]
    result: dict[str, Any] = {"sensors": n, "instances": len(names), "kills_asked": kills,
                              "lease_s": LEASE_S, "renew_every_s": RENEW_S,
                              "load_start": _loadavg(), "cpus": os.cpu_count()}
    async with throwaway_database(pg_url) as db, emulators(n) as emus:
        await seed_room(db)
        sensors = sensor_configs(emus)
        ids = {s["id"] for s in sensors}
        with tempfile.TemporaryDirectory(prefix="roompose-cluster-bench-") as wd:
            cl = Cluster(db, sensors, Path(wd))
            try:
                for name in names:
                    cl.start(name)
                async with httpx.AsyncClient() as c:
                    async def balanced() -> bool:
                        cl.check_alive()
                        m = await _owner_map(c, cl)
                        return m is not None and sorted(
                            list(m.values()).count(i.name) for i in cl.live()
                        ) == sorted([n // len(names)] * len(names)) and await _tracking(c, cl, ids)

                    result["start_s"] = round(await _wait(balanced, 300), 2)
                    got: dict[str, list[tuple[float, dict[str, Any]]]] = {"a": [], "b": []}
                    stop = asyncio.Event()
                    tasks = [asyncio.create_task(_stream(cl.instances[k].url, got[k], stop))
                             for k in got]
                    w0 = await _db_writes(db)
                    t_w0 = time.monotonic()
                    await asyncio.sleep(share_s)
                    w1 = await _db_writes(db)
                    result["db_writes_per_s_per_sensor"] = round(
                        (w1 - w0) / (time.monotonic() - t_w0) / n, 3)
                    stop.set()
                    await asyncio.gather(*tasks)
                    m = await _owner_map(c, cl) or {}
                    first_a = {(x["sensor"], x["seq"], x["stamp"]): t for t, x in got["a"]}
                    # [1:]: the first message of a stream is the current pose, not a delay.
                    delays = sorted(
                        t - first_a[key] for t, x in got["b"]
                        if m.get(x["sensor"]) == "a"
                        and (key := (x["sensor"], x["seq"], x["stamp"])) in first_a
                    )[1:]
                    if delays:
                        result["share_delay_ms"] = {
                            "n": len(delays),
                            "median": round(statistics.median(delays) * 1000, 1),
                            "p95": round(delays[int(0.95 * (len(delays) - 1))] * 1000, 1),
                            "max": round(delays[-1] * 1000, 1),
                        }
                    rounds: list[dict[str, Any]] = []
                    for k in range(kills):
                        m = await _owner_map(c, cl) or {}
                        victim = names[k % len(names)]
                        theirs = {s for s, o in m.items() if o == victim}
                        survivor = next(i for i in cl.live() if i.name != victim)
                        seen: list[tuple[float, dict[str, Any]]] = []
                        stop = asyncio.Event()
                        task = asyncio.create_task(_stream(survivor.url, seen, stop))
                        await asyncio.sleep(1.0)
                        load = _loadavg()
                        cl.kill(victim)
                        t_kill = time.monotonic()

                        async def moved(victim: str = victim, theirs: set[str] = theirs) -> bool:
                            mm = await _owner_map(c, cl)
                            return (mm is not None and all(mm[s] != victim for s in theirs)
                                    and await _tracking(c, cl, theirs))

                        took = await _wait(moved, 60)
                        await asyncio.sleep(1.0)
                        stop.set()
                        await task
                        lost = [lost_slots([t for t, x in seen if x["sensor"] == s
                                            and x["status"] != "stale"], t_kill - 1)
                                for s in sorted(theirs)]
                        rounds.append({"victim": victim, "sensors": len(theirs),
                                       "failover_s": round(took, 2), "poses_lost": sum(lost),
                                       "poses_lost_per_sensor": lost, "load": load})
                        print(f"kill {k + 1}: {victim} ({len(theirs)} sensors) moved in "
                              f"{took:.2f} s, {sum(lost)} poses lost, load {load[0]}",
                              file=sys.stderr, flush=True)
                        cl.start(victim)
                        await _wait(balanced, 300)
                    result["kills"] = rounds
                    # A rolling restart as a Deployment's update does it (readiness: the
                    # spread back and every sensor tracking).
                    roll = await rolling_restart(c, cl, names, balanced, 300)
                    gaps = longest_gaps(roll["times"])
                    result["rolling_restart"] = {
                        "took_s": round(roll["took_s"], 1), "steps": roll["steps"],
                        "longest_gap_s": round(max(gaps.values()), 2),
                        "median_longest_gap_s": round(statistics.median(gaps.values()), 2),
                        "load_end": _loadavg(),
                    }
                    if rounds:
                        times = [r["failover_s"] for r in rounds]
                        lost_all = [r["poses_lost"] for r in rounds]
                        per_sensor = [x for r in rounds for x in r["poses_lost_per_sensor"]]
                        result["failover_s"] = {"median": round(statistics.median(times), 2),
                                                "worst": max(times), "best": min(times)}
                        result["poses_lost_per_failover"] = {
                            "median": statistics.median(lost_all), "worst": max(lost_all)}
                        result["poses_lost_per_sensor_per_failover"] = {
                            "median": statistics.median(per_sensor), "worst": max(per_sensor)}
            except BaseException:
                print(cl.logs(), file=sys.stderr)
                raise
            finally:
                cl.close()
    result["load_end"] = _loadavg()
    return result


def _pg_reachable(url: str) -> bool:
    parts = urlsplit(url)
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 5432), 1.0):
            return True
    except OSError:
        return False


def run(quick: bool = False, fleet: bool = False) -> dict[str, Any]:
    """Full: 10 kills (``ROOMPOSE_BENCH_KILLS``), a 10 s sharing window. Quick: 1 kill, 3 s.
    ``fleet``: the largest fleet instead (:mod:`roompose.benchmarks.cluster_fleet`)."""
    pg_url = os.environ.get("ROOMPOSE_BENCH_PG_URL", DEFAULT_PG_URL)
    if not _pg_reachable(pg_url):
        return {"error": f"no PostgreSQL server at {urlsplit(pg_url).netloc} "
                         "(set ROOMPOSE_BENCH_PG_URL)"}
    if fleet:
        from roompose.benchmarks import cluster_fleet

        logging.getLogger("roompose.runtime.emulator").setLevel(logging.WARNING)
        return cluster_fleet.run(pg_url, quick)
    kills = 1 if quick else int(os.environ.get("ROOMPOSE_BENCH_KILLS", "10"))
    # The emulators run in this process: their per-connection INFO lines are not figures.
    logging.getLogger("roompose.runtime.emulator").setLevel(logging.WARNING)
    return asyncio.run(_main(kills, 12, 3.0 if quick else 10.0, pg_url))


def table(result: dict[str, Any]) -> str:
    if "error" in result:
        return f"cluster: {result['error']}"
    if "fleet" in result:
        from roompose.benchmarks import cluster_fleet

        return cluster_fleet.table(result)
    r = result
    rows: list[tuple[str, str]] = [
        ("setup", f"{r['instances']} instances, {r['sensors']} sensors, lease {r['lease_s']} s "
                  f"renewed every {r['renew_every_s']} s"),
        ("load average start / end", f"{r['load_start']} / {r.get('load_end')} "
                                     f"({r.get('cpus')} CPUs, shared)"),
        ("start to 4/4/4 tracking", f"{r.get('start_s')} s"),
    ]
    if "share_delay_ms" in r:
        d = r["share_delay_ms"]
        rows.append(("cross-instance delay", f"median {d['median']} ms, p95 {d['p95']} ms, "
                                             f"max {d['max']} ms ({d['n']} poses)"))
    rows.append(("db writes / s / sensor", str(r.get("db_writes_per_s_per_sensor"))))
    for k, x in enumerate(r.get("kills", []), 1):
        rows.append((f"kill {k} ({x['victim']}, {x['sensors']} sensors)",
                     f"{x['failover_s']} s, {x['poses_lost']} poses lost, load {x['load'][0]}"))
    if "failover_s" in r:
        f, p = r["failover_s"], r["poses_lost_per_failover"]
        rows.append(("failover", f"median {f['median']} s, worst {f['worst']} s, "
                                 f"best {f['best']} s over {len(r['kills'])} kills"))
        rows.append(("poses lost per failover", f"median {p['median']}, worst {p['worst']}"))
    if "rolling_restart" in r:
        rr = r["rolling_restart"]
        rows.append(("rolling restart (3 instances)",
                     f"{rr['took_s']} s; longest gap without a fresh tracking pose "
                     f"{rr['longest_gap_s']} s (median over sensors {rr['median_longest_gap_s']} s)"))
    w = max(len(k) for k, _ in rows)
    return "\n".join(["cluster (kill -9 failover, one PostgreSQL)"]
                     + [f"  {k:<{w}}  {v}" for k, v in rows])


if __name__ == "__main__":
    print(table(run(quick="--quick" in sys.argv)))
