"""SensorClient against a scripted fake NAV-350 on real loopback TCP sockets."""

from __future__ import annotations

import asyncio
import contextlib
import random
import time
from collections.abc import AsyncIterator, Callable

import numpy as np
import pytest
from tests.helpers.nav350 import FakeNav350, Script, ranges_mm

from roompose.runtime.sensor import ReceivedFrame, SensorClient, SensorConfig

SESSION = [
    ("sRN", "SCdevicestate"),
    ("sMN", "SetAccessMode"),
    ("sMN", "mNEVAChangeState"),
    ("sWN", "NEVACurrLayer"),
    ("sWN", "NLMDLandmarkDataFormat"),
    ("sWN", "NAVScanDataFormat"),
    ("sWN", "NPOSPoseDataFormat"),
    ("sMN", "mNEVAChangeState"),
]


def config(port: int, **kw: object) -> SensorConfig:
    base: dict[str, object] = {
        # Generous against a loaded CI machine; the stall test sets its own short timeout.
        "probe_timeout": 0.5,
        "request_timeout": 2.0,
        "mode_change_timeout": 2.0,
        "connect_timeout": 1.0,
        "backoff_base": 0.05,
        "backoff_cap": 0.2,
        "standby_timeout": 0.5,
    }
    base.update(kw)
    return SensorConfig("127.0.0.1", port, **base)  # type: ignore[arg-type]


