"""CARMEN laser logs (plain or .gz): ``FLASER`` lines → (Scan, logged Pose2D).

``FLASER n r_1 … r_n x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_ts``:
n beams over a 180° field starting at −90° from the robot's heading, one step = 180°/n
(checked on the shared logs: this convention gives the sharpest maps from the logged poses),
ranges in metres, readings ≥ 50 m mean no return. In the
SLAM-corrected logs ``x y theta`` hold the corrected pose. The scan's time per beam is unknown
in these logs, so ``time_increment`` is 0 (no de-skew).
"""

from __future__ import annotations

import gzip
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

import numpy as np

from roompose.core.types import Pose2D, Scan
from roompose.errors import RecordingError

#: Readings at or beyond this range are "no return" in CARMEN logs.
NO_RETURN_M = 50.0
FIELD_OF_VIEW = math.pi


def _open_text(path: str | os.PathLike[str]) -> TextIO:
    p = Path(path)
    with open(p, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(p, "rt", encoding="ascii", errors="replace")
    return open(p, encoding="ascii", errors="replace")


def parse_flaser(line: str) -> tuple[Scan, Pose2D] | None:
    """One FLASER line → (Scan, pose); None for any other line. Raises ValueError if malformed."""
    parts = line.split()
    if not parts or parts[0] != "FLASER":
        return None
    n = int(parts[1])
    if n < 2 or len(parts) < 2 + n + 3:
        raise ValueError(f"FLASER line with {len(parts)} fields for {n} beams")
    r = np.array(parts[2 : 2 + n], dtype=np.float64)
    x, y, th = (float(v) for v in parts[2 + n : 5 + n])
    ts = float(parts[8 + n]) if len(parts) > 8 + n else 0.0
    r[(r >= NO_RETURN_M) | (r <= 0.0)] = np.nan
    step = FIELD_OF_VIEW / n
    scan = Scan(
        ranges=r,
        angle_start=-0.5 * FIELD_OF_VIEW,
        angle_step=step,
        stamp_ms=round(ts * 1000.0),
        time_increment=0.0,
        range_min=0.05,
        range_max=NO_RETURN_M - 1e-6,
    )
    return scan, Pose2D(x, y, math.remainder(th, 2.0 * math.pi))


def read_carmen(path: str | os.PathLike[str]) -> Iterator[tuple[Scan, Pose2D]]:
    """Every FLASER scan with its logged pose, in file order."""
    count = 0
    with _open_text(path) as f:
        for lineno, line in enumerate(f, 1):
            if not line.startswith("FLASER"):
                continue
            try:
                item = parse_flaser(line)
            except (ValueError, IndexError) as exc:
                raise RecordingError(f"{Path(path).name}:{lineno}: bad FLASER line ({exc})") from None
            if item is not None:
                count += 1
                yield item
    if count == 0:
        raise RecordingError(f"{Path(path).name} holds no FLASER lines")


def is_carmen(path: str | os.PathLike[str]) -> bool:
    """True when the file looks like a CARMEN log (by name or by its first text lines)."""
    name = Path(path).name.lower()
    if name.endswith((".log", ".log.gz", ".clf", ".clf.gz")):
        return True
    try:
        with _open_text(path) as f:
            head = f.read(4096)
    except (OSError, EOFError, UnicodeError):
        return False
    return any(ln.startswith(("FLASER", "ODOM", "PARAM", "# message")) for ln in head.splitlines())
