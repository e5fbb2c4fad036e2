"""``roompose localize``: localize every frame of a recording (or CARMEN log) against a room.

Prints one pose message (design.md) per frame, in order, to stdout or ``--output``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TextIO

from roompose.commands.progress import Progress
from roompose.core.methods import METHODS, make_localizer
from roompose.core.room import Room, parse_room
from roompose.errors import InputError
from roompose.poses import pose_message

HELP = "localize every frame of a recording against a room"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--room", required=True,
                        help="room document (roompose.room/1 JSON, or a downloaded GET /rooms/{id} answer)")
    parser.add_argument("--input", required=True, help="recording (.cola) or CARMEN log (.log[.gz])")
    parser.add_argument("--output", help="write pose messages (JSON lines) here instead of stdout")
    parser.add_argument("--method", default="default", choices=METHODS, help="localizer (default: default)")
    parser.add_argument("--initial", help="initial pose x,y,theta (m, m, rad); otherwise found globally")
    parser.add_argument("--sensor", default="offline", help="sensor name in the messages")
    parser.add_argument(
        "--odometry", default="auto", choices=("auto", "log", "none"),
        help="odometry recorded in the input: auto = use it when there is any (default), "
        "log = require it, none = ignore it (CARMEN: the ODOM lines, else the FLASER odom fields)",
    )


def load_room(path: str | Path) -> Room:
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"room file {p} does not exist") from None
    except (OSError, UnicodeError, json.JSONDecodeError) as exc:
        raise InputError(f"room file {p} is not readable JSON ({exc})") from None
    from roompose.commands.sim import room_document

    return parse_room(room_document(doc))


def parse_initial(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise InputError(f"--initial must be x,y,theta (three numbers), got {text!r}")
    return vals[0], vals[1], vals[2]


def _progress_line(n: int, elapsed: float, counts: dict[str, int]) -> str:
    rate = n / elapsed if elapsed > 0 else 0.0
    by_status = " · ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
    return f"localize: {n} frames ({rate:.0f}/s) {by_status}"


def run(args: argparse.Namespace) -> int:
    from roompose.core.odometry import OdometryBuffer
    from roompose.runtime.sources import open_scans_with_odometry

    room = load_room(args.room)
    initial = parse_initial(args.initial) if args.initial else None
    pairs, has_odometry = open_scans_with_odometry(args.input)
    mode = getattr(args, "odometry", "auto")
    if mode == "log" and not has_odometry:
        raise InputError(f"--odometry log: {args.input} holds no odometry")
    buffer = OdometryBuffer() if mode != "none" and has_odometry else None
    loc = make_localizer(room, args.method)
    if initial is not None:
        loc.set_initial_pose(*initial, sigma_xy=0.1, sigma_theta=0.05)
    out: TextIO = open(args.output, "w", encoding="utf-8") if args.output else sys.stdout  # noqa: SIM115
    progress = Progress()
    counts: dict[str, int] = {}
    try:
        n = 0
        for seq, (scan, samples) in enumerate(pairs):
            odom = None
            if buffer is not None:
                for sample in samples:
                    buffer.add(sample)  # rejections are the buffer's to count
                odom = buffer.pose_at(scan.stamp_ms)
            t0 = time.perf_counter()
            est = loc.update(scan) if odom is None else loc.update(scan, odom=odom)
            latency = 1000.0 * (time.perf_counter() - t0)
            msg = pose_message(
                est, sensor=args.sensor, seq=seq, stamp=scan.stamp_ms / 1000.0,
                room_id=room.name, latency_ms=latency, device=scan.device_pose,
            )
            out.write(json.dumps(msg.to_json(), separators=(",", ":")) + "\n")
            n += 1
            counts[est.status] = counts.get(est.status, 0) + 1
            progress.update(_progress_line(n, progress.elapsed(), counts))
        progress.update(_progress_line(n, progress.elapsed(), counts), force=True)
        progress.done()
        if n == 0:
            raise InputError(f"{args.input} holds no frames")
        if buffer is not None and buffer.rejected:
            print(f"roompose localize: odometry: {buffer.accepted} samples taken, rejected: "
                  + ", ".join(f"{k} {v}" for k, v in sorted(buffer.rejected.items())), file=sys.stderr)
    finally:
        if out is not sys.stdout:
            out.close()
        else:
            out.flush()
    return 0
