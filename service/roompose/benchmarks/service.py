"""Service benchmark: N emulated NAV-350s at 8 Hz through the whole service.

- The emulated devices run in a separate process (one emulator, one TCP connection per
  sensor, replaying a pre-simulated drive through the paper hall) so their CPU is not booked
  to the service; they still share the machine's cores.
- The service is the real app under uvicorn (uvloop + httptools when installed) with real
  SensorClients over loopback TCP, the worker pool and a SQLite store.
- Latency is the pose message's ``latency_ms``: telegram received → pose on the bus.
- ``GET /api/v1/poses`` throughput is measured while 64 sensors stream, with and without
  bearer tokens configured, by a keep-alive HTTP/1.1 loader in a second process (raw asyncio
  streams: an httpx client would measure itself on two cores).
- The kidnapped case: one sensor's room is a different hall, so it relocalizes every frame;
  the other sensors' p99 is compared with the same level without it.
- CPU is the service process plus its workers (from /proc); RSS and PSS likewise (PSS counts
  the library pages the processes share once: numba's and LLVM's are about 70 MB in every
  worker). CPU per frame is that CPU over the poses published in the window.
- ``--profile``: one more level of 32 sensors with cProfile in the service's main thread and
  in every worker, the self time of each function booked to a stage (decode, IPC, localize,
  message build, JSON, bus, store, HTTP, metrics, event loop) and scaled to the threads' real
  CPU from /proc (cProfile slows what it watches; the shares are what it is for). Time in the
  main process's other threads (executor feeder/result threads, decode threads) is its own row.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import multiprocessing as mp
import os
import re
import socket
import tempfile
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

SENSOR_PERIOD_S = 0.125
WARMUP_S = 4.0
#: The kidnapped sensor's room: a different hall, so no pose of the paper hall's drive fits.
WRONG_ROOM = "warehouse"
OPERATOR_TOKEN = "bench-operator-token"
#: A level gets this long beyond its own seconds before it is stopped and reported as failed
#: (start-up of 128 sessions, initial poses, shutdown).
LEVEL_SLACK_S = 120.0


# ---------------------------------------------------------------------------------------
# Emulator process


def _emulator_main(conn: Connection, frames: int, seed: int, n: int, spread: int) -> None:
    """``n`` emulated devices replaying one pre-simulated drive, their scan clocks spread
    evenly over one period (independent devices are not phase-locked), and their starts
    over the drive's first ``spread`` frames: each device is somewhere else along it,
    as vehicles of a fleet are, so one place's dear frames (a turn's joint fits) do not come
    from every sensor in the same period. With ``spread`` 0 they drive in lockstep."""
    import signal
    from collections import OrderedDict

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from roompose.runtime.emulator import NavEmulator, answer_for_frame
    from roompose.sim import DriveTrajectory, builtin_room, simulate_frames

    room = builtin_room("paper")
    traj = DriveTrajectory.through_room(room, speed=1.0, seed=seed)
    sim = simulate_frames(room, traj, frames + spread, seed=seed)
    answers = [answer_for_frame(f) for f in sim]
    # Golden-ratio steps: the first k devices (a level uses a prefix of them) are spread over
    # the whole of ``spread``, not its first k/n.
    starts = [int((i * 0.6180339887498949) % 1.0 * spread) for i in range(n)]
    # One wire cache for all devices: a frame is encoded once, not once per device, so the
    # emulators cost the shared cores little.
    wire: OrderedDict[Any, bytes] = OrderedDict()

    async def serve() -> None:
        emus = []
        for start in starts:
            emu = NavEmulator(replay=answers, cache_frames=frames + spread, mode_change_delay=0.0,
                              replay_start=start)
            emu._wire = wire
            await emu.start("127.0.0.1", 0)
            emus.append(emu)
            await asyncio.sleep(SENSOR_PERIOD_S / n)
        ports = [e.address[1] for e in emus if e.address]
        firsts = [sim[k].truth_start for k in starts]
        conn.send(("ready", ports, [(p.x, p.y, p.theta) for p in firsts]))
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        loop.add_reader(conn.fileno(), stop.set)
        await stop.wait()
        for e in emus:
            await e.stop()

    asyncio.run(serve())


class EmulatorProcess:
    def __init__(self, frames: int, n: int, seed: int = 3, spread: int = 0) -> None:
        ctx = mp.get_context("spawn")
        self._parent, child = ctx.Pipe()
        self.proc = ctx.Process(target=_emulator_main, args=(child, frames, seed, n, spread),
                                daemon=True)

    def start(self, timeout: float = 600.0) -> tuple[list[int], list[tuple[float, float, float]]]:
        """The devices' ports and the true vehicle pose at each one's first answer."""
        self.proc.start()
        if not self._parent.poll(timeout):
            raise RuntimeError("the emulator process did not start")
        _tag, ports, firsts = self._parent.recv()
        return list(ports), [(float(x), float(y), float(t)) for x, y, t in firsts]

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            self._parent.send("stop")
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()


# ---------------------------------------------------------------------------------------
# /proc helpers


def _proc_cpu_s(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_kb_field(path: str, field: str) -> float:
    """A ``Field:  N kB`` line of a /proc file, in MB (0 when the process is gone)."""
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(field):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _proc_rss_mb(pid: int) -> float:
    return _proc_kb_field(f"/proc/{pid}/status", "VmRSS:")


def _proc_pss_mb(pid: int) -> float:
    """The process's proportional set size: pages shared with other processes (the numba and
    LLVM libraries every worker maps) count once over all of them, where RSS counts them in
    each process."""
    return _proc_kb_field(f"/proc/{pid}/smaps_rollup", "Pss:")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------------------
# One load level


async def _run_level(
    n_sensors: int, seconds: float, emu_ports: list[int], firsts: list[tuple[float, float, float]],
    db_dir: Path, *, http_seconds: float = 0.0, sample_rss_every: float = 0.0,
    warmup: float = WARMUP_S, kidnapped: int = 0, tokens: bool = False, profile: bool = False,
    bridge: bool = True,
) -> dict[str, Any]:
    """One load level. ``kidnapped`` sensors (the first ones) get the wrong room; ``tokens``
    configures bearer tokens (the HTTP loader sends a viewer token); ``bridge`` is
    ``pipeline.bridge_late_frames``."""
    import httpx
    import uvicorn

    from roompose.api.app import create_app
    from roompose.commands.serve import compose
    from roompose.settings import (
        AuthSettings,
        DatabaseSettings,
        PipelineSettings,
        SensorSettings,
        Settings,
    )
    from roompose.sim import builtin_doc
    from roompose.store import RoomStore

    db = f"sqlite+aiosqlite:///{db_dir / f'bench-{n_sensors}-{kidnapped}-{tokens}.db'}"
    store = RoomStore(db)
    await store.open()
    stored = await store.ensure_room(builtin_doc("paper"), room_id="paper", source="builtin")
    wrong = await store.ensure_room(builtin_doc(WRONG_ROOM), room_id=WRONG_ROOM, source="builtin")
    await store.close()
    token = "bench-viewer-token" if tokens else None
    settings = Settings(
        database=DatabaseSettings(url=db),
        auth=AuthSettings(tokens={token: "viewer", OPERATOR_TOKEN: "operator"} if token else {}),
        sensors=[
            SensorSettings(id=_sid(i), host="127.0.0.1", port=emu_ports[i],
                           room=(wrong if i < kidnapped else stored).ref)
            for i in range(n_sensors)
        ],
        pipeline=PipelineSettings(
            ring_size=4, workers=int(os.environ.get("ROOMPOSE_BENCH_WORKERS", "0")),
            bridge_late_frames=bridge,
        ),
    )
    app = create_app(settings, running=lambda: compose(settings))
    port = _free_port()
    cfg = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error", access_log=False,
                         lifespan="on")
    server = uvicorn.Server(cfg)
    task = asyncio.create_task(server.serve())
    while not server.started:
        if task.done():
            task.result()
        await asyncio.sleep(0.05)
    svc = app.state.service
    me = os.getpid()
    base = f"http://127.0.0.1:{port}"
    out: dict[str, Any] = {"sensors": n_sensors, "seconds": seconds}
    if kidnapped:
        out["kidnapped"] = kidnapped
    headers = {"Authorization": f"Bearer {OPERATOR_TOKEN}"} if token else {}
    try:
        async with httpx.AsyncClient(base_url=base, timeout=30, headers=headers) as c:
            async def initial_pose(i: int) -> None:
                r = await c.post(f"/api/v1/sensors/{_sid(i)}/initial-pose",
                                 json=dict(zip(("x", "y", "theta"), firsts[i], strict=True)))
                r.raise_for_status()

            # All at once: one after the other, each waits for a worker that the sensors
            # already streaming keep busy, and on a slow machine 128 of them outlasted the
            # devices' drive.
            t_setup = time.monotonic()
            await asyncio.gather(*(initial_pose(i) for i in range(kidnapped, n_sensors)))
            out["initial_poses_s"] = round(time.monotonic() - t_setup, 2)
        await asyncio.sleep(warmup)
        drops0 = {sid: p.ring.dropped for sid, p in svc.pipelines.items()}
        frames0 = {sid: p.counters.frames for sid, p in svc.pipelines.items()}
        seq0 = {sid: p.seq for sid, p in svc.pipelines.items()}
        pids = [me, *svc.pool.pids()]
        cpu0 = sum(_proc_cpu_s(p) for p in pids)
        prof = await _Profiler.start(svc.pool) if profile else None
        t0 = time.monotonic()
        rss_samples: list[tuple[float, float]] = []
        if http_seconds > 0:
            out["http"] = await _http_load(port, "/api/v1/poses", http_seconds, token)
        while time.monotonic() - t0 < seconds:
            await asyncio.sleep(min(1.0, max(0.05, seconds - (time.monotonic() - t0))))
            if sample_rss_every and (not rss_samples or time.monotonic() - rss_samples[-1][0]
                                     - t0 >= sample_rss_every):
                rss_samples.append(
                    (time.monotonic() - t0, sum(_proc_rss_mb(p) for p in [me, *svc.pool.pids()]))
                )
        wall = time.monotonic() - t0
        cpu = sum(_proc_cpu_s(p) for p in [me, *svc.pool.pids()]) - cpu0
        if prof is not None:
            out["profile"] = await prof.stop()
        statuses: dict[str, int] = {}
        window = {sid: [t for t in p.timings if t.seq > seq0[sid]] for sid, p in svc.pipelines.items()}
        tim = [t for ts in window.values() for t in ts]
        if tim:
            for name, field in (("queue", "queued_s"), ("worker_roundtrip", "roundtrip_s"),
                                ("compute", "compute_s")):
                ms = 1000.0 * np.array([getattr(t, field) for t in tim])
                out[f"{name}_ms_p50_p99"] = [round(float(np.percentile(ms, q)), 2) for q in (50, 99)]
            # The localizing work itself, as the worker's thread clock saw it (decode and
            # update): what `roompose bench --only localize`'s service drive measures offline.
            cpu_ms = 1000.0 * np.array([t.cpu_s for t in tim])
            out["worker_cpu_ms_p50_mean"] = [round(float(np.median(cpu_ms)), 3), round(float(cpu_ms.mean()), 3)]
        for p in svc.pipelines.values():
            for k, v in p.counters.by_status.items():
                statuses[k] = statuses.get(k, 0) + v
        lat = [1000.0 * t.latency_s for t in tim]
        if kidnapped:
            good = {_sid(i) for i in range(kidnapped, n_sensors)}
            others = [1000.0 * t.latency_s for sid in good for t in window[sid]]
            kid = [t for sid, ts in window.items() if sid not in good for t in ts]
            if others:
                out["others_latency_ms_p99"] = round(float(np.percentile(others, 99)), 2)
            if kid:
                out["kidnapped_compute_ms_p50"] = round(float(np.percentile([1000.0 * t.compute_s for t in kid], 50)), 2)
                # What the kidnapped sensor cost the workers it shares with the others: its
                # frames outside the lane, their CPU and the dearest (the others' p99 above
                # swings with the machine by more than these frames move it).
                pinned_ms = [1000.0 * t.cpu_s for t in kid if not t.in_lane]
                out["kidnapped_on_tracking_worker"] = {
                    "frames": len(pinned_ms), "lane_frames": len(kid) - len(pinned_ms),
                    "cpu_ms": round(sum(pinned_ms), 1), "max_cpu_ms": round(max(pinned_ms, default=0.0), 1),
                }
        frames = sum(p.counters.frames - frames0[sid] for sid, p in svc.pipelines.items())
        drops = sum(p.ring.dropped - drops0[sid] for sid, p in svc.pipelines.items())
        arr = np.asarray(lat) if lat else np.zeros(1)
        out.update(
            frames=frames,
            frames_per_s=round(frames / wall, 1),
            expected_per_s=round(n_sensors / SENSOR_PERIOD_S, 1),
            poses=len(lat),
            drops=drops,
            latency_ms_p50=round(float(np.percentile(arr, 50)), 2),
            latency_ms_p99=round(float(np.percentile(arr, 99)), 2),
            latency_ms_max=round(float(arr.max()), 2),
            statuses=statuses,
            cpu_percent=round(100.0 * cpu / wall, 1),
            cpu_ms_per_frame=round(1000.0 * cpu / max(len(lat), 1), 3),
            rss_mb=round(sum(_proc_rss_mb(p) for p in [me, *svc.pool.pids()]), 1),
            pss_mb=round(sum(_proc_pss_mb(p) for p in [me, *svc.pool.pids()]), 1),
            workers=_n_workers(svc.pool),
            # since the service started: moves to and from the search lane, workers replaced
            lane_moves=int(getattr(svc.pool, "moves", 0)),
            worker_restarts=int(getattr(svc.pool, "restarts", 0)),
            late_drops=sum(_late(p) for p in svc.pipelines.values()),
            bridged=sum(int(getattr(p.counters, "bridged", 0)) for p in svc.pipelines.values()),
        )
        if prof is not None and "profile" in out:
            out["profile"] = _profile_table(out["profile"], len(lat))
        if rss_samples:
            out["rss_samples"] = [(round(t, 1), round(r, 1)) for t, r in rss_samples]
    finally:
        server.should_exit = True
        with contextlib.suppress(Exception):
            await asyncio.wait_for(task, 30)
    return out


def _late(p: Any) -> int:
    return int(getattr(p.counters, "late", 0))


def _sid(i: int) -> str:
    return f"s{i:03d}"


def _loader_main(conn: Connection, port: int, path: str, seconds: float, token: str | None,
                 connections: int) -> None:
    """Keep-alive GETs on ``connections`` sockets for ``seconds``; sends (ok, other, wall)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    req = f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}\r\n".encode()
    counts = {"ok": 0, "other": 0}

    async def one(end: float) -> None:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        try:
            while time.monotonic() < end:
                writer.write(req)
                head = await reader.readuntil(b"\r\n\r\n")
                m = re.search(rb"(?i)content-length:\s*(\d+)", head)
                await reader.readexactly(int(m.group(1)) if m else 0)
                counts["ok" if head.startswith(b"HTTP/1.1 200") else "other"] += 1
        finally:
            writer.close()

    async def main() -> float:
        t0 = time.monotonic()
        await asyncio.gather(*(one(t0 + seconds) for _ in range(connections)))
        return time.monotonic() - t0

    try:
        import uvloop

        wall = uvloop.run(main())
    except ImportError:
        wall = asyncio.run(main())
    conn.send((counts["ok"], counts["other"], wall))


