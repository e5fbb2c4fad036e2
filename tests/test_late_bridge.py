"""Late frames fitted as the next frame's bridge (``pipeline.bridge_late_frames``).

A frame that waited past its deadline is not published, but when it came right after the last
localized frame it goes to the worker with the next one and is fitted first, so that frame is
predicted from one scan period back instead of two (which would make the tracker search).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace

import numpy as np
from tests.helpers.service import wait_for

from roompose.poses import PoseBus
from roompose.runtime import workers as W
from roompose.runtime.metrics import Metrics
from roompose.runtime.pipeline import BRIDGE_AFTER, MAX_BRIDGE, ActiveRoom, LateRun, SensorPipeline
from roompose.runtime.sensor import ReceivedFrame
from roompose.runtime.workers import WorkerPool, pack_scan
from roompose.settings import PipelineSettings, SensorSettings
from roompose.sim import DriveTrajectory, builtin_doc, builtin_room, simulate_frames
from roompose.store import canonical_checksum


def _drive(n: int, seed: int = 5) -> list[W.ScanWire]:
    room = builtin_room("paper")
    sim = simulate_frames(room, DriveTrajectory.through_room(room, speed=1.0, seed=seed), n, seed=seed)
    return [pack_scan(s.scan) for s in sim]


async def test_a_bridged_request_fits_its_frames_in_order_as_separate_ones_do() -> None:
    """The worker fits the bridge's frames, then the frame, on one localizer: the frame's
    estimate is the one it gets when every frame comes alone, bit for bit, and not the one it
    gets with the frame in between skipped (a 0.25 s prediction). A bridge frame that does not
    decode is skipped (it was counted late already) and the frame is still localized."""
    paper = builtin_doc("paper")
    checksum = canonical_checksum(paper)
    scans = _drive(4)
    pool = WorkerPool(1, search_lane=False)
    await pool.start()
    try:
        for s in ("alone", "bridged", "skipped", "garbage"):
            assert await pool.call_worker(0, W.LoadRoom(s, checksum, paper)) is True

        async def localize(sensor: str, k: int, bridge: tuple[W.ScanWire | W.ScanAnswer, ...] = ()
                           ) -> W.LocalizeReply:
            reply = await pool.call_worker(0, W.Localize(sensor, scans[k], None, bridge))
            assert isinstance(reply, W.LocalizeReply)
            return reply

        for s in ("alone", "bridged", "skipped", "garbage"):
            for k in (0, 1):
                await localize(s, k)
        alone = [await localize("alone", k) for k in (2, 3)][-1]
        bridged = await localize("bridged", 3, (scans[2],))
        skipped = await localize("skipped", 3)
        garbage = await localize("garbage", 3, (W.ScanAnswer(b"sAN mNPOSGetData 1 2", "A"),))
        assert alone.bridged == 0 and bridged.bridged == 1 and garbage.bridged == 0
        assert bridged.bridge_cpu_s > 0.0 and alone.bridge_cpu_s < bridged.bridge_cpu_s
        a, b, s, g = (r.estimate for r in (alone, bridged, skipped, garbage))
        assert a.pose is not None and b.pose is not None and s.pose is not None and g.pose is not None
        assert a.status == b.status == "tracking"
        assert (a.pose.x, a.pose.y, a.pose.theta) == (b.pose.x, b.pose.y, b.pose.theta)
        assert np.array_equal(a.covariance, b.covariance)
        # Skipping the frame in between is another computation (it searches around a looser
        # prediction); the undecodable bridge leaves the frame just as skipping does.
        assert (s.pose.x, s.pose.y, s.pose.theta) != (a.pose.x, a.pose.y, a.pose.theta)
        assert (g.pose.x, g.pose.y, g.pose.theta) == (s.pose.x, s.pose.y, s.pose.theta)
    finally:
        await pool.close()


def _pipeline(pool: WorkerPool, bridge: bool) -> SensorPipeline:
    return SensorPipeline(
        SensorSettings(id="late", host="127.0.0.1"), pool=pool, bus=PoseBus(), metrics=Metrics(),
        opts=PipelineSettings(ring_size=64, frame_deadline_s=0.25, bridge_late_frames=bridge),
        source_factory=None,
    )


async def _run(pool: WorkerPool, bridge: bool, late: list[bool]) -> SensorPipeline:
    """Frames of a drive pushed at once, those flagged ``late`` received a second ago; the
    pipeline runs until it has localized the others."""
    doc = builtin_doc("paper")
    p = _pipeline(pool, bridge)
    await p.set_room(ActiveRoom("paper", 1, canonical_checksum(doc), doc))
    for wire, old in zip(_drive(len(late)), late, strict=True):
        ago = 1.0 if old else 0.0
        p.on_frame(ReceivedFrame(wire.to_scan(), time.time() - ago, time.monotonic() - ago))
    task = asyncio.create_task(p.process_forever())
    try:
        await wait_for(lambda: p.counters.localized == late.count(False), timeout=60)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    return p


async def test_late_frames_right_after_a_localized_one_are_fitted_not_published() -> None:
    """Frames: 0 on time, 1 late, 2 on time, 3-4 late, 5 on time, then MAX_BRIDGE + 1 late
    ones and one on time. The runs of at most MAX_BRIDGE late frames go along with the next
    frame (3 fitted); the longer run goes as it did before, dropped (the frames after the
    first MAX_BRIDGE would be predicted across the ones left out anyway). None is published;
    with the setting off none is fitted."""
    late = [False, True, False, True, True, False] + [True] * (MAX_BRIDGE + 1) + [False]
    pool = WorkerPool(1, search_lane=False)
    await pool.start()
    try:
        on = await _run(pool, True, late)
        off = await _run(pool, False, late)
    finally:
        await pool.close()
    for p in (on, off):
        assert p.counters.late == late.count(True) and p.status().late == late.count(True)
        assert len(p.history_messages()) == late.count(False)
    assert on.counters.bridged == on.status().bridged == 3
    assert 'roompose_frames_bridged_total{sensor="late"} 3.0' in on.metrics.render().decode()
    assert off.counters.bridged == 0


async def test_frames_the_full_ring_drops_bridge_like_late_ones() -> None:
    """A ring of two: after frame 0 is localized, frames 1-3 arrive at once and frame 1 is
    dropped from the ring (counted in ``drops``); 2 and 3 wait. Frame 1 goes along with frame
    2 as its bridge, so the track is fitted on every frame though one was never published."""
    doc = builtin_doc("paper")
    pool = WorkerPool(1, search_lane=False)
    await pool.start()
    p = SensorPipeline(
        SensorSettings(id="full", host="127.0.0.1"), pool=pool, bus=PoseBus(), metrics=Metrics(),
        opts=PipelineSettings(ring_size=2, frame_deadline_s=60.0), source_factory=None,
    )
    try:
        await p.set_room(ActiveRoom("paper", 1, canonical_checksum(doc), doc))
        scans = [w.to_scan() for w in _drive(4)]

        def push(k: int) -> None:
            p.on_frame(ReceivedFrame(scans[k], time.time(), time.monotonic()))

        push(0)
        task = asyncio.create_task(p.process_forever())
        try:
            await wait_for(lambda: p.counters.localized == 1, timeout=60)
            for k in (1, 2, 3):
                push(k)  # the ring holds two: frame 1 is dropped
            await wait_for(lambda: p.counters.localized == 3, timeout=60)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        assert p.ring.dropped == 1 and p.counters.late == 0
        assert p.counters.bridged == 1
        assert [m["sensor_ts_ms"] for m in p.history_messages()] == [scans[k].stamp_ms for k in (0, 2, 3)]
    finally:
        await pool.close()


def test_a_sensor_without_a_track_does_not_bridge() -> None:
    """After a ``relocalizing`` or ``lost`` estimate every frame searches whatever its gap, so
    the run is not kept (a kidnapped sensor's late frames would each be another search)."""
    run = LateRun()
    frame = ReceivedFrame(_drive(1)[0].to_scan(), time.time(), time.monotonic())
    run.sent(1)
    run.missed(2, frame)
    assert len(run.sent(3)) == 1
    run.after("relocalizing", True, True)
    run.missed(4, frame)
    assert run.sent(5) == []
    # A frame missed while the searching frame was in the worker is let go with it.
    run.after("tracking", True, True)
    run.missed(6, frame)
    run.after("lost", True, True)
    assert run.sent(7) == []
    run.after("tracking", True, False)  # the setting off
    run.missed(8, frame)
    assert run.sent(9) == []
    run.after("initializing", False, True)  # no pose: no track to keep tight
    run.missed(10, frame)
    assert run.sent(11) == []
    run.after("initializing", True, True)
    run.missed(12, frame)
    assert len(run.sent(13)) == 1
    assert {"relocalizing", "lost", "stale"}.isdisjoint(BRIDGE_AFTER) and "tracking" in BRIDGE_AFTER


async def test_late_frames_after_a_frame_that_found_no_pose_are_only_dropped() -> None:
    """The pipeline's side of the rule: a blind sensor (every return cut off: no track, each
    estimate without a pose, ``initializing`` before the first fix) has its late frames
    dropped, not sent along with the next frame; the same frames with their returns are
    bridged."""
    doc = builtin_doc("paper")
    late = [False, True, False, True, False]
    wires = _drive(len(late))
    blind = [W.ScanWire.of(replace(w.to_scan(), ranges=np.full_like(w.to_scan().ranges, np.nan)))
             for w in wires]
    pool = WorkerPool(1, search_lane=False)
    await pool.start()
    try:
        runs = {}
        for name, frames in (("seeing", wires), ("blind", blind)):
            p = _pipeline(pool, True)
            await p.set_room(ActiveRoom("paper", 1, canonical_checksum(doc), doc))
            for wire, old in zip(frames, late, strict=True):
                ago = 1.0 if old else 0.0
                p.on_frame(ReceivedFrame(wire.to_scan(), time.time() - ago, time.monotonic() - ago))
            task = asyncio.create_task(p.process_forever())
            try:
                await wait_for(lambda p=p: p.counters.localized == late.count(False), timeout=60)
            finally:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
            runs[name] = p
    finally:
        await pool.close()
    seeing, blind_p = runs["seeing"], runs["blind"]
    assert seeing.counters.late == blind_p.counters.late == late.count(True)
    assert seeing.counters.bridged == late.count(True)
    assert all(m["x"] is None for m in blind_p.history_messages())
    assert blind_p.counters.bridged == 0
