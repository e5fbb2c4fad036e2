"""A hung localizer worker (SIGSTOP) is killed and replaced, and its sensors resume on their
own within 2 s (issue 13, item 4); a hung survey builder fails its survey."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import time

import httpx
from tests.helpers.procs import process_alive
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for

from roompose.settings import Settings
from roompose.sim import builtin_doc

#: The issue's bound. Recovery is: the stopped worker's in-flight frame misses its deadline
#: (0.5 s here), the sensor is re-pinned to the other worker, which already holds this room's
#: fields (the second sensor uses it), and the next frame (8 Hz) is localized there; about
#: 0.7 s, so 2 s leaves room for a loaded 2-core machine.
RECOVERY_S = 2.0


async def test_stopped_worker_is_replaced_and_its_sensor_resumes(tmp_path) -> None:
    async with emulated_sensor("paper", seed=1) as emu_a, emulated_sensor("paper", seed=2) as emu_b:
        emus = {"fl-a": emu_a, "fl-b": emu_b}
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": s, "host": "127.0.0.1", "port": e.address[1]} for s, e in emus.items()],
            pipeline={"workers": 2, "worker_deadline_s": 0.5},
        )
        async with running_server(settings) as (url, app), httpx.AsyncClient(
            base_url=url, timeout=30
        ) as c:
            r = await c.post("/api/v1/rooms", json=builtin_doc("paper"))
            assert r.status_code == 201, r.text
            for sid in emus:
                r = await c.put(f"/api/v1/sensors/{sid}/room", json={"room_id": "paper"})
                assert r.status_code == 200, r.text
            svc = app.state.service
            pool = svc.pool
            # A sensor starts in the search lane (its first frames relocalize) and comes back to
            # its tracking worker after eight cheap tracked frames: wait for both to be there.
            await wait_for(lambda: all(p.counters.localized > 10 and not pool.searching(s)
                                       for s, p in svc.pipelines.items()), timeout=60)
            victim = pool.worker_of("fl-a")
            assert pool.worker_of("fl-b") != victim, "the sensors should sit on two workers"
            pid = pool.pid_of(victim)
            assert pid is not None
            before = svc.pipelines["fl-a"].counters.localized
            t0 = time.monotonic()
            os.kill(pid, signal.SIGSTOP)
            try:
                await wait_for(lambda: svc.pipelines["fl-a"].counters.localized > before + 2,
                               timeout=10, interval=0.02)
                recovered = time.monotonic() - t0
            finally:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
            assert recovered < RECOVERY_S, f"fl-a resumed after {recovered:.2f} s"
            assert pool.restarts >= 1 and pool.hung >= 1
            # The stopped process was killed, not left behind.
            await wait_for(lambda: not process_alive(pid), timeout=10)
            # The replacement takes sensors again once it is up, and both keep localizing.
            await wait_for(lambda: victim not in pool._warming, timeout=60)
            n = {s: p.counters.localized for s, p in svc.pipelines.items()}
            await asyncio.sleep(1.0)
            assert all(p.counters.localized > n[s] + 4 for s, p in svc.pipelines.items())
            assert (await c.get("/metrics")).text.count("roompose_worker_restarts") >= 1
