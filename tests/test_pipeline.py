"""The runtime pipeline without sensor sockets: ring buffer, pinned worker processes, ordering,
drops, late frames, the search lane, worker crash recovery and shutdown. (Sensor sockets are
covered end to end in test_service_e2e.)"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import time
from dataclasses import replace

import numpy as np
import pytest
from tests.helpers.service import wait_for

from roompose import nav350
from roompose.nav350 import Dialect, Framer, Telegram
from roompose.poses import PoseBus
from roompose.runtime import workers as W
from roompose.runtime.emulator import answer_for_frame
from roompose.runtime.metrics import Metrics
from roompose.runtime.pipeline import ActiveRoom, SensorPipeline
from roompose.runtime.sensor import ReceivedFrame
from roompose.runtime.workers import WorkerPool, pack_scan, unpack_scan
from roompose.settings import PipelineSettings, SensorSettings
from roompose.sim import (
    DriveTrajectory,
    StaticTrajectory,
    builtin_doc,
    builtin_room,
    random_static_poses,
    simulate_frames,
)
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


def _frames(n: int, seed: int) -> list[ReceivedFrame]:
    room = builtin_room("paper")
    sim = simulate_frames(room, DriveTrajectory.through_room(room, speed=0.5, seed=seed), n, seed=seed)
    return [ReceivedFrame(s.scan, time.time(), time.monotonic()) for s in sim]


def _fresh(frames: list[ReceivedFrame]) -> list[ReceivedFrame]:
    """The same scans as if received now (a test's frames must not be past their deadline)."""
    return [ReceivedFrame(f.scan, time.time(), time.monotonic()) for f in frames]


def _pipeline(
    sid: str, pool: WorkerPool, bus: PoseBus, ring: int = 64, **opts: float
) -> SensorPipeline:
    return SensorPipeline(
        SensorSettings(id=sid, host="127.0.0.1"),
        pool=pool, bus=bus, metrics=Metrics(),
        # Frames queued behind a sensor's earlier frames in a slow test run must not be late.
        opts=PipelineSettings(ring_size=ring, **{"frame_deadline_s": 60.0, **opts}),
        source_factory=None,
    )


async def test_pinned_workers_order_drops_crash_and_shutdown() -> None:
    doc = builtin_doc("paper")
    room = ActiveRoom("paper", 1, canonical_checksum(doc), doc)
    pool = WorkerPool(2)
    pids = await pool.start()
    assert len(set(pids)) == 3 and os.getpid() not in pids  # two tracking workers, one lane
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
        frames = {k: _fresh(v) for k, v in frames.items()}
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
        burst = _fresh(_frames(10, seed=7))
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
        more = _fresh(_frames(20, seed=11))
        for f in more[:3]:
            pipes[0].on_frame(f)
        await wait_for(lambda: pool.restarts == 1, timeout=30)
        for f in more[3:]:
            pipes[0].on_frame(_fresh([f])[0])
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


async def test_a_frame_past_its_deadline_is_dropped_and_counted() -> None:
    doc = builtin_doc("paper")
    room = ActiveRoom("paper", 1, canonical_checksum(doc), doc)
    pool = WorkerPool(1, search_lane=False)
    await pool.start()
    p = _pipeline("late", pool, PoseBus(), frame_deadline_s=0.25)
    try:
        await p.set_room(room)
        f0, f1 = _frames(2, seed=3)
        # Received a second ago: past the 0.25 s deadline before its turn comes.
        p.on_frame(ReceivedFrame(f0.scan, time.time() - 1.0, time.monotonic() - 1.0))
        p.on_frame(ReceivedFrame(f1.scan, time.time(), time.monotonic()))
        task = asyncio.create_task(p.process_forever())
        await wait_for(lambda: p.counters.localized == 1, timeout=30)
        task.cancel()
        assert p.counters.late == 1 and p.status().late == 1
        assert [m["sensor_ts_ms"] for m in p.history_messages()] == [f1.scan.stamp_ms]
        assert 'roompose_frames_late_total{sensor="late"} 1.0' in p.metrics.render().decode()
    finally:
        await pool.close()


def _telegrams(n: int, seed: int, dialect: Dialect) -> list[Telegram]:
    """The drive of ``_frames`` as the device answers it: one framed ``mNPOSGetData`` each."""
    room = builtin_room("paper")
    sim = simulate_frames(room, DriveTrajectory.through_room(room, speed=0.5, seed=seed), n, seed=seed)
    return [Framer(dialect).feed(nav350.encode(answer_for_frame(s), dialect))[0] for s in sim]


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_telegrams_decoded_in_the_worker_localize_as_decoded_scans_do(dialect: Dialect) -> None:
    """The service ships the answers undecoded and the worker decodes them: the poses must be
    those of the same answers decoded first (up to the float32 ranges a decoded scan travels
    with: micrometres), and an answer that does not decode is counted and skipped without
    holding up the next one."""
    doc = builtin_doc("paper")
    room = ActiveRoom("paper", 1, canonical_checksum(doc), doc)
    pool = WorkerPool(1, search_lane=False)
    await pool.start()
    raw, dec = _pipeline("raw", pool, PoseBus()), _pipeline("dec", pool, PoseBus())
    tels = _telegrams(10, seed=5, dialect=dialect)
    # The fifth answer cut short: the frame is lost, not the session or the next frames.
    cut = Telegram(dialect, tels[4].payload[: len(tels[4].payload) // 2], b"")
    try:
        for p in (raw, dec):
            await p.set_room(room)
        tasks = [asyncio.create_task(p.process_forever()) for p in (raw, dec)]
        for k, t in enumerate(tels):
            raw.on_frame(ReceivedFrame(cut if k == 4 else t, time.time(), time.monotonic()))
            dec.on_frame(ReceivedFrame(nav350.decode_scan(t.payload, dialect), time.time(), time.monotonic()))
            await wait_for(lambda k=k: dec.counters.localized == k + 1, timeout=30)
        await wait_for(lambda: raw.counters.localized + raw.counters.undecodable == 10, timeout=30)
        for t in tasks:
            t.cancel()
        assert raw.counters.undecodable == 1 and raw.status().undecodable == 1
        assert raw.counters.localized == 9 and raw.counters.errors == 0
        got = raw.history_messages()
        want = [m for k, m in enumerate(dec.history_messages()) if k != 4]
        assert [m["sensor_ts_ms"] for m in got] == [m["sensor_ts_ms"] for m in want]
        assert [m["status"] for m in got] == [m["status"] for m in want]
        assert [m["device"] for m in got] == [m["device"] for m in want]
        assert all(m["device"] is not None for m in got)  # the device pose travels back too
        for a, b in zip(got[:4], want[:4], strict=True):  # before the lost frame: same track
            assert a["x"] == pytest.approx(b["x"], abs=1e-5)
            assert a["y"] == pytest.approx(b["y"], abs=1e-5)
            assert a["theta"] == pytest.approx(b["theta"], abs=1e-6)
    finally:
        await pool.close()


def _spy_frames(
    pool: WorkerPool, kid: str
) -> tuple[list[tuple[str, int, bool]], list[tuple[str, bool]]]:
    """Record, for every frame sent to ``pool``, (sensor, worker, whether a frame of ``kid``
    was in flight on that worker), and (status, has pose) of each of ``kid``'s estimates."""
    calls: list[tuple[str, int, bool]] = []
    estimates: list[tuple[str, bool]] = []
    in_flight: dict[int, int] = {i: 0 for i in range(pool.total)}
    real = pool.call_worker

    async def spy(i: int, req: object, *, timeout: float | None = None) -> object:
        if not isinstance(req, W.Localize):
            return await real(i, req, timeout=timeout)
        calls.append((req.sensor, i, in_flight[i] > 0))
        in_flight[i] += req.sensor == kid
        try:
            res = await real(i, req, timeout=timeout)
        finally:
            in_flight[i] -= req.sensor == kid
        if req.sensor == kid and isinstance(res, W.LocalizeReply):
            estimates.append((res.estimate.status, res.estimate.pose is not None))
        return res

    pool.call_worker = spy  # type: ignore[method-assign]
    return calls, estimates


async def test_a_searching_sensor_leaves_the_tracking_worker_to_the_others() -> None:
    """One tracking worker and the search lane: a sensor whose scans fit nowhere (a global
    search every frame) moves to the lane after its first frame, so no frame of the tracking sensor
    pinned with it is ever queued behind one of its searches, and an initial pose brings it
    back at once (the frame after it fits around the pose); a tracking sensor moved to the
    lane and back keeps its track (its state travels)."""
    paper = builtin_doc("paper")
    pool = WorkerPool(1)
    await pool.start()
    assert pool.lane == 1
    bus = PoseBus()
    kid, good = _pipeline("kid", pool, bus), _pipeline("good", pool, bus)
    assert pool.pin("kid") == pool.pin("good") == 0
    calls, _ = _spy_frames(pool, "kid")
    tasks = []
    try:
        await kid.set_room(ActiveRoom("paper", 1, canonical_checksum(paper), paper))
        await good.set_room(ActiveRoom("paper", 1, canonical_checksum(paper), paper))
        gf = _frames(10, seed=5)
        first = gf[0]
        await good.set_initial_pose(*_truth(first))
        tasks = [asyncio.create_task(p.process_forever()) for p in (kid, good)]
        rng = np.random.default_rng(9)
        kf = [ReceivedFrame(replace(f.scan, ranges=rng.uniform(0.5, 12.0, f.scan.n)), 0.0, 0.0)
              for f in _frames(6, seed=9)]
        kid.on_frame(_fresh(kf[:1])[0])
        await wait_for(lambda: kid.counters.localized == 1, timeout=60)
        for a, b in zip(_fresh(kf[1:]), _fresh(gf[:5]), strict=True):
            kid.on_frame(a)
            good.on_frame(b)
            await asyncio.sleep(0.01)
        await wait_for(lambda: kid.counters.localized == 6 and good.counters.localized == 5,
                       timeout=60)
        assert kid.latest is not None and kid.latest.status != "tracking"
        assert pool.searching("kid") and not pool.searching("good")
        kid_workers = [i for s, i, _ in calls if s == "kid"]
        assert kid_workers[0] == 0 and set(kid_workers[1:]) == {1}, kid_workers
        # the frames' timings say where each ran (the service bench counts them)
        assert [t.in_lane for t in kid.timings] == [i == pool.lane for i in kid_workers]
        good_calls = [(i, blocked) for s, i, blocked in calls if s == "good"]
        assert good_calls == [(0, False)] * 5, good_calls
        assert good.latest is not None and good.latest.status == "tracking"
        assert await kid.set_initial_pose(*_truth(first))
        assert not pool.searching("kid") and pool.worker_of("kid") == 0

        # The state travels: to the lane and back, and the next frame is still tracked.
        assert await pool.move_lane("good", True, paper) and pool.worker_of("good") == 1
        assert await pool.move_lane("good", False, paper) and pool.worker_of("good") == 0
        good._generation = pool.generation[0]
        good.on_frame(_fresh(gf[5:6])[0])
        await wait_for(lambda: good.counters.localized == 6, timeout=60)
        assert good.latest is not None and good.latest.status == "tracking"
        assert pool.moves >= 3
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await pool.close()


def _maps_numba(pid: int) -> bool:
    with open(f"/proc/{pid}/maps", encoding="utf-8") as f:
        return "llvmlite" in f.read()


@pytest.mark.parametrize(("kernel", "want"), [("lane", [False, True]), ("all", [True, True]),
                                              ("numpy", [False, False])])
async def test_search_kernel_says_which_workers_load_numba(kernel: str, want: list[bool]) -> None:
    """``pipeline.search_kernel``: numba (its LLVM library mapped) only in the processes it
    names, the search lane by default; the others never load it, not even on a search."""
    pool = WorkerPool(1, search_kernel=kernel)
    pids = await pool.start()
    try:
        assert [_maps_numba(pid) for pid in pids] == want
        # A frame that runs a room-wide search on the tracking worker leaves it as it was.
        paper = builtin_doc("paper")
        assert await pool.call_worker(0, W.LoadRoom("s", canonical_checksum(paper), paper)) is True
        frame = _frames(1, seed=3)[0]
        reply = await pool.call_worker(0, W.Localize("s", pack_scan(frame.scan), None))
        assert isinstance(reply, W.LocalizeReply) and reply.estimate.pose is not None
        assert [_maps_numba(pid) for pid in pids] == want
    finally:
        await pool.close()


async def test_a_sensor_relocalizing_with_a_pose_every_frame_moves_to_the_lane() -> None:
    """A sensor kidnapped on every frame (each scan from another place in the hall) searches
    on every frame, and each search comes back with a pose, reported ``relocalizing``: never a
    pose-less estimate. The lane used to take only sensors without a pose, so this one stayed
    on the tracking worker and every sensor pinned with it waited behind its searches (in the
    service bench a sensor in the wrong room, relocalizing on look-alikes, took the others'
    p99 from 27 ms to 168 ms). Now two unconfirmed frames in a row move it: from its fourth
    frame on (the first is ``initializing``) it runs in the lane, and no frame of the tracking sensor pinned with it is queued
    behind one of its searches. The lane runs nicer than the tracking worker, so on a machine
    short of CPU the tracking frames get the cores first."""
    paper = builtin_doc("paper")
    pool = WorkerPool(1)
    pids = await pool.start()
    assert pool.lane == 1
    nice = [os.getpriority(os.PRIO_PROCESS, pid) for pid in pids]
    assert nice[1] - nice[0] == W.LANE_NICE > 0, nice
    bus = PoseBus()
    kid, good = _pipeline("kid", pool, bus), _pipeline("good", pool, bus)
    assert pool.pin("kid") == pool.pin("good") == 0
    calls, kid_estimates = _spy_frames(pool, "kid")
    tasks = []
    try:
        await kid.set_room(ActiveRoom("paper", 1, canonical_checksum(paper), paper))
        await good.set_room(ActiveRoom("paper", 1, canonical_checksum(paper), paper))
        gf = _frames(5, seed=5)
        await good.set_initial_pose(*_truth(gf[0]))
        tasks = [asyncio.create_task(p.process_forever()) for p in (kid, good)]
        room = builtin_room("paper")
        jumps = simulate_frames(room, StaticTrajectory(random_static_poses(room, 8, seed=4)), seed=4)
        kf = _fresh([ReceivedFrame(f.scan, 0.0, 0.0) for f in jumps])
        for f in kf[:3]:
            kid.on_frame(f)
        await wait_for(lambda: kid.counters.localized == 3, timeout=60)
        for a, b in zip(_fresh(kf[3:]), _fresh(gf[:5]), strict=True):
            kid.on_frame(a)
            good.on_frame(b)
            await asyncio.sleep(0.01)
        await wait_for(lambda: kid.counters.localized == 8 and good.counters.localized == 5,
                       timeout=60)
        # The case this test is about: searches that come back with a pose, not pose-less ones.
        assert all(st != "tracking" for st, _ in kid_estimates), kid_estimates
        assert [has_pose for _, has_pose in kid_estimates[1:]] == [True] * 7, kid_estimates
        kid_workers = [i for s, i, _ in calls if s == "kid"]
        # Frame 1 is a fresh global solution (initializing), 2 and 3 relocalize: 4 on in the lane.
        assert kid_workers[:3] == [0, 0, 0] and set(kid_workers[3:]) == {1}, (kid_workers, kid_estimates)
        good_calls = [(i, blocked) for s, i, blocked in calls if s == "good"]
        assert good_calls == [(0, False)] * 5, good_calls
        assert good.latest is not None and good.latest.status == "tracking"
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await pool.close()


def _truth(f: ReceivedFrame) -> tuple[float, float, float]:
    room = builtin_room("paper")
    sim = simulate_frames(room, DriveTrajectory.through_room(room, speed=0.5, seed=5), 1, seed=5)
    t = sim[0].truth_start
    assert sim[0].scan.stamp_ms == f.scan.stamp_ms
    return (t.x, t.y, t.theta)


def test_a_remote_pose_is_what_get_poses_serves_for_its_sensor() -> None:
    """A pose another instance shared (``adopt_remote``) is this sensor's latest in the bytes
    GET /poses joins too. Missed, the cluster's instances each listed only the sensors they
    had produced a pose for themselves (a sensor handed over kept its old owner's last pose)."""
    import json

    from roompose.poses import PoseMessage

    pipe = _pipeline("fl-07", WorkerPool(1), PoseBus())
    msg = PoseMessage(
        sensor="fl-07", seq=12, stamp="2026-12-13T08:00:00.125Z", sensor_ts_ms=1234567,
        x=1.2345, y=-0.5, theta=0.1234,
        covariance=((1e-6, 0.0, 0.0), (0.0, 1e-6, 0.0), (0.0, 0.0, 1e-6)),
        quality=0.97, status="tracking", room_id="hall-a@3", matched_ratio=0.93,
        latency_ms=None, reason=None, degenerate=False, device=None,
    )
    assert pipe.current_pose_json() is None
    pipe.adopt_remote(msg, 0.05)
    got = pipe.current_pose_json()
    assert got is not None and json.loads(got) == msg.to_json() and pipe.current_pose() == msg
    moved = replace(msg, seq=13, x=2.0)
    pipe.adopt_remote(moved, 0.0)
    assert json.loads(pipe.current_pose_json() or b"null")["x"] == 2.0


def test_slow_is_relative_to_the_machines_tracking_frames() -> None:
    """``FrameCost``: a frame is slow at ``LANE_SLOW_FACTOR`` median tracking frames, never
    below ``LANE_SLOW_CPU_S``. On a machine whose tracking frames cost 4 ms (4-7x slower than
    the one the floor was measured on) the floor alone called every frame slow, so a sensor
    went to the search lane at its start and, with no frame under 3 ms, never came back. A
    sensor tracking a look-alike at ten times the others' cost is still slow among them, and
    one tracking it at five times their cost does not come back from the lane
    (``LANE_RETURN_FACTOR``)."""
    from roompose.runtime.pipeline import (
        LANE_RETURN_FACTOR,
        LANE_RETURN_FRAMES,
        LANE_SLOW_CPU_S,
        LANE_SLOW_FACTOR,
        LANE_SLOW_FRAMES,
        FrameCost,
        LaneRuns,
    )

    cost = FrameCost()
    assert cost.typical_s is None and cost.slow_cpu_s == LANE_SLOW_CPU_S
    for cpu in (float("nan"), -1.0, float("inf")):
        cost.add(cpu)
    assert cost.typical_s is None
    for _ in range(40):
        cost.add(0.3e-3)  # a quiet machine: the floor decides
    assert cost.slow_cpu_s == LANE_SLOW_CPU_S
    assert cost.typical_cpu_s == LANE_SLOW_CPU_S
    slow_machine = FrameCost()
    runs = LaneRuns()
    for _ in range(LANE_RETURN_FRAMES):
        slow_machine.add(4e-3)
        runs = runs.after("tracking", True, 4e-3, slow_machine.slow_cpu_s, slow_machine.typical_cpu_s)
        assert not runs.to_lane
    assert runs.back_from_lane  # a sensor sent to the lane comes back on such frames
    assert math.isclose(slow_machine.typical_cpu_s, LANE_RETURN_FACTOR * 4e-3)
    # ... but not on frames that are not slow yet cost several of the others' (a look-alike
    # tracked with a joint fit or a check elsewhere on every frame), nor after one of those
    lookalike = LaneRuns()
    for _ in range(2 * LANE_RETURN_FRAMES):
        lookalike = lookalike.after("tracking", True, 5 * 4e-3, slow_machine.slow_cpu_s,
                                    slow_machine.typical_cpu_s)
        assert not lookalike.to_lane and not lookalike.back_from_lane
    assert lookalike.had_track  # it did track, at a cost that is not slow
    almost = LaneRuns()
    for _ in range(LANE_RETURN_FRAMES - 1):
        almost = almost.after("tracking", True, 4e-3, slow_machine.slow_cpu_s, slow_machine.typical_cpu_s)
    almost = almost.after("tracking", True, 5 * 4e-3, slow_machine.slow_cpu_s, slow_machine.typical_cpu_s)
    assert almost.cheap_tracked == 0 and not almost.back_from_lane
    assert math.isclose(slow_machine.slow_cpu_s, LANE_SLOW_FACTOR * 4e-3)
    # a few expensive frames (searches, joint fits) do not move the median
    for _ in range(5):
        slow_machine.add(0.05)
    assert math.isclose(slow_machine.slow_cpu_s, LANE_SLOW_FACTOR * 4e-3)
    costly = LaneRuns()
    for _ in range(LANE_SLOW_FRAMES):
        costly = costly.after("tracking", True, 1.5 * LANE_SLOW_FACTOR * 4e-3, slow_machine.slow_cpu_s)
    assert costly.to_lane


def test_the_lane_rule_moves_searching_and_costly_sensors_and_only_those() -> None:
    """``LaneRuns``: which frames send a sensor to the search lane and which bring it back.
    A recovery (one unconfirmed frame, then tracking) and a slow frame or two (a joint fit,
    the start after an initial pose) stay on the tracking worker; a pose-less estimate moves
    at once; two unconfirmed frames, or ``LANE_SLOW_FRAMES`` that each cost over
    ``LANE_SLOW_CPU_S`` of worker CPU, move it; only ``LANE_RETURN_FRAMES`` cheap tracked
    frames in a row bring it back, a slow or unconfirmed one starting over."""
    from roompose.runtime.pipeline import (
        LANE_RETURN_FRAMES,
        LANE_SLOW_CPU_S,
        LANE_SLOW_FRAMES,
        LaneRuns,
    )

    cheap, slow = 0.3e-3, 2 * LANE_SLOW_CPU_S

    def run(frames: list[tuple[str, bool, float]]) -> list[bool]:
        r, out = LaneRuns(), []
        for status, has_pose, cpu in frames:
            r = r.after(status, has_pose, cpu)
            out.append(r.to_lane)
        return out

    track = ("tracking", True, cheap)
    assert run([("relocalizing", True, slow), track, track]) == [False] * 3
    assert run([track, ("tracking", True, slow), track]) == [False] * 3
    assert run([("lost", False, cheap)]) == [True]
    assert run([("initializing", True, slow), ("relocalizing", True, cheap),
                ("relocalizing", True, cheap)]) == [False, False, True]
    assert run([("coasting", True, cheap), ("relocalizing", True, cheap)]) == [False, True]
    assert run([("tracking", True, slow)] * 3) == [False] * (LANE_SLOW_FRAMES - 1) + [True]
    assert run([("tracking", True, slow), ("tracking", True, slow), track]) == [False] * 3
    assert run([("tracking", True, LANE_SLOW_CPU_S)] * 3) == [False] * 3  # "over" it
    r = LaneRuns()
    for _ in range(LANE_RETURN_FRAMES - 1):
        r = r.after(*track)
    assert not r.back_from_lane and r.after(*track).back_from_lane
    assert not r.after("tracking", True, slow).after(*track).back_from_lane
    assert not r.after("coasting", True, cheap).after(*track).back_from_lane


def test_a_sensor_that_bounces_back_to_the_lane_stays_there_longer_each_time() -> None:
    """``LaneRuns.moved``: a sensor that goes back to the lane within ``LANE_SETTLE_FRAMES``
    of leaving it bounced, and its next return takes twice the cheap frames (up to
    ``LANE_MAX_BOUNCES`` doublings); one that stayed out that long is settled and starts
    again at ``LANE_RETURN_FRAMES``; the first move to the lane is no bounce."""
    from roompose.runtime.pipeline import (
        LANE_MAX_BOUNCES,
        LANE_RETURN_FRAMES,
        LANE_SETTLE_FRAMES,
        LaneRuns,
    )

    track = ("tracking", True, 0.3e-3)

    def cheap_frames_to_return(r: LaneRuns) -> int:
        k = 0
        while not r.back_from_lane:
            r = r.after(*track)
            k += 1
        return k

    def stay_out(r: LaneRuns, frames: int) -> LaneRuns:
        for _ in range(frames):
            r = r.after("relocalizing", True, 0.05)
        return r

    r = LaneRuns().moved(True)  # first time in the lane
    assert r.bounces == 0 and cheap_frames_to_return(r) == LANE_RETURN_FRAMES
    needed = []
    for _ in range(LANE_MAX_BOUNCES + 2):  # back, and in again two frames later
        r = stay_out(r.moved(False), 2).moved(True)
        needed.append(cheap_frames_to_return(r))
    assert needed == [LANE_RETURN_FRAMES << min(k, LANE_MAX_BOUNCES) for k in range(1, LANE_MAX_BOUNCES + 3)]
    settled = stay_out(r.moved(False), LANE_SETTLE_FRAMES).moved(True)
    assert settled.bounces == 0 and cheap_frames_to_return(settled) == LANE_RETURN_FRAMES


def test_one_search_moves_a_sensor_that_had_tracked_but_not_one_starting_up() -> None:
    """``LaneRuns``: an unconfirmed frame that cost more than a slow frame searched; once the
    sensor has tracked cheaply, that one frame sends it to the lane (its next frame would
    search again on the tracking worker). A starting sensor's first, slow relocalization does
    not, and neither does a cheap unconfirmed frame (a recovery)."""
    from roompose.runtime.pipeline import LANE_SLOW_CPU_S, LaneRuns

    cheap, slow = 0.3e-3, 2 * LANE_SLOW_CPU_S
    start = LaneRuns().after("relocalizing", True, slow)
    assert not start.to_lane and not start.after("tracking", True, cheap).to_lane
    tracked = LaneRuns().after("initializing", True, slow).after("tracking", True, cheap)
    assert tracked.after("relocalizing", True, slow).to_lane
    assert tracked.after("coasting", True, slow).to_lane
    assert not tracked.after("relocalizing", True, cheap).to_lane
    assert not tracked.after("tracking", True, slow).to_lane  # a joint fit: tracked
