"""``roompose survey``: build a reference room from an exploratory recording (the paper's phase 1).

    roompose survey --input REC.cola --output ROOM.json [--name NAME]
    roompose survey --input LOG.log.gz --output ROOM.json --use-logged-poses

The room comes out in the standard orientation (room centre at the origin, walls axis-aligned,
the marker wall at the bottom) with the aggregated ``points``, corner and marker landmarks and
the trained corner classifier. ``--use-logged-poses`` trusts the poses a CARMEN log carries
instead of aligning the frames. Exit code 2 with a one-line reason for unusable input.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from roompose.errors import InputError, SurveyError

if TYPE_CHECKING:
    from roompose.core.room import Room
    from roompose.core.survey import SurveyProgress
    from roompose.core.types import Pose2D, Scan

HELP = "build a reference room from an exploratory recording"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--input", required=True, metavar="REC",
                        help="exploratory recording (.cola) or CARMEN log (.log[.gz])")
    parser.add_argument("--output", required=True, metavar="ROOM.json",
                        help="where to write the room document (roompose.room/1)")
    parser.add_argument("--name", default=None, help="room name (default: the output file's stem)")
    parser.add_argument("--use-logged-poses", action="store_true",
                        help="use the poses logged with the scans (CARMEN) instead of aligning")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    from roompose.core.room import room_to_doc
    from roompose.core.survey import build_reference_room
    from roompose.runtime.sources import open_scans, open_scans_with_poses

    out = Path(args.output)
    if out.is_dir():
        raise InputError(f"output {out} is a directory")
    name = args.name or out.stem or "room"
    t0 = time.monotonic()
    if args.use_logged_poses:
        pairs = list(open_scans_with_poses(args.input))
        scans = [s for s, _ in pairs]
        poses = [p for _, p in pairs]
    else:
        scans = list(open_scans(args.input))
        poses = None
    if not scans:
        raise InputError(f"{args.input}: no frames in the input")

    last = [-1.0]

    def progress(p: SurveyProgress) -> None:
        if args.quiet:
            return
        now = time.monotonic()
        if p.stage != "done" and now - last[0] < 0.5:
            return
        last[0] = now
        print(f"survey: {p.stage:<11} {p.frames_aligned}/{p.frames_total} frames, "
              f"coverage {p.coverage:.0%}", file=sys.stderr)

    try:
        if poses is not None:
            room = _room_from_logged(scans, poses, name)
        else:
            room = build_reference_room(scans, name, progress=progress)
    except SurveyError as exc:
        # Unusable input is the user's input: exit code 2 with the reason.
        raise InputError(str(exc)) from None
    doc = room_to_doc(room)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, separators=(",", ":")) + "\n", encoding="utf-8")
    if not args.quiet:
        n = len(doc.get("points", []))
        print(f"survey: wrote {out} ({n} points, {len(doc['landmarks'])} landmarks, "
              f"{len(scans)} frames, {time.monotonic() - t0:.1f} s)", file=sys.stderr)
    return 0


def _room_from_logged(scans: list[Scan], poses: list[Pose2D], name: str) -> Room:
    """Logged poses (CARMEN logs are not rooms with a marker): every return drawn at its
    scan's logged pose (``core.mapping.map_from_poses``)."""
    from roompose.core.mapping import map_from_poses

    room = map_from_poses(scans, poses, name)
    if room.points is None or len(room.points) == 0:
        raise SurveyError("no usable frames: the logged scans give no reference points")
    return room
