"""The runtime pipeline without sockets: ring buffer, pinned worker processes, ordering, drops,
worker crash recovery and shutdown. (Sockets are covered end to end in test_service_e2e.)"""

from __future__ import annotations

import asyncio
import os
import signal
import time

import pytest
from tests.helpers.service import wait_for

from roompose.poses import PoseBus
from roompose.runtime.metrics import Metrics
from roompose.runtime.pipeline import ActiveRoom, Frame, SensorPipeline
from roompose.runtime.workers import WorkerPool, pack_scan, unpack_scan
from roompose.settings import PipelineSettings, SensorSettings
from roompose.sim import DriveTrajectory, builtin_doc, builtin_room, simulate_frames
from roompose.store import canonical_checksum


def test_scan_packing_roundtrip() -> None:
    room = builtin_room("paper")
    f = simulate_frames(room, DriveTrajectory.through_room(room), 1, seed=1)[0]
    back = unpack_scan(pack_scan(f.scan))
    assert back.stamp_ms == f.scan.stamp_ms and back.n == f.scan.n
    finite = ~(f.scan.ranges != f.scan.ranges)
    assert abs(back.ranges[finite] - f.scan.ranges[finite]).max() < 1e-4  # float32 on the wire
    assert back.device_pose == f.scan.device_pose
    assert len(back.reflectors) == len(f.scan.reflectors)


def _frames(n: int, seed: int) -> list[Frame]:
    room = builtin_room("paper")
    sim = simulate_frames(room, DriveTrajectory.through_room(room, speed=0.5, seed=seed), n, seed=seed)
    return [Frame(s.scan, time.time(), time.monotonic()) for s in sim]


def _pipeline(sid: str, pool: WorkerPool, bus: PoseBus, ring: int = 64) -> SensorPipeline:
    return SensorPipeline(
        SensorSettings(id=sid, host="127.0.0.1"),
        pool=pool, bus=bus, metrics=Metrics(),
        opts=PipelineSettings(ring_size=ring), source_factory=None,
    )


async def test_pinned_workers_order_drops_crash_and_shutdown() -> None:
    doc = builtin_doc("paper")
    room = ActiveRoom("paper", 1, canonical_checksum(doc), doc)
    pool = WorkerPool(2)
    pids = await pool.start()
    assert len(set(pids)) == 2 and os.getpid() not in pids
    bus = PoseBus()
    pipes = [_pipeline(f"s{i}", pool, bus) for i in range(4)]
    # Four sensors spread over two workers, two each, each pinned for good.
    assert sorted(pool.pin(p.id) for p in pipes) == [0, 0, 1, 1]
    for p in pipes:
        await p.set_room(room)
    tasks = [asyncio.create_task(p.process_forever()) for p in pipes]
    sub = bus.subscribe()
    try:
        frames = {p.id: _frames(12, seed=i) for i, p in enumerate(pipes)}
        for k in range(12):
            for p in pipes:
                p.on_frame(frames[p.id][k])
        await wait_for(lambda: all(p.counters.localized == 12 for p in pipes), timeout=60)
        for p in pipes:
            stamps = [m["sensor_ts_ms"] for m in p.history_messages()]
            assert stamps == [f.scan.stamp_ms for f in frames[p.id]], "frames must stay in order"
            assert [m["seq"] for m in p.history_messages()] == list(range(1, 13))
            assert p.latest is not None and p.latest.room_id == "paper@1"
        assert bus.published == 48 and sub.replaced > 0  # nobody read: latest-value only

        # A burst into a small ring: the oldest are dropped and counted, the newest localized.
        small = _pipeline("burst", pool, bus, ring=2)
        await small.set_room(room)
        burst = _frames(10, seed=7)
        for f in burst:
            small.on_frame(f)
        t = asyncio.create_task(small.process_forever())
        await wait_for(lambda: small.counters.localized == 2, timeout=30)
        assert small.ring.dropped == 8
        got = [m["sensor_ts_ms"] for m in small.history_messages()]
        assert got == [f.scan.stamp_ms for f in burst[-2:]]
        t.cancel()

        # Kill the worker that runs s0: it is replaced and s0 goes on after reloading its room.
        victim = pool.pin("s0")
        before = set(pool.pids())
        os.kill(pids[victim], signal.SIGKILL)
        more = _frames(20, seed=11)
        for f in more[:3]:
            pipes[0].on_frame(f)
        await wait_for(lambda: pool.restarts == 1, timeout=30)
        for f in more[3:]:
            pipes[0].on_frame(f)
            await asyncio.sleep(0.02)
        await wait_for(lambda: pipes[0].counters.localized > 12, timeout=60)
        assert set(pool.pids()) != before
    finally:
        sub.close()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        procs = list(pool.pids())
        await pool.close()
    # Shutdown leaves no worker behind.
    for pid in procs:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