async def _http_load(port: int, path: str, seconds: float, token: str | None) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    conns = 16
    proc = ctx.Process(target=_loader_main, args=(child, port, path, seconds, token, conns),
                       daemon=True)
    proc.start()
    try:
        ok, other, wall = await asyncio.to_thread(_recv, parent, seconds + 60)
    finally:
        proc.join(10)
        if proc.is_alive():
            proc.kill()
    return {
        "tool": f"keep-alive asyncio loader, 1 process, {conns} connections",
        "tokens": token is not None,
        "requests_per_s": round(ok / wall, 1),
        "non_2xx": other,
    }


def _recv(conn: Connection, timeout: float) -> Any:
    if not conn.poll(timeout):
        raise RuntimeError("the HTTP loader did not report")
    return conn.recv()


# ---------------------------------------------------------------------------------------
# Profile: cProfile self time by stage, scaled to the real CPU of the profiled threads

#: (stage, substrings of a code object's file name); first match wins.
STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("bench harness", ("roompose/benchmarks/", "cProfile", "profile.py")),
    ("decode", ("roompose/nav350/", "roompose/runtime/sensor.py", "roompose/runtime/ring.py")),
    ("localize", ("roompose/core/",)),
    ("IPC", ("roompose/runtime/workers.py", "multiprocessing/", "concurrent/futures/",
             "pickle", "copyreg")),
    ("message build", ("roompose/posemsg.py", "roompose/runtime/pipeline.py", "roompose/poses/")),
    ("JSON", ("json/", "orjson")),
    ("bus", ("roompose/runtime/bus.py",)),
    ("store", ("roompose/store/", "sqlalchemy/", "aiosqlite/", "sqlite3/")),
    ("metrics", ("prometheus_client/", "roompose/runtime/metrics.py")),
    ("HTTP", ("fastapi/", "starlette/", "uvicorn/", "httptools/", "h11/", "pydantic",
              "roompose/api/", "anyio/")),
    ("event loop", ("asyncio/", "uvloop/", "selectors.py", "socket.py", "threading.py")),
)
#: Built-in functions (file ``~``) named like these are their own stage wherever called.
BUILTIN_STAGES = (("pickle", "IPC"), ("_json", "JSON"), ("json", "JSON"),
                  ("recv", "IPC"), ("send", "IPC"), ("poll", "event loop"),
                  ("select", "event loop"), ("epoll", "event loop"))

