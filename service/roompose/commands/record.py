"""``roompose record --sensor HOST:PORT --output REC.cola [--seconds N] [--dialect auto|A|B]
[--odometry ODOM.jsonl|-]``.

Runs the normal sensor session and writes every telegram the device sends, byte for byte,
to the output file. Without ``--seconds`` it records until interrupted (Ctrl-C).

``--odometry`` reads odometry samples as JSON lines (the REST/MQTT sample of
docs/odometry.md, integer sensor-clock stamps) from a file or a pipe (``-`` = stdin) while
recording, hands each velocity to the device as ``sMN mNPOSSetSpeed`` (≤ 8 Hz, newest
wins) and writes every request sent into the recording, where ``roompose localize`` finds it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from roompose.commands.progress import Progress
from roompose.core.types import Pose2D
from roompose.errors import InputError, RoomposeError
from roompose.nav350 import Telegram, is_pose_answer_payload
from roompose.odomsg import OdometrySampleIn
from roompose.runtime.recording import RecordingWriter
from roompose.runtime.sensor import ReceivedFrame, SensorClient, SensorConfig, run_until
from roompose.runtime.speedfeed import SpeedFeed

HELP = "record the raw telegrams of a NAV-350 to a .cola file"


def parse_hostport(text: str, default_port: int = 2111) -> tuple[str, int]:
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = text, str(default_port)
    host = host.strip("[]")
    if not host:
        raise InputError(f"--sensor {text!r}: expected HOST:PORT")
    try:
        port = int(port_s)
    except ValueError:
        raise InputError(f"--sensor {text!r}: port is not a number") from None
    if not 0 < port < 65536:
        raise InputError(f"--sensor {text!r}: port out of range")
    return host, port


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sensor", required=True, metavar="HOST:PORT", help="NAV-350 address")
    p.add_argument("--output", required=True, metavar="REC.cola", help="recording to write")
    p.add_argument("--seconds", type=float, default=None,
                   help="stop after N seconds (default: until Ctrl-C)")
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="give up when no frame arrived within S seconds of the start (default 10)")
    p.add_argument("--dialect", choices=["auto", "A", "B"], default="auto")
    p.add_argument(
        "--no-device-pose",
        action="store_true",
        help="landmark-detection mode 3 + mNLMDGetData instead of navigation mode 4",
    )
    p.add_argument(
        "--odometry",
        metavar="ODOM.jsonl|-",
        default=None,
        help="odometry samples (JSON lines, sensor-clock stamps) to send to the device with "
        "mNPOSSetSpeed; what is sent is recorded",
    )


def _ignore(_: ReceivedFrame) -> None:
    pass


class _OdometryLines:
    """Feeds JSON-line odometry samples to the client from a daemon thread (a pipe may block
    forever; the recording must still stop on time)."""

    def __init__(self, stream: TextIO, client: SensorClient) -> None:
        self.stream = stream
        self.client = client
        self.lines = 0
        self.bad = 0
        self._feed = SpeedFeed()

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        threading.Thread(target=self._read, args=(loop,), daemon=True).start()

    def _read(self, loop: asyncio.AbstractEventLoop) -> None:
        try:
            for line in self.stream:
                if line.strip():
                    loop.call_soon_threadsafe(self._take, line)
        except (ValueError, OSError, RuntimeError):
            pass  # the stream was closed or the loop ended: the recording is over

    def _take(self, line: str) -> None:
        self.lines += 1
        try:
            s = OdometrySampleIn.model_validate(json.loads(line))
            if not isinstance(s.stamp, int):
                raise ValueError("record takes sensor-clock stamps (integers) only")
        except ValueError:
            self.bad += 1
            return
        inp = s.to_input()
        pose = Pose2D(*inp.pose) if inp.pose is not None else None
        assert inp.stamp_ms is not None
        req = self._feed.request_for(inp.stamp_ms, pose, inp.twist)
        if req is not None:
            self.client.set_speed(req)


async def _record(
    client: SensorClient, seconds: float | None, odo: _OdometryLines | None, *,
    wait_s: float, frames: Callable[[], int], tick: Callable[[], None],
) -> bool:
    """Record until ``seconds`` (or Ctrl-C); False when no frame came within ``wait_s``.

    Without the bound, a wrong address or a closed port retried silently for ever.
    """
    loop = asyncio.get_running_loop()
    if odo is not None:
        odo.start(loop)
    task = asyncio.create_task(run_until(client, seconds))
    give_up_at = loop.time() + wait_s
    try:
        while not task.done():
            await asyncio.wait({task}, timeout=0.25)
            tick()
            if frames() == 0 and loop.time() > give_up_at and not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
                return False
        task.result()
        return True
    finally:
        if not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def _open_odometry(path: str | None) -> TextIO | None:
    if path is None:
        return None
    if path == "-":
        return sys.stdin
    try:
        return open(path, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--odometry {path}: {exc.strerror}") from None


def _check_durations(args: argparse.Namespace) -> None:
    if args.seconds is not None and args.seconds <= 0:
        raise InputError("--seconds must be positive")
    if args.wait <= 0:
        raise InputError("--wait must be positive")


def _no_frames(args: argparse.Namespace, host: str, port: int, last_error: str | None) -> RoomposeError:
    """Remove the frameless output and say why: an empty (or frameless) file would pass for a
    recording later, so nothing is left."""
    with contextlib.suppress(OSError):
        Path(args.output).unlink()
    reason = last_error or "no answer"
    waited = args.wait if args.seconds is None else min(args.wait, args.seconds)
    return RoomposeError(
        f"no frames received from {host}:{port} within {waited:g} s ({reason}); "
        f"{args.output} not written"
    )


def run(args: argparse.Namespace) -> int:
    host, port = parse_hostport(args.sensor)
    _check_durations(args)
    # A recording is raw data for later work: it keeps the remission channel the service skips.
    cfg = SensorConfig(
        host=host, port=port, dialect=args.dialect, use_device_pose=not args.no_device_pose,
        remission=True,
    )
    odo_stream = _open_odometry(args.odometry)
    with RecordingWriter(args.output) as writer:
        frames = 0
        speeds = 0

        def on_sent(data: bytes) -> None:
            nonlocal speeds
            writer.write(data)  # the odometry the device was given, framed as on the wire
            speeds += 1

        def on_telegram(tel: Telegram) -> None:
            # Count what the file holds: an answer arriving during the final standby request
            # is recorded too, though the client no longer hands it out as a frame.
            nonlocal frames
            writer.write_telegram(tel)
            if is_pose_answer_payload(tel.payload):
                frames += 1

        client = SensorClient(cfg, _ignore, on_telegram=on_telegram, on_sent=on_sent)
        odo = _OdometryLines(odo_stream, client) if odo_stream is not None else None
        progress = Progress()

        def tick() -> None:
            t = progress.elapsed()
            state = client.status().get("state", "?")
            progress.update(f"record: {frames} frames ({frames / t if t > 0 else 0:.1f}/s), "
                            f"{writer.bytes / 1e6:.1f} MB, {t:.0f} s, {state}")

        try:
            with contextlib.suppress(KeyboardInterrupt):
                asyncio.run(_record(client, args.seconds, odo, wait_s=args.wait,
                                    frames=lambda: frames, tick=tick))
        finally:
            progress.done()
            if odo_stream is not None and odo_stream is not sys.stdin:
                odo_stream.close()
        writer.flush()
        st = client.status()
    if frames == 0:
        raise _no_frames(args, host, port, st["last_error"])
    odo_note = ""
    if odo is not None:
        odo_note = f", {speeds} mNPOSSetSpeed sent of {odo.lines} odometry lines ({odo.bad} bad)"
    print(
        f"recorded {frames} frames, {writer.telegrams} telegrams, {writer.bytes} bytes "
        f"from {host}:{port} (CoLa {st['dialect'] or '?'}) to {args.output}{odo_note}",
        file=sys.stderr,
    )
    return 0
