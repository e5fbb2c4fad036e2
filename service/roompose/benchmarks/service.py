"""Service benchmark: N emulated NAV-350s at 8 Hz through the whole service.

- The emulated devices run in a separate process (one emulator, one TCP connection per
  sensor, replaying a pre-simulated drive through the paper hall) so their CPU is not booked
  to the service; they still share the machine's cores.
- The service is the real app under uvicorn (uvloop + httptools when installed) with real
  SensorClients over loopback TCP, the worker pool and a SQLite store.
- Latency is the pose message's ``latency_ms``: telegram received → pose on the bus.
- ``GET /api/v1/poses`` throughput is measured with ``wrk`` on loopback while 16 sensors
  stream; without wrk an httpx loader is used and the result says so.
- CPU is the service process plus its workers (from /proc); RSS likewise.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import multiprocessing as mp
import os
import re
import shutil
import socket
import tempfile
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

SENSOR_PERIOD_S = 0.125
WARMUP_S = 4.0


# ---------------------------------------------------------------------------------------
# Emulator process


def _emulator_main(conn: Connection, frames: int, seed: int, n: int) -> None:
    """``n`` emulated devices replaying one pre-simulated drive, their scan clocks spread
    evenly over one period (independent devices are not phase-locked)."""
    import signal
    from collections import OrderedDict

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from roompose.runtime.emulator import NavEmulator, answer_for_frame
    from roompose.sim import DriveTrajectory, builtin_room, simulate_frames

    room = builtin_room("paper")
    traj = DriveTrajectory.through_room(room, speed=1.0, seed=seed)
    sim = simulate_frames(room, traj, frames, seed=seed)
    answers = [answer_for_frame(f) for f in sim]
    first = sim[0].truth_start
    # One wire cache for all devices: a frame is encoded once, not once per device, so the
    # emulators cost the shared cores little.
    wire: OrderedDict[Any, bytes] = OrderedDict()

    async def serve() -> None:
        emus = []
        for _ in range(n):
            emu = NavEmulator(replay=answers, cache_frames=frames, mode_change_delay=0.0)
            emu._wire = wire
            await emu.start("127.0.0.1", 0)
            emus.append(emu)
            await asyncio.sleep(SENSOR_PERIOD_S / n)
        ports = [e.address[1] for e in emus if e.address]
        conn.send(("ready", ports, (first.x, first.y, first.theta)))
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        loop.add_reader(conn.fileno(), stop.set)
        await stop.wait()
        for e in emus:
            await e.stop()

    asyncio.run(serve())


class EmulatorProcess:
    def __init__(self, frames: int, n: int, seed: int = 3) -> None:
        ctx = mp.get_context("spawn")
        self._parent, child = ctx.Pipe()
        self.proc = ctx.Process(target=_emulator_main, args=(child, frames, seed, n), daemon=True)

    def start(self, timeout: float = 600.0) -> tuple[list[int], tuple[float, float, float]]:
        self.proc.start()
        if not self._parent.poll(timeout):
            raise RuntimeError("the emulator process did not start")
        _tag, ports, first = self._parent.recv()
        return list(ports), (float(first[0]), float(first[1]), float(first[2]))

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


def _proc_rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------------------
# One load level


async def _run_level(
    n_sensors: int, seconds: float, emu_ports: list[int], first: tuple[float, float, float],
    db_dir: Path, *, http_seconds: float = 0.0, sample_rss_every: float = 0.0,
    warmup: float = WARMUP_S,
) -> dict[str, Any]:
    import httpx
    import uvicorn

    from roompose.api.app import create_app
    from roompose.commands.serve import compose
    from roompose.settings import DatabaseSettings, PipelineSettings, SensorSettings, Settings
    from roompose.sim import builtin_doc
    from roompose.store import RoomStore

    db = f"sqlite+aiosqlite:///{db_dir / f'bench-{n_sensors}.db'}"
    store = RoomStore(db)
    await store.open()
    stored = await store.ensure_room(builtin_doc("paper"), room_id="paper", source="builtin")
    await store.close()
    settings = Settings(
        database=DatabaseSettings(url=db),
        sensors=[
            SensorSettings(id=f"s{i:02d}", host="127.0.0.1", port=emu_ports[i], room=stored.ref)
            for i in range(n_sensors)
        ],
        pipeline=PipelineSettings(
            ring_size=4, workers=int(os.environ.get("ROOMPOSE_BENCH_WORKERS", "0"))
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
    try:
        async with httpx.AsyncClient(base_url=base, timeout=30) as c:
            for i in range(n_sensors):
                await c.post(f"/api/v1/sensors/s{i:02d}/initial-pose",
                             json={"x": first[0], "y": first[1], "theta": first[2]})
        await asyncio.sleep(warmup)
        drops0 = {sid: p.ring.dropped for sid, p in svc.pipelines.items()}
        frames0 = {sid: p.counters.frames for sid, p in svc.pipelines.items()}
        seq0 = {sid: p.seq for sid, p in svc.pipelines.items()}
        pids = [me, *svc.pool.pids()]
        cpu0 = sum(_proc_cpu_s(p) for p in pids)
        t0 = time.monotonic()
        rss_samples: list[tuple[float, float]] = []
        if http_seconds > 0:
            out["http"] = await _http_load(base + "/api/v1/poses", http_seconds)
        while time.monotonic() - t0 < seconds:
            await asyncio.sleep(min(1.0, max(0.05, seconds - (time.monotonic() - t0))))
            if sample_rss_every and (not rss_samples or time.monotonic() - rss_samples[-1][0]
                                     - t0 >= sample_rss_every):
                rss_samples.append(
                    (time.monotonic() - t0, sum(_proc_rss_mb(p) for p in [me, *svc.pool.pids()]))
                )
        wall = time.monotonic() - t0
        cpu = sum(_proc_cpu_s(p) for p in [me, *svc.pool.pids()]) - cpu0
        statuses: dict[str, int] = {}
        tim = [t for sid, p in svc.pipelines.items() for t in p.timings if t[0] > seq0[sid]]
        if tim:
            ta = np.asarray(tim)[:, 1:] * 1000.0
            for col, name in enumerate(("queue", "worker_roundtrip", "compute")):
                out[f"{name}_ms_p50_p99"] = [
                    round(float(np.percentile(ta[:, col], q)), 2) for q in (50, 99)
                ]
        for p in svc.pipelines.values():
            for k, v in p.counters.by_status.items():
                statuses[k] = statuses.get(k, 0) + v
        lat = [1000.0 * t[4] for t in tim]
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
            rss_mb=round(sum(_proc_rss_mb(p) for p in [me, *svc.pool.pids()]), 1),
            workers=svc.pool.n,
        )
        if rss_samples:
            out["rss_samples"] = [(round(t, 1), round(r, 1)) for t, r in rss_samples]
    finally:
        server.should_exit = True
        with contextlib.suppress(Exception):
            await asyncio.wait_for(task, 30)
    return out


async def _http_load(url: str, seconds: float) -> dict[str, Any]:
    wrk = shutil.which("wrk")
    if wrk:
        proc = await asyncio.create_subprocess_exec(
            wrk, "-t1", "-c32", f"-d{max(1, int(seconds))}s", "--latency", url,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        )
        text = (await proc.communicate())[0].decode()
        m = re.search(r"Requests/sec:\s+([\d.]+)", text)
        non2xx = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", text)
        p50 = re.search(r"50%\s+([\d.]+)(\w+)", text)
        return {
            "tool": "wrk -t1 -c32",
            "requests_per_s": float(m.group(1)) if m else None,
            "non_2xx": int(non2xx.group(1)) if non2xx else 0,
            "p50": f"{p50.group(1)}{p50.group(2)}" if p50 else None,
        }
    import httpx

    done = 0
    end = time.monotonic() + seconds

    async def worker(c: httpx.AsyncClient) -> None:
        nonlocal done
        while time.monotonic() < end:
            r = await c.get(url)
            done += r.status_code == 200

    async with httpx.AsyncClient(limits=httpx.Limits(max_connections=16)) as c:
        t0 = time.monotonic()
        await asyncio.gather(*(worker(c) for _ in range(16)))
        wall = time.monotonic() - t0
    return {"tool": "httpx (wrk not installed)", "requests_per_s": round(done / wall, 1)}


# ---------------------------------------------------------------------------------------


async def _main(quick: bool, soak_s: float) -> dict[str, Any]:
    if quick:
        # One short level with the HTTP load inside it: a smoke run of a few seconds.
        levels: list[int] = []
        seconds, http_s, warmup, http_n = 2.0, 2.0, 1.5, 2
    else:
        levels = [int(x) for x in os.environ.get(
            "ROOMPOSE_BENCH_LEVELS", "8,16,24,32").split(",") if x.strip()]
        seconds, http_s, warmup, http_n = 30.0, 10.0, WARMUP_S, 16
    longest = max(seconds + warmup + http_s, soak_s + warmup) + 5
    emu = EmulatorProcess(frames=int(longest / SENSOR_PERIOD_S), n=max([*levels, http_n]))
    port, first = await asyncio.to_thread(emu.start)
    results: dict[str, Any] = {"levels": [], "quick": quick, "cpus": os.cpu_count()}
    try:
        with tempfile.TemporaryDirectory() as d:
            for n in levels:
                results["levels"].append(
                    await _run_level(n, seconds, port, first, Path(d), warmup=warmup)
                )
            results["http"] = await _run_level(http_n, http_s, port, first, Path(d),
                                               http_seconds=http_s, warmup=warmup)
            if quick:
                results["levels"].append(results["http"])
            if soak_s > 0:
                results["soak"] = await _run_level(16, soak_s, port, first, Path(d),
                                                   sample_rss_every=30.0, warmup=warmup)
    finally:
        await asyncio.to_thread(emu.stop)
    ok = [lv for lv in results["levels"] if lv["drops"] == 0 and lv["latency_ms_p50"] <= 5.0
          and lv["latency_ms_p99"] <= 20.0]
    results["max_sensors_meeting_target"] = max((lv["sensors"] for lv in ok), default=0)
    return results


def run(quick: bool = False) -> dict[str, Any]:
    """``quick``: 2 sensors for a few seconds (HTTP load included). Full: 8..32 sensors for 30 s each, the
    HTTP load at 16 sensors; a 10-minute RSS soak at 16 sensors with ROOMPOSE_BENCH_SOAK_S=600."""
    soak = float(os.environ.get("ROOMPOSE_BENCH_SOAK_S", "0") or 0)
    runner_kw: dict[str, Any] = {}
    try:
        import uvloop

        runner_kw["loop_factory"] = uvloop.new_event_loop
    except ImportError:
        pass
    with asyncio.Runner(**runner_kw) as r:
        return r.run(_main(quick, soak))


def table(result: dict[str, Any]) -> str:
    rows = ["sensors  frames/s (expected)  drops  p50 ms  p99 ms  max ms  CPU %  RSS MB"]
    for lv in result.get("levels", []):
        rows.append(
            f"{lv['sensors']:>7}  {lv['frames_per_s']:>8} ({lv['expected_per_s']:>6})  "
            f"{lv['drops']:>5}  {lv['latency_ms_p50']:>6}  {lv['latency_ms_p99']:>6}  "
            f"{lv['latency_ms_max']:>6}  {lv['cpu_percent']:>5}  {lv['rss_mb']:>6}"
        )
    if result.get("quick"):
        # 2 sensors for 2 s cannot say how many sensors meet the target; a 0 here read as one.
        rows.append("quick run (2 sensors, 2 s): a smoke test, no capacity figure; "
                    "run without --quick for the max sensors meeting p50<=5 ms, p99<=20 ms")
    else:
        rows.append(f"max sensors with p50<=5 ms, p99<=20 ms, no drops: "
                    f"{result.get('max_sensors_meeting_target')}")
    h = result.get("http", {})
    if h.get("http"):
        hh = h["http"]
        rows.append(f"GET /api/v1/poses with {h['sensors']} sensors streaming: "
                    f"{hh.get('requests_per_s')} req/s ({hh.get('tool')}, p50 {hh.get('p50')}, "
                    f"non-2xx {hh.get('non_2xx', 0)}); pipeline p99 {h['latency_ms_p99']} ms, "
                    f"drops {h['drops']}")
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
