"""CARMEN logs: FLASER parsing, plain and gzip, source sniffing, map from the logged poses."""

from __future__ import annotations

import gzip
import math
from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from roompose.core.localizer import Localizer
from roompose.core.mapping import map_from_poses
from roompose.errors import InputError, RecordingError
from roompose.runtime.carmen import parse_flaser, read_carmen
from roompose.runtime.sources import open_scans, open_scans_with_poses


def _line(ranges: list[float], pose: tuple[float, float, float], ts: float) -> str:
    r = " ".join(f"{v:.2f}" for v in ranges)
    x, y, th = pose
    return f"FLASER {len(ranges)} {r} {x} {y} {th} {x} {y} {th} {ts} host {ts}\n"


def test_flaser_line_to_scan_and_pose() -> None:
    ranges = [1.0, 2.0, 51.16, 3.0]
    scan, pose = parse_flaser(_line(ranges, (1.5, -2.0, 0.25), 12.345))  # type: ignore[misc]
    assert scan.n == 4
    assert math.isnan(scan.ranges[2])  # >= 50 m is no return
    np.testing.assert_allclose(scan.ranges[[0, 1, 3]], [1.0, 2.0, 3.0])
    assert scan.angle_start == pytest.approx(-math.pi / 2)
    assert scan.angle_step == pytest.approx(math.pi / 4)
    assert scan.stamp_ms == 12345 and scan.time_increment == 0.0
    assert (pose.x, pose.y, pose.theta) == (1.5, -2.0, 0.25)
    assert parse_flaser("ODOM 1 2 3 0 0 0 1.0 host 1.0") is None


def test_plain_and_gzip_logs_read_alike(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    text = "# message formats defined: FLASER\nODOM 0 0 0 0 0 0 0.5 h 0.5\n"
    for k in range(5):
        text += _line(list(rng.uniform(0.5, 9.0, 180)), (0.1 * k, 0.0, 0.01 * k), 1.0 + 0.1 * k)
    plain = tmp_path / "run.txt"
    plain.write_text(text)
    gz = tmp_path / "run.log.gz"
    with gzip.open(gz, "wt") as f:
        f.write(text)
    a = list(read_carmen(plain))
    b = list(read_carmen(gz))
    assert len(a) == len(b) == 5
    for (sa, pa), (sb, pb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.ranges, sb.ranges)
        assert pa == pb
    # The source picks CARMEN by content even without a .log name.
    assert [s.stamp_ms for s in open_scans(plain)] == [1000, 1100, 1200, 1300, 1400]
    assert len(list(open_scans_with_poses(gz))) == 5


def test_bad_logs_are_input_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty.log"
    empty.write_text("ODOM 0 0 0 0 0 0 0.5 h 0.5\n")
    with pytest.raises(RecordingError):
        list(read_carmen(empty))
    broken = tmp_path / "broken.log"
    broken.write_text("FLASER 180 1.0 2.0\n")
    with pytest.raises(RecordingError):
        list(read_carmen(broken))
    with pytest.raises(InputError):
        open_scans(tmp_path / "missing.log")


def test_intel_log_maps_and_localizes_at_the_logged_poses(shared_dir: Path) -> None:
    items = list(islice(read_carmen(shared_dir / "data" / "carmen" / "intel-corrected.log.gz"), 80))
    assert len(items) == 80 and all(s.n == 180 for s, _ in items)
    scans = [s for s, _ in items]
    poses = [p for _, p in items]
    room = map_from_poses(scans[0::2], poses[0::2], "intel")
    assert room.points is not None and len(room.points) > 1000
    loc = Localizer(room)
    first = poses[1]
    loc.set_initial_pose(first.x, first.y, first.theta, 0.05, 0.02)
    # The logged scans are 3-9 s and up to 2 m / 60° apart: every frame is a local search.
    errs, fitted = [], 0
    for scan, pose in zip(scans[1::2], poses[1::2], strict=True):
        est = loc.update(scan)
        if est.pose is not None:
            errs.append(math.hypot(est.pose.x - pose.x, est.pose.y - pose.y))
            fitted += est.status == "tracking" and est.reason is None
    assert fitted >= 30
    assert float(np.median(errs)) < 0.05
