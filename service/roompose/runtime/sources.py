"""Scan sources for offline commands: ``.cola`` recordings or CARMEN logs, picked by content."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from roompose.core.odometry import OdometrySample
from roompose.core.types import Pose2D, Scan
from roompose.errors import InputError
from roompose.runtime.carmen import is_carmen, read_carmen, scans_with_odometry


def _check(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(f"input {p} does not exist")
    if p.is_dir():
        raise InputError(f"input {p} is a directory")
    return p


def open_scans(path: str | os.PathLike[str]) -> Iterator[Scan]:
    """Every scan of a ``.cola`` recording or a CARMEN log (plain or .gz), in order."""
    p = _check(path)
    if is_carmen(p):
        return (scan for scan, _ in read_carmen(p))
    from roompose.runtime.recording import read_scans

    return read_scans(p)


def open_scans_with_poses(path: str | os.PathLike[str]) -> Iterator[tuple[Scan, Pose2D]]:
    """Scans with their logged poses; only CARMEN logs carry poses."""
    p = _check(path)
    if not is_carmen(p):
        raise InputError(f"{p.name} carries no logged poses (only CARMEN logs do)")
    return read_carmen(p)


ScansWithOdometry = Iterator[tuple[Scan, tuple[OdometrySample, ...]]]


def open_scans_with_odometry(path: str | os.PathLike[str]) -> tuple[ScansWithOdometry, bool]:
    """Scans with the odometry recorded beside them (feed each scan's samples to an
    ``OdometryBuffer`` before localizing it), and whether the input holds any odometry.

    ``.cola``: the ``mNPOSSetSpeed`` twists in the recording (``runtime.recording``). CARMEN
    logs: the ``ODOM`` lines when the log has any, else each FLASER line's odom fields
    (``runtime.carmen.scans_with_odometry``); every FLASER line has those, so a CARMEN log
    always holds odometry.
    """
    p = _check(path)
    if is_carmen(p):
        frames = (
            (scan, tuple(OdometrySample(o.stamp_ms, pose=o.pose()) for o in odo))
            for scan, odo in scans_with_odometry(p, "auto")
        )
        return frames, True
    from roompose.runtime.recording import read_odometry, read_scans_with_odometry

    return read_scans_with_odometry(p), bool(read_odometry(p))
