"""The sensor client streams from the emulator on loopback and recovers from every fault."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from roompose.core.types import Scan
from roompose.errors import DecodeError
from roompose.nav350 import Telegram
from roompose.runtime.emulator import Faults, NavEmulator
from roompose.runtime.sensor import ReceivedFrame, SensorClient, SensorConfig
from roompose.sim import DriveTrajectory, builtin_room


def _emulator(faults: Faults | None = None, seed: int = 3) -> NavEmulator:
    room = builtin_room("paper")
    return NavEmulator(room, DriveTrajectory.through_room(room, seed=seed), seed=seed,
                       faults=faults)


def _config(e: NavEmulator, dialect: str) -> SensorConfig:
    assert e.address is not None
    host, port = e.address
    return SensorConfig(host=host, port=port, dialect=dialect,  # type: ignore[arg-type]
                        request_timeout=0.6, probe_timeout=0.4, connect_timeout=1.0,
                        backoff_base=0.1, backoff_cap=0.4, mode_change_timeout=2.0)


async def _stream_until(client: SensorClient, done: Callable[[], bool], limit: float) -> None:
    task = asyncio.create_task(client.run())
    try:
        async with asyncio.timeout(limit):
            while not done():
                await asyncio.sleep(0.05)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def test_streams_5_seconds_at_8hz_in_both_dialects_with_true_device_poses() -> None:
    e = _emulator()
    await e.start("127.0.0.1", 0)
    frames: dict[str, list[ReceivedFrame]] = {"A": [], "B": [], "auto": []}
    clients = {d: SensorClient(_config(e, d), frames[d].append) for d in frames}

    def spans_5s(d: str) -> bool:
        f = frames[d]
        return len(f) >= 2 and f[-1].scan.stamp_ms - f[0].scan.stamp_ms >= 5000

    try:
        await asyncio.gather(*(
            _stream_until(c, lambda d=d: spans_5s(d), 20.0) for d, c in clients.items()
        ))
    finally:
        await e.stop()
    for d, got in frames.items():
        st = clients[d].status()
        assert st["dialect"] == ("A" if d == "auto" else d)  # auto probes CoLa A first
        assert st["counters"]["malformed"] == 0 and st["counters"]["reconnects"] == 0
        stamps = np.array([f.scan.stamp_ms for f in got])
        steps = np.diff(stamps)
        assert np.all(steps > 0) and np.all(steps % 125 == 0)
        # 8 Hz, hardly a scan missed. The emulator keeps wall-clock time like the device, so a
        # poll that comes a whole period late (a loaded machine) skips one: a count of 41 for
        # 5 s failed a CI run that got 38 with 3 single skips, so the share is what is checked.
        assert stamps[-1] - stamps[0] >= 5000
        assert np.mean(steps == 125) > 0.9
        for f in got:
            truth = e.truth_for_stamp(f.scan.stamp_ms)
            dp = f.scan.device_pose
            assert truth is not None and dp is not None
            assert math.hypot(dp.x - truth.x, dp.y - truth.y) < 0.05
            assert abs(math.remainder(dp.theta - truth.theta, 2 * math.pi)) < 0.01
            assert f.scan.n == 1440 and np.isfinite(f.scan.ranges).mean() > 0.95


EXPECTED_COUNTERS = {
    "drop-A": {"resyncs": 0, "malformed": 0, "timeouts": 0, "reconnects": 1},
    "drop-B": {"resyncs": 0, "malformed": 0, "timeouts": 0, "reconnects": 1},
    "stall": {"resyncs": 0, "malformed": 0, "timeouts": 1, "reconnects": 1},
    "corrupt-A": {"resyncs": 1, "malformed": 1, "timeouts": 0, "reconnects": 0},
    "corrupt-B": {"resyncs": 2, "malformed": 0, "timeouts": 1, "reconnects": 1},
    "slow": {"resyncs": 0, "malformed": 0, "timeouts": 0, "reconnects": 0},
}


async def test_client_recovers_from_every_fault_switch() -> None:
    cases = {
        "drop-A": (Faults(drop_after=4), "A"),
        "drop-B": (Faults(drop_after=4), "B"),
        "stall": (Faults(stall_after=4), "B"),
        "corrupt-A": (Faults(corrupt_at=4), "A"),
        "corrupt-B": (Faults(corrupt_at=4), "B"),
        "slow": (Faults(answer_delay=0.15), "auto"),
    }
    emus = {k: _emulator(f, seed=i) for i, (k, (f, _)) in enumerate(cases.items())}
    for em in emus.values():
        await em.start("127.0.0.1", 0)
    frames: dict[str, list[ReceivedFrame]] = {k: [] for k in cases}
    clients = {k: SensorClient(_config(emus[k], d), frames[k].append) for k, (_, d) in cases.items()}
    try:
        await asyncio.gather(*(
            _stream_until(c, lambda k=k: len(frames[k]) >= 12, 25.0) for k, c in clients.items()
        ))
    finally:
        for em in emus.values():
            await em.stop()
    for k, got in frames.items():
        c = clients[k].status()["counters"]
        assert len(got) >= 12, k
        stamps = [f.scan.stamp_ms for f in got]
        assert stamps == sorted(set(stamps)), k  # in order, no duplicates
        for f in got:
            truth = emus[k].truth_for_stamp(f.scan.stamp_ms)
            assert truth is not None and f.scan.device_pose is not None
            assert math.hypot(f.scan.device_pose.x - truth.x, f.scan.device_pose.y - truth.y) < 0.05
        # What each fault does to the session, exactly (measured, the same on every run): a
        # drop is an EOF and one reconnect; a stall a poll timeout and one reconnect; a cut
        # CoLa A frame one resync and one malformed telegram, skipped without reconnecting; a
        # CoLa B checksum error two resyncs (the bad frame, then the hunt for the next STX),
        # its poll's timeout and one reconnect; slow answers nothing at all.
        counted = {n: c[n] for n in ("resyncs", "malformed", "timeouts", "reconnects")}
        assert counted == EXPECTED_COUNTERS[k], (k, c)
        if c["reconnects"]:
            assert emus[k].connections_seen >= 2


def test_roompose_emulate_and_roompose_record_make_a_valid_recording(tmp_path: Path) -> None:
    import subprocess
    import sys

    from roompose.cli import main
    from roompose.runtime.recording import read_scans

    proc = subprocess.Popen(
        [sys.executable, "-m", "roompose.cli", "emulate", "--scene", "paper", "--port", "0",
         "--seconds", "30", "--seed", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("listening on "), line
        hostport = line.split()[-1]
        out = tmp_path / "rec.cola"
        assert main(["record", "--sensor", hostport, "--output", str(out), "--seconds", "2"]) == 0
    finally:
        proc.terminate()
        proc.wait(10)
    scans = list(read_scans(out))
    assert len(scans) >= 8
    assert all(s.device_pose is not None and s.n == 1440 for s in scans)
    # A recording keeps the remission channel the service itself does not ask for.
    assert all(s.rssi is not None and s.rssi.size == 1440 for s in scans)
    stamps = [s.stamp_ms for s in scans]
    assert stamps == sorted(set(stamps)) and all(x % 125 == 0 for x in stamps)


async def test_the_service_asks_for_distances_only_unless_remission_is_set() -> None:
    """The session's ``NAVScanDataFormat``: ``1 0`` by default, so the device leaves the RSSI1
    channel out of every answer (a third to 40 % of its bytes, which nothing in the localizer
    reads), and ``1 1`` with ``remission=True``, whose frames then carry the device's RSSI
    exactly. A session that kept asking for RSSI, or dropped it when asked, fails here."""
    e = _emulator()
    await e.start("127.0.0.1", 0)
    got: dict[bool, list[ReceivedFrame]] = {False: [], True: []}
    fmt: dict[bool, tuple[int, int]] = {}
    try:
        for remission in (False, True):
            cfg = replace(_config(e, "B"), remission=remission)
            client = SensorClient(cfg, got[remission].append)
            await _stream_until(client, lambda r=remission: len(got[r]) >= 3, 20.0)
            fmt[remission] = e.state.scan_format
    finally:
        await e.stop()
    assert fmt == {False: (1, 0), True: (1, 1)}
    assert all(f.scan.rssi is None for f in got[False])
    for f in got[True]:
        k = e.sim.index_for_stamp(f.scan.stamp_ms) if e.sim is not None else -1
        np.testing.assert_array_equal(f.scan.rssi, e.frame(k).scan.rssi)
    # Without RSSI an answer is smaller on the wire (the bytes the event loop reads and decodes).
    assert max(f.nbytes for f in got[False]) < 0.75 * min(f.nbytes for f in got[True])


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_a_session_delivering_telegrams_hands_over_the_answers_undecoded(dialect: str) -> None:
    """``deliver_telegrams`` (the service's sessions): each frame holds the poll's answer as
    framed, with the errorCode read off it, and decodes to the scan the device sent (the
    emulator's own frame for that stamp, its true device pose). A corrupted answer is handed
    over too and fails to decode where it is used; when the consumer reports one
    (``frame_undecodable``), the session decodes the next answer itself, and goes back to
    handing them over once one decodes."""
    e = _emulator(Faults(corrupt_at=5) if dialect == "A" else None)
    await e.start("127.0.0.1", 0)
    got: list[ReceivedFrame] = []
    client: SensorClient

    def take(f: ReceivedFrame) -> None:
        got.append(f)
        if len(got) == 2:
            client.frame_undecodable("the consumer's reason")

    client = SensorClient(replace(_config(e, dialect), deliver_telegrams=True), take)
    try:
        await _stream_until(client, lambda: len(got) >= 7, 20.0)
    finally:
        await e.stop()
    kinds = ["scan" if isinstance(f.content, Scan) else "telegram" for f in got]
    assert kinds[:7] == ["telegram", "telegram", "scan", *["telegram"] * 4]
    assert all(f.error_code == 0 for f in got)
    assert all(f.content.dialect == dialect for f in got if isinstance(f.content, Telegram))
    good = []
    for f in got:
        try:
            good.append(f.scan)
        except DecodeError:
            continue
    # The cut CoLa A answer (the fifth) is the only one that does not decode.
    assert len(good) == len(got) - (1 if dialect == "A" else 0)
    for s in good:
        assert e.sim is not None
        want = e.frame(e.sim.index_for_stamp(s.stamp_ms)).scan
        assert s.device_pose is not None and want.device_pose is not None
        assert math.hypot(s.device_pose.x - want.device_pose.x, s.device_pose.y - want.device_pose.y) < 2e-3
        finite = np.isfinite(want.ranges)
        np.testing.assert_array_equal(np.isfinite(s.ranges), finite)
        assert np.abs(s.ranges[finite] - want.ranges[finite]).max() <= 5e-4  # mm on the wire
    st = client.status()
    assert st["counters"]["malformed"] == 1  # the consumer's report; nothing else judged here
    assert st["last_error"] == "malformed answer: the consumer's reason"
