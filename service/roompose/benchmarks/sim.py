"""Simulator and emulator speed.

- frame simulation time of one 1440-beam NAV-350 frame (driving, motion during the scan,
  footprint / mixed pixels, reflectors, device pose) per built-in scene; target ≤ 5 ms for
  the paper's hall;
- emulator CPU per client at 8 Hz: the emulator runs on its own event loop in a thread and
  its thread CPU time is measured while N clients poll ``mNPOSGetData 1 2`` over loopback TCP
  (frames are simulated once per scan and encoded once per dialect, whatever N is).
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import numpy as np

from roompose import nav350
from roompose.runtime.emulator import NavEmulator
from roompose.sim import BUILTIN_SCENES, DriveTrajectory, FrameSimulator, builtin_room

TARGET_FRAME_MS = 5.0


def _frame_times(scene: str, people: int, frames: int) -> dict[str, float]:
    room = builtin_room(scene)
    sim = FrameSimulator(room, DriveTrajectory.through_room(room, seed=0), seed=1, people=people)
    sim.frame(0)  # warm-up: first-call allocations
    wall = np.empty(frames)
    cpu = np.empty(frames)
    for k in range(frames):
        c0, t0 = time.thread_time(), time.perf_counter()
        sim.frame(k + 1)
        wall[k] = time.perf_counter() - t0
        cpu[k] = time.thread_time() - c0
    wall *= 1e3
    cpu *= 1e3
    # CPU time is reported beside wall time: on a shared machine it is the steadier figure.
    return {"median_ms": float(np.median(wall)), "p99_ms": float(np.percentile(wall, 99)),
            "cpu_median_ms": float(np.median(cpu))}


async def _poller(host: str, port: int, dialect: nav350.Dialect, stop: asyncio.Event,
                  counts: list[int]) -> None:
    reader, writer = await asyncio.open_connection(host, port)
    framer = nav350.Framer(dialect)
    pending: list[nav350.Telegram] = []

    async def call(msg: nav350.Message, n: int) -> None:
        writer.write(nav350.encode(msg, dialect))
        got = 0
        while got < n:
            while not pending:
                data = await reader.read(65536)
                if not data:
                    raise ConnectionResetError("emulator closed the connection")
                pending.extend(framer.feed(data))
            pending.pop(0)
            got += 1

    await call(nav350.SetAccessModeRequest(), 1)
    await call(nav350.ChangeStateRequest(nav350.MODE_NAVIGATION), 2)
    while not stop.is_set():
        await call(nav350.GetPoseDataRequest(1, 2), 2)
        counts.append(1)
    writer.close()


def _emulator_cpu(clients: int, seconds: float) -> dict[str, float]:
    room = builtin_room("paper")
    emu = NavEmulator(room, DriveTrajectory.through_room(room, seed=0), seed=1)
    ready = threading.Event()
    done = threading.Event()
    out: dict[str, float] = {}
    addr: list[tuple[str, int]] = []

    def serve() -> None:
        async def main() -> None:
            addr.append(await emu.start("127.0.0.1", 0))
            ready.set()
            await asyncio.sleep(0.3)  # let the clients log in before measuring
            c0, w0 = time.thread_time(), time.perf_counter()
            await asyncio.get_running_loop().run_in_executor(None, done.wait)
            out["cpu_s"] = time.thread_time() - c0
            out["wall_s"] = time.perf_counter() - w0
            await emu.stop()

        asyncio.run(main())

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    ready.wait(10)

    async def drive() -> int:
        stop = asyncio.Event()
        counts: list[int] = []
        dialects: tuple[nav350.Dialect, ...] = ("A", "B")
        tasks = [asyncio.create_task(_poller(*addr[0], dialects[i % 2], stop, counts))
                 for i in range(clients)]
        await asyncio.sleep(0.3 + seconds)
        done.set()
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
        return len(counts)

    answers = asyncio.run(drive())
    th.join(10)
    load = out["cpu_s"] / out["wall_s"]
    return {"clients": clients, "seconds": round(out["wall_s"], 2), "answers": answers,
            "cpu_percent": 100.0 * load, "cpu_percent_per_client": 100.0 * load / clients,
            "rate_hz_per_client": answers / (seconds + 0.3) / clients}


def run(quick: bool = False) -> dict[str, Any]:
    frames = 20 if quick else 400
    res: dict[str, Any] = {"target_frame_ms": TARGET_FRAME_MS, "frames": frames, "scenes": {}}
    for scene in BUILTIN_SCENES:
        res["scenes"][scene] = _frame_times(scene, 0, frames)
    res["scenes"]["paper+3 people"] = _frame_times("paper", 3, frames)
    res["frame_ok"] = res["scenes"]["paper"]["median_ms"] <= TARGET_FRAME_MS
    res["emulator"] = [_emulator_cpu(n, 0.75 if quick else 10.0) for n in ((1, 2) if quick else (1, 4, 8))]
    return res


def table(result: dict[str, Any]) -> str:
    lines = [f"sim: one 1440-beam frame (target ≤ {result['target_frame_ms']:g} ms for paper)",
             f"  {'scene':<18}{'median ms':>10}{'p99 ms':>10}{'CPU ms':>9}"]
    for name, r in result["scenes"].items():
        lines.append(f"  {name:<18}{r['median_ms']:>10.2f}{r['p99_ms']:>10.2f}"
                     f"{r['cpu_median_ms']:>9.2f}")
    lines.append("emulator CPU at 8 Hz (paper hall, mNPOSGetData 1 2, CoLa A/B alternating)")
    lines.append(f"  {'clients':>7}{'CPU %':>8}{'CPU %/client':>14}{'Hz/client':>11}")
    for r in result["emulator"]:
        lines.append(f"  {r['clients']:>7}{r['cpu_percent']:>8.1f}"
                     f"{r['cpu_percent_per_client']:>14.2f}{r['rate_hz_per_client']:>11.2f}")
    return "\n".join(lines)
