"""``roompose record --sensor HOST:PORT --output REC.cola [--seconds N] [--dialect auto|A|B]``.

Runs the normal sensor session and writes every telegram the device sends, byte for byte,
to the output file. Without ``--seconds`` it records until interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys

from roompose.errors import InputError, RoomposeError
from roompose.nav350 import Telegram, is_pose_answer_payload
from roompose.runtime.recording import RecordingWriter
from roompose.runtime.sensor import ReceivedFrame, SensorClient, SensorConfig, run_until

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
    p.add_argument("--seconds", type=float, default=None, help="stop after N seconds")
    p.add_argument("--dialect", choices=["auto", "A", "B"], default="auto")
    p.add_argument(
        "--no-device-pose",
        action="store_true",
        help="landmark-detection mode 3 + mNLMDGetData instead of navigation mode 4",
    )


def _ignore(_: ReceivedFrame) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    host, port = parse_hostport(args.sensor)
    if args.seconds is not None and args.seconds <= 0:
        raise InputError("--seconds must be positive")
    cfg = SensorConfig(
        host=host, port=port, dialect=args.dialect, use_device_pose=not args.no_device_pose
    )
    with RecordingWriter(args.output) as writer:
        frames = 0

        def on_telegram(tel: Telegram) -> None:
            # Count what the file holds: an answer arriving during the final standby request
            # is recorded too, though the client no longer hands it out as a frame.
            nonlocal frames
            writer.write_telegram(tel)
            if is_pose_answer_payload(tel.payload):
                frames += 1

        client = SensorClient(cfg, _ignore, on_telegram=on_telegram)
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(run_until(client, args.seconds))
        writer.flush()
        st = client.status()
    print(
        f"recorded {frames} frames, {writer.telegrams} telegrams, {writer.bytes} bytes "
        f"from {host}:{port} (CoLa {st['dialect'] or '?'}) to {args.output}",
        file=sys.stderr,
    )
    if frames == 0:
        reason = st["last_error"] or "no answer"
        raise RoomposeError(f"no frames received from {host}:{port} ({reason})")
    return 0
