"""Odometry in recordings: ``roompose sim --odometry``, the client's ``mNPOSSetSpeed`` kept by
``roompose record``, the emulator's answers, old files still read, ``localize --odometry``."""

from __future__ import annotations

import asyncio
import json
import math
import random
import sys
from pathlib import Path

import numpy as np
import pytest
from tests.helpers.service import emulated_sensor

from roompose import nav350
from roompose.cli import main
from roompose.runtime.recording import (
    RecordingWriter,
    read_odometry,
    read_scans,
    read_scans_with_odometry,
)
from roompose.runtime.sensor import SensorClient, SensorConfig
from roompose.sim import held_twists, readings_per_frame
from roompose.sim.odometry import OdometryReading


def _sim(tmp_path: Path, name: str, *extra: str) -> Path:
    out = tmp_path / f"{name}.cola"
    rc = main(["sim", "--scene", "paper", "--trajectory", "drive:3", "--seed", "5",
               "--output", str(out), "--room", str(tmp_path / "room.json"), *extra])
    assert rc == 0
    return out


def test_sim_writes_odometry_beside_truth_and_into_the_recording(tmp_path: Path) -> None:
    plain = _sim(tmp_path, "plain")
    odom_path = tmp_path / "odom.jsonl"
    with_odom = _sim(tmp_path, "odom", "--odometry", str(odom_path))
    # Old files and old readers: the scans of both recordings are the same, and a file
    # without odometry has none.
    a, b = list(read_scans(plain)), list(read_scans(with_odom))
    assert len(a) == len(b) == 24
    assert all(x.stamp_ms == y.stamp_ms and np.array_equal(x.ranges, y.ranges, equal_nan=True)
               for x, y in zip(a, b, strict=True))
    assert read_odometry(plain) == []
    # The JSON lines: every 50 Hz reading over the 3 s, the REST/MQTT sample shape.
    lines = [json.loads(x) for x in odom_path.read_text().splitlines()]
    assert len(lines) == 151 and lines[0]["stamp"] == 0 and lines[-1]["stamp"] == 3000
    assert set(lines[0]) == {"stamp", "x", "y", "theta", "vx", "vy", "omega"}
    # The recording: one mNPOSSetSpeed per frame, the velocity held to the next tick,
    # rounded to the device's units (mm/s, mdeg/s).
    rec = read_odometry(with_odom)
    readings = [OdometryReading(d["stamp"], d["x"], d["y"], d["theta"], d["vx"], d["vy"],
                                d["omega"]) for d in lines]
    want = held_twists(readings_per_frame(readings))[: len(a)]
    assert [s.stamp_ms for s in rec] == [r.stamp_ms for r in want]
    for s, r in zip(rec, want, strict=True):
        assert s.twist is not None and s.pose is None
        assert s.twist[0] == pytest.approx(r.vx_m_s, abs=6e-4)
        assert s.twist[2] == pytest.approx(r.omega_rad_s, abs=math.radians(0.0006))
    # Scan by scan: every sample handed out once, in stamp order, none ahead of its scan
    # by more than the lookahead.
    pairs = list(read_scans_with_odometry(with_odom))
    handed = [s for _, ss in pairs for s in ss]
    assert handed == sorted(rec, key=lambda s: s.stamp_ms)
    for scan, ss in pairs:
        assert all(s.stamp_ms <= scan.stamp_ms + 250 for s in ss)


def test_sim_odometry_scale_error_against_the_truth_file(tmp_path: Path) -> None:
    # Only a 5 % scale error: the odometry path is 1.05 × the truth's (frame starts, 8 Hz).
    odom = tmp_path / "o.jsonl"
    truth = tmp_path / "t.jsonl"
    _sim(tmp_path, "p", "--odometry", str(odom), "--truth", str(truth), "--odom-scale", "0.05",
         "--odom-bias", "0", "--odom-slip", "0")
    lines = [json.loads(x) for x in odom.read_text().splitlines()]
    xy = np.array([(d["x"], d["y"]) for d in lines])
    odo_len = float(np.hypot(*np.diff(xy, axis=0).T).sum())
    t = [json.loads(x) for x in truth.read_text().splitlines()]
    txy = np.array([(d["x"], d["y"]) for d in t])
    true_len = float(np.hypot(*np.diff(txy, axis=0).T).sum())
    # the truth covers 23 steps of 125 ms (2.875 s) of the 3 s odometry; drive speed 1.5 m/s
    assert true_len == pytest.approx(1.5 * 2.875, rel=0.01)
    assert odo_len == pytest.approx(1.05 * 1.5 * 3.0, rel=0.01)