StatKey = tuple[str, int, str]


def _stage_of_code(key: StatKey) -> str:
    path = key[0].replace("\\", "/")
    for stage, parts in STAGES:
        if any(part in path for part in parts):
            return stage
    return "other"


def _booked(stats: dict[StatKey, tuple[Any, ...]]) -> dict[str, float]:
    """Self time per stage; a built-in's time goes to its caller's stage (numpy called by the
    localizer is localizing) unless the built-in names its own stage (pickle, json)."""
    out: dict[str, float] = {}
    for key, (_cc, _nc, tt, _ct, callers) in stats.items():
        if key[0] != "~":
            st = _stage_of_code(key)
            out[st] = out.get(st, 0.0) + tt
            continue
        named = next((st for word, st in BUILTIN_STAGES if word in key[2]), None)
        if named is not None or not callers:
            st = named or "other"
            out[st] = out.get(st, 0.0) + tt
            continue
        for caller, cstats in callers.items():
            st = _stage_of_code(caller) if caller[0] != "~" else "other"
            out[st] = out.get(st, 0.0) + float(cstats[2])
    return out


def _thread_cpu_s(pid: int) -> tuple[float, float]:
    """(main thread, all other threads) CPU seconds of ``pid``."""
    main = other = 0.0
    tck = os.sysconf("SC_CLK_TCK")
    with contextlib.suppress(OSError):
        for task in Path(f"/proc/{pid}/task").iterdir():
            try:
                f = (task / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            s = (int(f[11]) + int(f[12])) / tck
            if int(task.name) == pid:
                main += s
            else:
                other += s
    return main, other


def _n_workers(pool: Any) -> int:
    return int(getattr(pool, "total", pool.n))  # tracking workers plus the search lane


class _Profiler:
    """cProfile in this process's main thread and in each worker for one window."""

    def __init__(self, pool: Any) -> None:
        import cProfile

        self.pool = pool
        # Thread CPU time, not wall time: a thread blocked in a read costs nothing.
        self.prof = cProfile.Profile(time.thread_time_ns, 1e-9)
        self.me = os.getpid()
        self.wpids = list(pool.pids())
        self.cpu0 = {p: _thread_cpu_s(p) for p in [self.me, *self.wpids]}

    @classmethod
    async def start(cls, pool: Any) -> _Profiler:
        from roompose.runtime import workers as W

        for i in range(_n_workers(pool)):
            await pool.call_worker(i, W.ProfileStart())
        self = cls(pool)
        self.prof.enable()
        return self

    async def stop(self) -> dict[str, Any]:
        from roompose.runtime import workers as W

        self.prof.disable()
        worker_stats = [await self.pool.call_worker(i, W.ProfileStop())
                        for i in range(_n_workers(self.pool))]
        cpu1 = {p: _thread_cpu_s(p) for p in [self.me, *self.wpids]}
        d = {p: (cpu1[p][0] - self.cpu0[p][0], cpu1[p][1] - self.cpu0[p][1]) for p in cpu1}
        self.prof.create_stats()
        main = _booked(self.prof.stats)
        workers: dict[str, float] = {}
        for st in worker_stats:
            for k, v in _booked(st).items():
                workers[k] = workers.get(k, 0.0) + v
        return {
            "main_booked_s": main,
            "workers_booked_s": workers,
            "main_thread_cpu_s": d[self.me][0],
            "main_other_threads_cpu_s": d[self.me][1],
            "workers_cpu_s": sum(d[p][0] + d[p][1] for p in self.wpids),
        }


def _profile_table(raw: dict[str, Any], poses: int) -> dict[str, Any]:
    """Per stage: µs of real CPU per pose, the booked self time scaled to the thread's CPU."""
    n = max(poses, 1)
    rows: list[dict[str, Any]] = []
    for where, booked, cpu in (
        ("service main thread", raw["main_booked_s"], raw["main_thread_cpu_s"]),
        ("workers", raw["workers_booked_s"], raw["workers_cpu_s"]),
    ):
        total = sum(v for k, v in booked.items() if k != "bench harness") or 1.0
        for stage, v in sorted(booked.items(), key=lambda kv: -kv[1]):
            if stage == "bench harness":
                continue
            rows.append({"process": where, "stage": stage,
                         "share": round(v / total, 3),
                         "us_per_frame": round(1e6 * cpu * v / total / n, 1)})
    rows.append({"process": "service other threads", "stage": "executor / decode threads",
                 "share": 1.0,
                 "us_per_frame": round(1e6 * raw["main_other_threads_cpu_s"] / n, 1)})
    return {"rows": rows, "poses": poses,
            "cpu_ms_per_frame": round(1e3 * (raw["main_thread_cpu_s"]
                                              + raw["main_other_threads_cpu_s"]
                                              + raw["workers_cpu_s"]) / n, 3)}


# ---------------------------------------------------------------------------------------


def _cases(quick: bool) -> set[str]:
    """The cases besides the levels: ``ROOMPOSE_BENCH_CASES`` (default all); a quick run
    always has the HTTP one (it is its only level)."""
    raw = os.environ.get("ROOMPOSE_BENCH_CASES", "kidnapped,http,unbridged")
    cases = {c.strip() for c in raw.split(",") if c.strip()}
    return cases | {"http"} if quick else cases


async def _main(quick: bool, soak_s: float, profile: bool) -> dict[str, Any]:
    if quick:
        # One short level with the HTTP load inside it: a smoke run of a few seconds.
        levels: list[int] = []
        seconds, http_s, warmup, http_n, kid_n = 2.0, 2.0, 1.5, 2, 2
    else:
        levels = [int(x) for x in os.environ.get(
            "ROOMPOSE_BENCH_LEVELS", "32,64,128").split(",") if x.strip()]
        seconds, http_s, warmup, http_n, kid_n = 20.0, 8.0, WARMUP_S, 64, 32
    cases = _cases(quick)
    # Each connection replays the drive from its start and hangs up at its end: long enough
    # for a level that starts slowly (128 sessions on a loaded machine), so no level sees its
    # devices hang up mid-window.
    longest = max(seconds + warmup + http_s, soak_s + warmup) + 65
    spread_s = _drive_spread_s()
    emu = EmulatorProcess(frames=int(longest / SENSOR_PERIOD_S), n=max([*levels, http_n, kid_n]),
                          spread=int(spread_s / SENSOR_PERIOD_S))
    port, firsts = await asyncio.to_thread(emu.start)
    results: dict[str, Any] = {"levels": [], "quick": quick, "cpus": os.cpu_count(),
                               "load_before": _loadavg(), "drive_spread_s": spread_s}
    try:
        with tempfile.TemporaryDirectory() as d:
            async def level(n: int, secs: float, **kw: Any) -> dict[str, Any]:
                # A level that breaks (a 128-sensor level on a saturated machine) is a
                # figure too; it must not take the other levels' figures with it, nor hang
                # the run: a level whose event loop cannot keep up is stopped after a bound.
                bound = secs + kw.get("http_seconds", 0.0) + warmup + LEVEL_SLACK_S
                try:
                    return await asyncio.wait_for(
                        _run_level(n, secs, port, firsts, Path(d), warmup=warmup, **kw), bound
                    )
                except TimeoutError:
                    return {"sensors": n, "error": f"not finished within {bound:g} s"}
                except Exception as exc:
                    return {"sensors": n, "error": f"{type(exc).__name__}: {exc}"}

            for n in levels:
                results["levels"].append(await level(n, seconds))
            if "unbridged" in cases and levels:  # the figures before bridge_late_frames
                results["unbridged"] = await level(levels[0], seconds, bridge=False)
            if "kidnapped" in cases:
                results["kidnapped"] = await level(kid_n, seconds, kidnapped=1)
            if "http" in cases:
                results["http"] = await level(http_n, http_s, http_seconds=http_s)
                results["http_tokens"] = await level(http_n, http_s, http_seconds=http_s,
                                                     tokens=True)
            if quick:
                results["levels"].append(results["http"])
            if profile:
                results["profile"] = await level(kid_n, seconds, profile=True)
            if soak_s > 0:
                results["soak"] = await level(16, soak_s, sample_rss_every=30.0)
    finally:
        await asyncio.to_thread(emu.stop)
    ok = [lv for lv in results["levels"] if "error" not in lv and lv["drops"] == 0
          and lv["late_drops"] == 0
          and lv["latency_ms_p50"] <= 5.0 and lv["latency_ms_p99"] <= 20.0]
    results["max_sensors_meeting_target"] = max((lv["sensors"] for lv in ok), default=0)
    results["load_after"] = _loadavg()
    return results


def _drive_spread_s() -> float:
    """Seconds of the drive over which the devices' starts are spread
    (``ROOMPOSE_BENCH_SPREAD_S``, default 60; 0: every device drives it in lockstep, as the
    bench did before 2026-12-25)."""
    return float(os.environ.get("ROOMPOSE_BENCH_SPREAD_S", "60") or 0)


def _loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def run(quick: bool = False, profile: bool = False) -> dict[str, Any]:
    """``quick``: 2 sensors for a few seconds (HTTP load included). Full: 32, 64, 128 sensors
    (``ROOMPOSE_BENCH_LEVELS``) for 20 s each, a kidnapped sensor among 32, the HTTP load at 64
    sensors with and without tokens, the first level again with late frames only dropped
    (``unbridged``); ``profile`` adds a profiled 32-sensor level; a 10-minute RSS soak at 16
    sensors with ROOMPOSE_BENCH_SOAK_S=600. ``ROOMPOSE_BENCH_CASES`` picks the cases besides
    the levels (default ``kidnapped,http,unbridged``; empty: the levels only)."""
    soak = float(os.environ.get("ROOMPOSE_BENCH_SOAK_S", "0") or 0)
    runner_kw: dict[str, Any] = {}
    try:
        import uvloop

        runner_kw["loop_factory"] = uvloop.new_event_loop
    except ImportError:
        pass
    with asyncio.Runner(**runner_kw) as r:
        return r.run(_main(quick, soak, profile))


def _pair(v: Any) -> str:
    return "-" if not v else f"{v[0]} / {v[1]}"


def _level_rows(result: dict[str, Any]) -> list[str]:
    """The table of levels, and the unbridged case's row below it."""
    rows = ["sensors  frames/s (expected)  drops  late (bridged)  p50 ms  p99 ms  max ms  CPU %  "
            "CPU ms/frame  worker CPU med/mean  RSS MB  PSS MB"]
    unbridged = result.get("unbridged")
    named = [("", lv) for lv in result.get("levels", [])]
    for label, lv in named + ([("late frames only dropped:", unbridged)] if unbridged else []):
        if label:
            rows.append(label)
        if "error" in lv:
            rows.append(f"{lv['sensors']:>7}  failed: {lv['error']}")
            continue
        late = f"{lv.get('late_drops', 0)} ({lv.get('bridged', 0)})"
        rows.append(
            f"{lv['sensors']:>7}  {lv['frames_per_s']:>8} ({lv['expected_per_s']:>6})  "
            f"{lv['drops']:>5}  {late:>14}  {lv['latency_ms_p50']:>6}  "
            f"{lv['latency_ms_p99']:>6}  {lv['latency_ms_max']:>6}  {lv['cpu_percent']:>5}  "
            f"{lv.get('cpu_ms_per_frame', '-'):>12}  {_pair(lv.get('worker_cpu_ms_p50_mean')):>18}  "
            f"{lv['rss_mb']:>6}  {lv.get('pss_mb', '-'):>6}"
        )
    return rows


def table(result: dict[str, Any]) -> str:
    rows = [f"load average before {result.get('load_before')}, after {result.get('load_after')} "
            f"({result.get('cpus')} CPUs, shared with whatever else runs); devices spread over "
            f"{result.get('drive_spread_s', 0)} s of the drive", *_level_rows(result)]
    if result.get("quick"):
        # 2 sensors for 2 s cannot say how many sensors meet the target; a 0 here read as one.
        rows.append("quick run (2 sensors, 2 s): a smoke test, no capacity figure; "
                    "run without --quick for the max sensors meeting p50<=5 ms, p99<=20 ms")
    else:
        rows.append(f"max sensors with p50<=5 ms, p99<=20 ms, no drops: "
                    f"{result.get('max_sensors_meeting_target')}")
    k = result.get("kidnapped")
    if k and "error" in k:
        rows.append(f"kidnapped: failed: {k['error']}")
    elif k:
        base = next((lv for lv in result.get("levels", [])
                     if lv["sensors"] == k["sensors"] and "error" not in lv), None)
        rows.append(
            f"kidnapped: 1 of {k['sensors']} sensors in the wrong room (compute p50 "
            f"{k.get('kidnapped_compute_ms_p50')} ms): the others' p99 "
            f"{k.get('others_latency_ms_p99')} ms"
            + (f" vs {base['latency_ms_p99']} ms without it" if base else "")
            + f"; drops {k['drops']}, late {k.get('late_drops', 0)}"
        )
        pinned = k.get("kidnapped_on_tracking_worker")
        if pinned:
            rows.append(
                f"  its frames on its tracking worker: {pinned['frames']} ({pinned['cpu_ms']} ms of CPU, "
                f"the dearest {pinned['max_cpu_ms']} ms), in the search lane: {pinned['lane_frames']}"
            )
    for key in ("http", "http_tokens"):
        h = result.get(key, {})
        if "error" in h:
            rows.append(f"{key}: failed: {h['error']}")
        elif h.get("http"):
            hh = h["http"]
            rows.append(f"GET /api/v1/poses with {h['sensors']} sensors streaming, tokens "
                        f"{'on' if hh.get('tokens') else 'off'}: {hh.get('requests_per_s')} "
                        f"req/s ({hh.get('tool')}, non-2xx {hh.get('non_2xx', 0)}); pipeline "
                        f"p99 {h['latency_ms_p99']} ms, drops {h['drops']}")
    prof = (result.get("profile") or {}).get("profile")
    if prof:
        rows.append(f"profile, {result['profile']['sensors']} sensors ({prof['poses']} poses, {prof['cpu_ms_per_frame']} ms "
                    "CPU per frame while profiled):")
        rows.append("  process                 stage               share   µs/frame")
        for r in prof["rows"]:
            rows.append(f"  {r['process']:<22}  {r['stage']:<18}  {r['share']:>5.3f}  "
                        f"{r['us_per_frame']:>8}")
    s = result.get("soak")
    if s and s.get("rss_samples"):
        rss = [r for _t, r in s["rss_samples"]]
        rows.append(f"soak {s['seconds']:.0f} s at 16 sensors: RSS {min(rss)}..{max(rss)} MB "
                    f"({100 * (max(rss) - min(rss)) / max(min(rss), 1):.1f} % spread)")
    return "\n".join(rows)


if __name__ == "__main__":
    res = run(quick=bool(os.environ.get("QUICK")))
    print(table(res))
    print(json.dumps(res, indent=1)[:6000])
