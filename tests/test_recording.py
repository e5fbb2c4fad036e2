"""Recording and replay: `roompose record` against a fake NAV-350, RecordingSource, read_scans."""

from __future__ import annotations

import asyncio
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from tests.helpers.nav350 import FakeNav350, Script, pose_answer, ranges_mm

from roompose import nav350
from roompose.errors import RecordingError
from roompose.runtime.recording import RecordingSource, RecordingWriter, read_scans


async def _record(port: int, out: Path, *extra: str) -> tuple[int, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "roompose.cli", "record", "--sensor", f"127.0.0.1:{port}",
        "--output", str(out), *extra,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )
    _, err = await proc.communicate()
    assert proc.returncode is not None
    return proc.returncode, err.decode()


@pytest.mark.parametrize("dialect", ["A", "B"])
async def test_record_cli_then_replay_frame_for_frame(tmp_path: Path, dialect: str) -> None:
    out = tmp_path / "rec.cola"
    async with FakeNav350(dialect, script=Script(poll_delay=0.01)) as dev:  # type: ignore[arg-type]
        rc, err = await _record(dev.port, out, "--seconds", "1.5")
    assert rc == 0, err
    m = re.search(r"recorded (\d+) frames", err)
    assert m, err
    n = int(m.group(1))
    assert 5 <= n <= dev.polls
    raw = out.read_bytes()
    assert raw[:4] == (b"\x02\x02\x02\x02" if dialect == "B" else b"\x02sRA")
    scans = list(read_scans(out))
    assert len(scans) == n
    # Frame for frame: the device's answers 0..n-1, in order, with their ranges.
    assert [s.stamp_ms for s in scans] == [1_000_000 + 125 * k for k in range(n)]
    for k in (0, n - 1):
        want = ranges_mm(k) / 1000.0
        np.testing.assert_allclose(scans[k].ranges[want > 0], want[want > 0])
    replayed = [f async for f in RecordingSource(out)]
    assert [f.scan.stamp_ms for f in replayed] == [s.stamp_ms for s in scans]
    assert all(f.nbytes > 8000 for f in replayed)
    # The file is exactly the framed telegrams: re-framing it leaves nothing over.
    fr = nav350.Framer()
    tels = fr.feed(raw)
    assert fr.skipped_bytes == 0 and fr.buffered == 0 and b"".join(t.raw for t in tels) == raw


async def test_record_cli_errors(tmp_path: Path, port: int) -> None:
    rc, err = await _record(port, tmp_path / "x.cola", "--seconds", "0.4")
    assert rc == 1 and f"no frames received from 127.0.0.1:{port}" in err
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "roompose.cli", "record", "--sensor", "nohost:notaport",
        "--output", str(tmp_path / "y.cola"), stderr=asyncio.subprocess.PIPE,
    )
    _, e2 = await proc.communicate()
    assert proc.returncode == 2 and "port is not a number" in e2.decode()


def _write(path: Path, msgs: list[nav350.Message], dialect: str) -> None:
    with RecordingWriter(path) as w:
        for msg in msgs:
            w.write(nav350.encode(msg, dialect))  # type: ignore[arg-type]


async def test_paced_replay_follows_device_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "p.cola"
    answers = [pose_answer(k) for k in (0, 1, 2, 10)]  # gaps 125, 125, 1000 ms
    _write(path, [nav350.MethodAck("mNPOSGetData"), *answers], "A")
    now = [100.0]
    sleeps: list[float] = []

    async def fake_sleep(dt: float) -> None:
        sleeps.append(dt)
        now[0] += dt

    src = RecordingSource(path, paced=True, sleep=fake_sleep, monotonic=lambda: now[0])
    frames = [f async for f in src]
    assert [f.scan.stamp_ms for f in frames] == [a.dist.timestamp_start for a in answers]  # type: ignore[union-attr]
    assert sleeps == pytest.approx([0.125, 0.125, 1.0])
    assert [f.received_mono for f in frames] == pytest.approx([100.0, 100.125, 100.25, 101.25])


async def test_replay_skips_and_counts_malformed(tmp_path: Path) -> None:
    path = tmp_path / "m.cola"
    good = [nav350.encode(pose_answer(k), "B") for k in range(3)]
    payload = bytearray(good[1][8:-1])
    k = payload.index(b"DIST1") + 5 + 4 + 4 + 4 + 2 + 4
    payload[k : k + 2] = (60000).to_bytes(2, "big")  # count larger than the telegram
    path.write_bytes(good[0] + b"\x00garbage" + nav350.frame(bytes(payload), "B") + good[2])
    src = RecordingSource(path)
    frames = [f async for f in src]
    assert [f.scan.stamp_ms for f in frames] == [1_000_000, 1_000_250]
    assert src.malformed == 1 and src.counters()["skipped_bytes"] == 8


def test_read_scans_lms111_capture(shared_dir: Path, tmp_path: Path) -> None:
    doc = json.loads((shared_dir / "data/sick/20210302_lms111.pcapng.json").read_text())
    path = tmp_path / "lms.cola"
    path.write_bytes(
        b"".join(
            bytes.fromhex(p["_source"]["layers"]["tcp"]["tcp.payload"].replace(":", ""))
            for p in doc
        )
    )
    scans = list(read_scans(path))
    assert len(scans) >= 170 and {s.n for s in scans} == {541}


def test_read_scans_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        list(read_scans(tmp_path / "missing.cola"))
    junk = tmp_path / "junk.cola"
    junk.write_bytes(b"\x00" * 100 + nav350.encode(nav350.WriteAck("NEVACurrLayer"), "A"))
    with pytest.raises(RecordingError, match="holds no scan frames"):
        list(read_scans(junk))