async def test_client_sends_speed_and_the_recording_keeps_it(tmp_path: Path) -> None:
    path = tmp_path / "live.cola"
    async with emulated_sensor("paper", seed=2, speed=0.5) as emu:
        with RecordingWriter(path) as w:
            frames: list[object] = []
            client = SensorClient(
                SensorConfig("127.0.0.1", emu.address[1], speed_interval_s=0.0),
                frames.append, on_telegram=w.write_telegram, on_sent=w.write,
                rng=random.Random(1),
            )
            task = asyncio.create_task(client.run())
            try:
                sent: list[nav350.SetSpeedRequest] = []
                for k in range(4):
                    while len(frames) < 2 * (k + 1):
                        await asyncio.sleep(0.01)
                    req = nav350.speed_request(0.1 * (k + 1), -0.02, 0.01 * k, 1000 + 125 * k)
                    client.set_speed(req)
                    sent.append(req)
                    while client.status()["counters"]["speed_sent"] < k + 1:
                        await asyncio.sleep(0.01)
                # a newer velocity before the client could send supersedes the older one
                client.set_speed(nav350.speed_request(9.0, 0, 0, 5000))
                client.set_speed(nav350.speed_request(0.3, 0, 0, 5001))
                sent.append(nav350.speed_request(0.3, 0, 0, 5001))
                while client.status()["counters"]["speed_sent"] < 5:
                    await asyncio.sleep(0.01)
            finally:
                task.cancel()
                with pytest.raises(asyncio.CancelledError):
                    await task
        c = client.status()["counters"]
        assert (c["speed_sent"], c["speed_refused"], c["speed_superseded"]) == (5, 0, 1)
        assert emu.speeds_received == 5 and emu.last_speed == sent[-1]
    rec = read_odometry(path)
    assert [s.stamp_ms for s in rec] == [r.timestamp for r in sent]
    assert [s.twist for s in rec] == [nav350.speed_si(r) for r in sent]
    assert len(list(read_scans(path))) >= 8


async def test_emulator_refuses_speed_outside_navigation_mode() -> None:
    async with emulated_sensor("paper") as emu:
        reader, writer = await asyncio.open_connection("127.0.0.1", emu.address[1])
        try:
            framer = nav350.Framer("B")

            async def ask(msg: nav350.Message) -> nav350.Message:
                writer.write(nav350.encode(msg, "B"))
                await writer.drain()
                while True:
                    for tel in framer.feed(await asyncio.wait_for(reader.read(65536), 5)):
                        ans = nav350.decode(tel)
                        if not isinstance(ans, nav350.MethodAck):
                            return ans

            speed = nav350.speed_request(0.5, 0.0, 0.1, 77)
            assert await ask(speed) == nav350.SetSpeedAnswer(1)  # standby: wrong mode
            await ask(nav350.SetAccessModeRequest(3, nav350.PASSWORD_AUTHORIZED_CLIENT))
            assert await ask(nav350.ChangeStateRequest(4)) == nav350.ChangeStateAnswer(0, 4)
            assert await ask(speed) == nav350.SetSpeedAnswer(0)
            assert emu.speeds_received == 1 and emu.last_speed == speed
        finally:
            writer.close()


async def test_record_cli_sends_and_keeps_odometry_lines(tmp_path: Path) -> None:
    odom = tmp_path / "odom.jsonl"
    odom.write_text(json.dumps({"stamp": 4242, "vx": 0.75, "vy": 0.0, "omega": -0.1}) + "\n"
                    + "not json\n")
    out = tmp_path / "rec.cola"
    async with emulated_sensor("paper", seed=1) as emu:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "roompose.cli", "record", "--sensor",
            f"127.0.0.1:{emu.address[1]}", "--output", str(out), "--seconds", "2",
            "--odometry", str(odom), stderr=asyncio.subprocess.PIPE,
        )
        _, err = await asyncio.wait_for(proc.communicate(), 60)
        assert proc.returncode == 0, err.decode()
        assert "1 mNPOSSetSpeed sent of 2 odometry lines (1 bad)" in err.decode()
        assert emu.speeds_received == 1
    rec = read_odometry(out)
    assert len(rec) == 1 and rec[0].stamp_ms == 4242
    assert rec[0].twist == pytest.approx((0.75, 0.0, -0.1), abs=1e-5)


def test_localize_odometry_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plain = _sim(tmp_path, "plain")
    room = str(tmp_path / "room.json")
    rc = main(["localize", "--room", room, "--input", str(plain), "--odometry", "log"])
    assert rc == 2 and "holds no odometry" in capsys.readouterr().err
    assert main(["localize", "--room", room, "--input", str(plain), "--odometry", "none",
                 "--output", str(tmp_path / "a.jsonl")]) == 0
    with_odom = _sim(tmp_path, "odom", "--odometry", str(tmp_path / "o.jsonl"))
    out = tmp_path / "b.jsonl"
    assert main(["localize", "--room", room, "--input", str(with_odom), "--odometry", "log",
                 "--output", str(out)]) == 0
    msgs = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(msgs) == 24
    assert sum(m["status"] == "tracking" for m in msgs) >= 20