async def until(pred: Callable[[], bool], what: str, timeout: float = 10.0) -> None:
    """Wait for a condition (a bound on a hang, not a timing assertion)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not pred():
        if loop.time() > end:
            raise AssertionError(f"never happened: {what}")
        await asyncio.sleep(0.01)


class Running:
    def __init__(self, client: SensorClient, frames: list[ReceivedFrame]) -> None:
        self.client = client
        self.frames = frames


@contextlib.asynccontextmanager
async def running(port: int, **kw: object) -> AsyncIterator[Running]:
    frames: list[ReceivedFrame] = []
    client = SensorClient(config(port, **kw), frames.append, rng=random.Random(7))
    task = asyncio.create_task(client.run())
    try:
        yield Running(client, frames)
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert client.state == "stopped"


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_full_session_order_and_frames(dialect: str) -> None:
    t0 = time.monotonic()
    async with FakeNav350(dialect) as dev, running(dev.port) as r:  # type: ignore[arg-type]
        await until(lambda: len(r.frames) >= 5, "5 frames")
        assert r.client.state == "streaming"
        assert r.client.dialect == dialect
        reqs = dev.requests(1)
        assert reqs[: len(SESSION)] == SESSION
        assert set(reqs[len(SESSION) :]) == {("sMN", "mNPOSGetData")}
        f = r.frames[0]
        s = f.scan
        assert s.n == 1440 and f.nbytes > 8000
        want = ranges_mm(0) / 1000.0
        np.testing.assert_array_equal(np.isnan(s.ranges), want == 0)
        np.testing.assert_allclose(s.ranges[want > 0], want[want > 0])
        assert s.stamp_ms == 1_000_000
        assert s.device_pose is not None and s.device_pose.x == pytest.approx(1.0)
        assert len(s.reflectors) == 3
        assert [fr.scan.stamp_ms for fr in r.frames[:5]] == [1_000_000 + 125 * k for k in range(5)]
        monos = [fr.received_mono for fr in r.frames[:5]]
        assert monos == sorted(monos) and monos[0] >= t0
        assert all(abs(fr.received_at - time.time()) < 60 for fr in r.frames[:5])
        st = r.client.status()
        assert st["counters"]["frames"] >= 5 and st["counters"]["bytes"] > 5 * 8000
        assert st["counters"]["timeouts"] == 0 and st["counters"]["reconnects"] == 0
    # On cancel the client put the device back to standby.
    assert dev.requests()[-1] == ("sMN", "mNEVAChangeState")
    assert dev.mode == 1


async def test_landmark_mode_without_device_pose() -> None:
    async with FakeNav350("B") as dev, running(dev.port, use_device_pose=False) as r:
        await until(lambda: len(r.frames) >= 3, "3 frames")
        reqs = dev.requests(1)
        assert reqs[: len(SESSION)] == SESSION
        assert reqs[len(SESSION)] == ("sMN", "mNLMDGetData")
        assert all(fr.scan.device_pose is None for fr in r.frames)
        assert all(fr.scan.n == 1440 for fr in r.frames)


async def test_forced_dialect_skips_fallback() -> None:
    async with FakeNav350("A") as dev, running(dev.port, dialect="A") as r:
        await until(lambda: len(r.frames) >= 2, "2 frames")
        assert dev.requests(1)[0] == ("sRN", "SCdevicestate")
        assert r.client.dialect == "A"


async def test_sfa_on_login_reconnects_and_sfa_on_format_is_tolerated() -> None:
    script = Script(sfa={"SetAccessMode": 1, "NLMDLandmarkDataFormat": 3})
    async with FakeNav350("A", script=script) as dev, running(dev.port) as r:
        await until(lambda: len(r.frames) >= 3, "3 frames")
        c = r.client.counters
        assert c["sfa"] == {1: 1, 3: 1}
        assert c["reconnects"] == 1 and dev.connections == 2
        assert dev.requests(1) == SESSION[:2]  # the session ended at the refused login
        assert dev.requests(2)[: len(SESSION)] == SESSION


async def test_error_code_4_frames_and_error_code_1_reenters_mode() -> None:
    script = Script(poll_errors=[4, 4, 1])
    async with FakeNav350("B", script=script) as dev, running(dev.port) as r:
        await until(lambda: len(r.frames) >= 6, "6 frames")
        assert [f.error_code for f in r.frames[:2]] == [4, 4]
        assert all(f.scan.device_pose is None for f in r.frames[:2])
        assert r.frames[2].error_code == 0 and r.frames[2].scan.device_pose is not None
        assert r.client.counters["error_codes"] == {4: 2, 1: 1}
        assert dev.connections == 1 and r.client.counters["reconnects"] == 0
        reqs = dev.requests(1)[len(SESSION) :]
        polls = ("sMN", "mNPOSGetData")
        # poll ×3 (4, 4, 1) → mode 4 again → polling resumes on the same connection
        assert reqs[:5] == [polls, polls, polls, ("sMN", "mNEVAChangeState"), polls]


async def test_stalled_device_times_out_and_client_resumes() -> None:
    script = Script(stall_after=3)
    async with FakeNav350("A", script=script) as dev, running(dev.port, request_timeout=0.5) as r:
        await until(lambda: len(r.frames) >= 6, "frames after the stall")
        c = r.client.counters
        assert c["timeouts"] == 1 and c["reconnects"] == 1 and dev.connections == 2
        assert r.client.last_error is not None and "no answer to sMN mNPOSGetData" in r.client.last_error


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_close_mid_frame_then_resume(dialect: str) -> None:
    script = Script(close_mid_frame_after=2)
    async with FakeNav350(dialect, script=script) as dev, running(dev.port) as r:  # type: ignore[arg-type]
        await until(lambda: len(r.frames) >= 5, "frames after the cut")
        assert dev.connections == 2 and r.client.counters["reconnects"] == 1
        assert r.client.dialect == dialect


async def test_device_restart_then_resume() -> None:
    async with FakeNav350("B", script=Script(poll_delay=0.005)) as dev, running(dev.port) as r:
        await until(lambda: len(r.frames) >= 3, "first frames")
        await dev.restart(down_for=0.4)
        n = len(r.frames)
        await until(lambda: len(r.frames) >= n + 3, "frames after the restart")
        assert r.client.counters["reconnects"] >= 1
        assert r.client.state == "streaming"


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_malformed_answer_and_garbage_are_counted_and_skipped(dialect: str) -> None:
    script = Script(malformed_after=2, garbage=b"\xff\x00junk\x03")
    async with FakeNav350(dialect, script=script) as dev, running(dev.port) as r:  # type: ignore[arg-type]
        await until(lambda: len(r.frames) >= 5, "frames after the bad one")
        c = r.client.counters
        assert c["malformed"] == 1
        assert c["resyncs"] >= 5  # garbage before every ack and answer
        assert dev.connections == 1 and c["reconnects"] == 0
        # the broken answer (seq 2) is the only one missing
        stamps = [f.scan.stamp_ms for f in r.frames[:4]]
        assert stamps == [1_000_000, 1_000_125, 1_000_375, 1_000_500]


async def test_no_device_keeps_backing_off_without_raising(port: int) -> None:
    async with running(port) as r:
        await until(lambda: r.client.counters["reconnects"] >= 3, "3 reconnect attempts")
        assert r.client.state in ("backoff", "connecting")
        assert r.frames == []
        assert r.client.last_error is not None


def test_backoff_is_jittered_exponential_and_capped() -> None:
    c = SensorClient(
        SensorConfig("x", backoff_base=0.5, backoff_cap=8.0), lambda f: None,
        rng=random.Random(1),
    )
    for attempt in range(12):
        ceiling = min(8.0, 0.5 * 2**attempt)
        d = [c._backoff(attempt) for _ in range(50)]
        assert all(ceiling / 2 <= x <= ceiling for x in d)
        assert len(set(d)) > 40  # jittered, not a fixed ladder


async def test_sfa_to_a_poll_reconnects_and_resumes() -> None:
    script = Script(sfa={"mNPOSGetData": 0x0D})  # server busy, once
    async with FakeNav350("B", script=script) as dev, running(dev.port) as r:
        await until(lambda: len(r.frames) >= 3, "frames after the sFA")
        c = r.client.counters
        assert c["sfa"] == {0x0D: 1} and c["reconnects"] == 1 and dev.connections == 2
        assert r.client.last_error == "sFA 0xd (server busy) to sMN mNPOSGetData"
        assert dev.requests(1)[-1] == ("sMN", "mNPOSGetData")
