"""The NAV-350 emulator at the protocol level, over real loopback sockets."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest
from tests.helpers.sim import RawClient

from roompose import nav350
from roompose.commands.sim import write_dataset
from roompose.runtime.emulator import Faults, NavEmulator, answer_for_frame, load_replay
from roompose.sim import (
    DriveTrajectory,
    SensorModel,
    StaticTrajectory,
    builtin_room,
    random_static_poses,
)

POLL = nav350.GetPoseDataRequest(1, 2)


def _emulator(**kw: object) -> NavEmulator:
    room = builtin_room("paper")
    return NavEmulator(room, DriveTrajectory.through_room(room, seed=1), seed=3, **kw)  # type: ignore[arg-type]


@pytest.fixture
async def emu() -> AsyncIterator[NavEmulator]:
    e = _emulator()
    await e.start("127.0.0.1", 0)
    yield e
    await e.stop()


async def _client(e: NavEmulator, dialect: str) -> RawClient:
    assert e.address is not None
    return await RawClient.connect(*e.address, dialect)  # type: ignore[arg-type]


async def _poll(c: RawClient, req: nav350.Message = POLL) -> nav350.PoseDataAnswer:
    ack, ans = await c.call(req, n=2)
    assert ack == nav350.MethodAck(nav350.msg_name(req))
    assert isinstance(ans, nav350.PoseDataAnswer)
    return ans


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_session_login_modes_and_errors(emu: NavEmulator, dialect: str) -> None:
    c = await _client(emu, dialect)
    assert await c.call(nav350.ReadVariableRequest("SCdevicestate")) == [nav350.DeviceStateAnswer(1)]
    (ident,) = await c.call(nav350.ReadVariableRequest("DeviceIdent"))
    assert isinstance(ident, nav350.DeviceIdentAnswer) and ident.device.startswith("NAV350")
    # Without a login the mode cannot change.
    assert await c.call(nav350.ChangeStateRequest(4)) == [nav350.ErrorAnswer(1)]
    assert await c.call(nav350.SetAccessModeRequest(3, 0x12345678)) == [nav350.SetAccessModeAnswer(0)]
    # Polling in standby: acknowledged, then errorCode 1 with every block absent.
    ans = await _poll(c)
    assert ans.error_code == 1 and ans.pose is None and ans.dist is None and ans.landmarks is None
    await c.login_and_navigate()
    (ack,) = await c.call(nav350.WriteVariableRequest("NAVScanDataFormat", (1, 1)))
    assert ack == nav350.WriteAck("NAVScanDataFormat")
    # Methods of other SICK scanners are refused as a real NAV350 does.
    assert await c.call(nav350.UnknownTelegram("sMN", "LMCstartmeas")) == [nav350.ErrorAnswer(1)]
    assert await c.call(nav350.UnknownTelegram("sMN", "mFrobnicate")) == [nav350.ErrorAnswer(2)]
    assert await c.call(nav350.ReadVariableRequest("NoSuchVar")) == [nav350.ErrorAnswer(3)]
    ans = await _poll(c)
    assert ans.error_code == 0 and ans.pose is not None and ans.dist is not None
    # mNLMDGetData belongs to landmark mode 3.
    assert (await _poll(c, nav350.GetLandmarkDataRequest(1, 2))).error_code == 1
    await c.login_and_navigate(nav350.MODE_LANDMARK)
    lmd = await _poll(c, nav350.GetLandmarkDataRequest(1, 2))
    assert lmd.error_code == 0 and lmd.pose is None and lmd.dist is not None
    assert lmd.landmarks is not None and len(lmd.landmarks.reflectors) >= 3
    assert (await _poll(c)).error_code == 1
    await c.close()


async def test_answers_follow_the_8hz_scan_clock_and_the_truth(emu: NavEmulator) -> None:
    c = await _client(emu, "B")
    await c.login_and_navigate()
    scans = [nav350.to_scan(await _poll(c)) for _ in range(6)]
    stamps = np.array([s.stamp_ms for s in scans])
    steps = np.diff(stamps)
    assert np.all(steps > 0) and np.all(steps % 125 == 0)  # wait 1: one new scan per answer
    # wait 0 answers at once with the newest complete scan: the one just served (or the next).
    now = nav350.to_scan(await _poll(c, nav350.GetPoseDataRequest(0, 2)))
    assert now.stamp_ms - stamps[-1] in (0, 125)
    for s in scans:
        truth = emu.truth_for_stamp(s.stamp_ms)
        assert truth is not None and s.device_pose is not None
        assert math.hypot(s.device_pose.x - truth.x, s.device_pose.y - truth.y) < 0.05
        assert abs(math.remainder(s.device_pose.theta - truth.theta, 2 * math.pi)) < 0.01
        assert s.n == 1440 and s.rssi is not None and len(s.reflectors) >= 3
        # The scan is exactly the one the simulator made for that stamp.
        k = emu.sim.index_for_stamp(s.stamp_ms)  # type: ignore[union-attr]
        np.testing.assert_array_equal(s.ranges, emu.frame(k).scan.ranges)
        np.testing.assert_array_equal(s.rssi, emu.frame(k).scan.rssi)
    await c.close()


async def test_masks_and_data_formats(emu: NavEmulator) -> None:
    c = await _client(emu, "A")
    await c.login_and_navigate()
    only_refl = await _poll(c, nav350.GetPoseDataRequest(1, 0))
    assert only_refl.landmarks is not None and only_refl.dist is None
    only_scan = await _poll(c, nav350.GetPoseDataRequest(1, 1))
    assert only_scan.landmarks is None and only_scan.dist is not None and only_scan.rssi is not None
    await c.call(nav350.WriteVariableRequest("NAVScanDataFormat", (2, 0)))
    await c.call(nav350.WriteVariableRequest("NPOSPoseDataFormat", (1, 0)))
    a = await _poll(c)
    assert a.rssi is None and a.angl is not None and a.pose_opt is None and a.pose is not None
    assert a.angl.data[4] == 4 * 250  # mdeg of beam 4
    await c.close()


async def test_several_clients_at_once_see_the_same_scans(emu: NavEmulator) -> None:
    clients = [await _client(emu, d) for d in ("A", "B", "A", "B")]
    for c in clients:
        await c.login_and_navigate()

    async def stream(c: RawClient) -> dict[int, float]:
        out = {}
        for _ in range(5):
            s = nav350.to_scan(await _poll(c))
            out[s.stamp_ms] = float(np.nansum(s.ranges))
        return out

    got = await asyncio.gather(*(stream(c) for c in clients))
    common = set.intersection(*(set(g) for g in got))
    assert len(common) >= 3
    for stamp in common:
        assert len({g[stamp] for g in got}) == 1
    assert emu.connections_seen == 4
    for c in clients:
        await c.close()


async def test_a_pinned_dialect_ignores_the_other() -> None:
    e = _emulator(dialect="B")
    await e.start("127.0.0.1", 0)
    try:
        a = await _client(e, "A")
        a.send(nav350.ReadVariableRequest("SCdevicestate"))
        with pytest.raises(TimeoutError):
            await a.answer(timeout=0.4)
        b = await _client(e, "B")
        assert await b.call(nav350.ReadVariableRequest("SCdevicestate")) == [nav350.DeviceStateAnswer(1)]
        await a.close()
        await b.close()
    finally:
        await e.stop()


async def test_a_second_port_of_the_same_device() -> None:
    e = _emulator(dialect="A")
    await e.start("127.0.0.1", 0)
    try:
        hb, pb = await e.add_port("127.0.0.1", 0, "B")
        a = await _client(e, "A")
        b = await RawClient.connect(hb, pb, "B")
        await a.login_and_navigate()
        # One device: the mode set through port A holds on port B.
        (ok,) = await b.call(nav350.SetAccessModeRequest())
        assert ok == nav350.SetAccessModeAnswer(1)
        sa = nav350.to_scan(await _poll(a))
        sb = nav350.to_scan(await _poll(b, nav350.GetPoseDataRequest(0, 2)))
        assert sb.stamp_ms in (sa.stamp_ms, sa.stamp_ms + 125)
        await a.close()
        await b.close()
    finally:
        await e.stop()


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_fault_switches(dialect: str) -> None:
    e = _emulator(faults=Faults(drop_after=3, corrupt_at=2))
    await e.start("127.0.0.1", 0)
    try:
        c = await _client(e, dialect)
        await c.login_and_navigate()
        assert (await _poll(c)).error_code == 0
        c.send(POLL)
        assert await c.answer() == nav350.MethodAck("mNPOSGetData")
        # The second answer is damaged on the wire.
        if dialect == "B":
            with pytest.raises(TimeoutError):
                await c.answer(timeout=0.6)
            assert c.framer.counters()["bad_checksum"] >= 1
        else:
            with pytest.raises(Exception, match=r"(?i)decode|expected|token|short|end"):
                nav350.decode(await c.telegram())
        assert (await _poll(c)).error_code == 0  # the third; then the connection drops
        c.send(POLL)
        with pytest.raises(ConnectionResetError):
            while True:
                await c.answer(timeout=2.0)
        # The next connection is served cleanly (faults hit the first connection only).
        d = await _client(e, dialect)
        await d.login_and_navigate()
        for _ in range(4):
            assert (await _poll(d)).error_code == 0
        await d.close()
    finally:
        await e.stop()


async def test_stall_and_slow_answers() -> None:
    e = _emulator(faults=Faults(stall_after=1, answer_delay=0.3))
    await e.start("127.0.0.1", 0)
    try:
        c = await _client(e, "B")
        c.send(nav350.ReadVariableRequest("SCdevicestate"))
        with pytest.raises(TimeoutError):
            await c.answer(timeout=0.1)  # a slow device
        assert await c.answer(timeout=2.0) == nav350.DeviceStateAnswer(1)
        await c.login_and_navigate()
        assert (await _poll(c)).error_code == 0
        c.send(POLL)
        assert await c.answer() == nav350.MethodAck("mNPOSGetData")
        with pytest.raises(TimeoutError):
            await c.answer(timeout=1.0)  # stalled
        await c.close()
    finally:
        await e.stop()


async def test_replay_serves_a_recording_in_either_dialect(tmp_path: Path) -> None:
    room = builtin_room("racks")
    poses = random_static_poses(room, 5, seed=2)
    model = SensorModel()
    rec = tmp_path / "r.cola"
    write_dataset(room, StaticTrajectory(poses), model, seed=4, people=0, dialect="A",
                  output=rec, truth=None, room_out=None)
    answers = load_replay(rec)
    assert len(answers) == 5
    e = NavEmulator(replay=answers)
    await e.start("127.0.0.1", 0)
    try:
        c = await _client(e, "B")
        await c.login_and_navigate()
        got = [nav350.to_scan(await _poll(c)) for _ in range(4)]
        # The recording has RSSI; after a data format without it, the replay leaves it out,
        # as the device does (a client that skips RSSI must not be sent it anyway).
        assert all(a.rssi is not None for a in answers) and all(s.rssi is not None for s in got)
        await c.call(nav350.WriteVariableRequest("NAVScanDataFormat", (1, 0)))
        last = await _poll(c)
        assert last.rssi is None and last.dist is not None
        got.append(nav350.to_scan(last))
        for s, a in zip(got, answers, strict=True):
            ref = nav350.to_scan(a)
            assert s.stamp_ms == ref.stamp_ms
            np.testing.assert_array_equal(s.ranges, ref.ranges)
        c.send(POLL)
        with pytest.raises(ConnectionResetError):  # the recording is over
            while True:
                await c.answer(timeout=2.0)
        assert e.truth_for_stamp(0) is None
    finally:
        await e.stop()


@pytest.mark.parametrize("dialect", ["A", "B"])
def test_answer_for_frame_round_trips_through_the_codec(dialect: str) -> None:
    from roompose.core.room import parse_room
    from roompose.sim import simulate_frames

    frames = []
    two = parse_room({"format": "roompose.room/1", "name": "two", "walls": [
        [[-6, -4], [6, -4], [6, 4], [-6, 4]]], "landmarks": [
        {"id": "R1", "kind": "reflector", "x": 5.9, "y": 0.0},
        {"id": "R7", "kind": "reflector", "x": -5.9, "y": 1.0}]})
    for room in (builtin_room("paper"), two):  # the second has too few reflectors for a pose
        poses = random_static_poses(room, 6, seed=8)
        frames += simulate_frames(room, StaticTrajectory(poses), seed=1, people=1)
    no_pose = 0
    for f in frames:
        for command in ("mNPOSGetData", "mNLMDGetData"):
            wire = nav350.encode(answer_for_frame(f, command=command), dialect)  # type: ignore[arg-type]
            ans = nav350.decode(nav350.frame_one(wire))
            s = nav350.to_scan(ans)
            np.testing.assert_array_equal(s.ranges, f.scan.ranges)
            np.testing.assert_array_equal(s.rssi, f.scan.rssi)
            assert s.stamp_ms == f.scan.stamp_ms
            assert len(s.reflectors) == len(f.scan.reflectors)
            for got, ref in zip(s.reflectors, f.scan.reflectors, strict=True):
                assert got.global_id == ref.global_id
                assert math.hypot(got.x - ref.x, got.y - ref.y) < 0.002
            dp, ref_dp = s.device_pose, f.scan.device_pose
            if command == "mNLMDGetData" or ref_dp is None:
                assert dp is None
                no_pose += ref_dp is None
                if command == "mNPOSGetData":
                    assert ans.error_code == 4  # no position, scan still sent
            else:
                assert ans.error_code == 0 and dp is not None
                assert abs(dp.x - ref_dp.x) <= 5e-4 and abs(dp.y - ref_dp.y) <= 5e-4
                assert abs(math.remainder(dp.theta - ref_dp.theta, 2 * math.pi)) < 2e-5
                assert dp.reflectors_used == ref_dp.reflectors_used
                assert dp.timestamp_ms == f.scan.stamp_ms
    assert no_pose >= 1


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_garbage_from_a_client_does_not_break_the_device(emu: NavEmulator, dialect: str) -> None:
    rng = np.random.default_rng(5)
    c = await _client(emu, dialect)
    # Random bytes, STX-framed junk and a truncated frame, then a valid session.
    c.writer.write(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    junk = nav350.frame(b"sMN \xff\xfe", dialect)  # type: ignore[arg-type]
    c.writer.write(junk + nav350.encode(nav350.SetAccessModeRequest(), dialect)[:7])  # type: ignore[arg-type]
    await c.writer.drain()
    other = await _client(emu, dialect)  # the device still serves everyone
    assert await other.call(nav350.ReadVariableRequest("SCdevicestate")) == [nav350.DeviceStateAnswer(1)]
    await other.close()
    await c.close()
    d = await _client(emu, dialect)
    await d.login_and_navigate()
    assert (await _poll(d)).error_code == 0
    await d.close()


async def test_replay_start_begins_every_connection_further_along_the_recording(tmp_path: Path) -> None:
    """``replay_start``: devices that share a recording each start somewhere else along it
    (the service bench spreads its fleet over the drive this way)."""
    room = builtin_room("racks")
    rec = tmp_path / "r.cola"
    write_dataset(room, StaticTrajectory(random_static_poses(room, 5, seed=3)), SensorModel(), seed=4,
                  people=0, dialect="A", output=rec, truth=None, room_out=None)
    answers = load_replay(rec)
    e = NavEmulator(replay=answers, replay_start=3)
    await e.start("127.0.0.1", 0)
    try:
        c = await _client(e, "A")
        await c.login_and_navigate()
        got = [nav350.to_scan(await _poll(c)) for _ in range(2)]
        assert [s.stamp_ms for s in got] == [nav350.to_scan(a).stamp_ms for a in answers[3:]]
        c.send(POLL)
        with pytest.raises(ConnectionResetError):  # two answers from the fourth: the end
            while True:
                await c.answer(timeout=2.0)
    finally:
        await e.stop()
