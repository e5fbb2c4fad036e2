"""CARMEN logs: FLASER and ODOM parsing, the beam convention, plain and gzip, source sniffing,
map from the logged poses."""

from __future__ import annotations

import gzip
import json
import math
from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from roompose.cli import main
from roompose.core.geom import between, compose
from roompose.core.localizer import Localizer
from roompose.core.mapping import map_from_poses
from roompose.core.room import room_to_doc
from roompose.core.types import Pose2D
from roompose.errors import InputError, RecordingError
from roompose.runtime.carmen import (
    beam_geometry,
    iter_carmen,
    parse_flaser,
    parse_flaser_record,
    parse_odom,
    read_carmen,
    read_carmen_records,
    read_odometry,
    read_params,
    scans_with_odometry,
    stamps_increase,
)
from roompose.runtime.sources import open_scans, open_scans_with_poses


def _line(ranges: list[float], pose: tuple[float, float, float], ts: float,
          odom: tuple[float, float, float] | None = None) -> str:
    r = " ".join(f"{v:.2f}" for v in ranges)
    x, y, th = pose
    ox, oy, oth = odom or pose
    return f"FLASER {len(ranges)} {r} {x} {y} {th} {ox} {oy} {oth} {ts} host {ts}\n"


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
    errs, fitted, wrong = [], 0, 0
    for scan, pose in zip(scans[1::2], poses[1::2], strict=True):
        est = loc.update(scan)
        if est.pose is not None:
            err = math.hypot(est.pose.x - pose.x, est.pose.y - pose.y)
            errs.append(err)
            fitted += est.status == "tracking" and est.reason is None
            wrong += est.status == "tracking" and err > 0.3
    # Without a motion prior a frame is vouched for only when no other pose within reach fits
    # as well, and one found after a doubtful frame waits for the next to confirm it; on this
    # 40-scan map 18 of 40 are (measured), the rest coast or relocalize with a reason.
    assert fitted >= 16
    assert wrong == 0
    assert float(np.median(errs)) < 0.05


# ---------------------------------------------------------------------------- beam convention
@pytest.mark.parametrize("n, step_deg, last_deg", [
    (181, 1.0, 90.0),  # odd: -90..+90 inclusive, 180/(n-1)
    (361, 0.5, 90.0),
    (180, 1.0, 89.0),  # even: 180/n from -90, the last beam one step short of +90
    (360, 0.5, 89.5),
])
def test_beam_spacing_from_the_beam_count(n: int, step_deg: float, last_deg: float) -> None:
    g = beam_geometry(n)
    assert g.angle_start == pytest.approx(-math.pi / 2)
    assert math.degrees(g.angle_step) == pytest.approx(step_deg)
    assert math.degrees(g.angle_start + (n - 1) * g.angle_step) == pytest.approx(last_deg)
    assert g.inclusive == (n % 2 == 1) and "beam count" in g.source and not g.flipped


@pytest.mark.parametrize("params, n, step_deg, start_deg", [
    ({"laser_front_laser_resolution": "0.5", "laser_front_laser_fov": "3.14159"}, 361, 0.5, -90.0),
    ({"laser_front_laser_resolution": "0.5"}, 360, 0.5, -90.0),  # freiburg-101: 0.5° over 360
    ({"laser_frontlaser_resolution": "1"}, 180, 1.0, -90.0),  # fhw spells it without "_"
    ({"robot_front_laser_resolution": "0.5"}, 361, 0.5, -90.0),
    ({"laser_front_laser_resolution": "0.0087266"}, 361, 0.5, -90.0),  # radians
    ({"laser_front_laser_fov": "3.14159"}, 361, 0.5, -90.0),  # fov only: odd n inclusive
    ({"robot_front_laser_fov": "100"}, 401, 0.25, -50.0),  # degrees (> 2π)
    ({"laser_front_laser_fov": "1.745329"}, 400, 0.25, -50.0),  # 100° in radians, even n
    ({"laser_front_laser_resolution": "bogus"}, 181, 1.0, -90.0),  # unreadable: from n
])
def test_beam_spacing_from_the_log_parameters(
    params: dict[str, str], n: int, step_deg: float, start_deg: float
) -> None:
    g = beam_geometry(n, params)
    assert math.degrees(g.angle_step) == pytest.approx(step_deg, rel=1e-4)
    assert math.degrees(g.angle_start) == pytest.approx(start_deg, rel=1e-4)


def test_params_before_the_scans_decide_their_angles(tmp_path: Path) -> None:
    ranges = [1.0 + 0.01 * k for k in range(361)]
    log = tmp_path / "run.log"
    log.write_text(
        "PARAM laser_front_laser_resolution 1.0 nohost 0\n"  # says 1°: 361 beams over 360°
        "PARAM laser_front_laser_flipped 1 nohost 0\n"
        "PARAM robot_front_laser_resolution 0.5 nohost 0\n"  # a second spelling: first one wins
        + _line(ranges, (0.0, 0.0, 0.0), 1.0)
    )
    (scan, _), = read_carmen(log)
    assert math.degrees(scan.angle_step) == pytest.approx(1.0)
    # Flipped: logged clockwise, so the reader reverses the beams to keep angles counter-clockwise.
    assert scan.ranges[0] == pytest.approx(ranges[-1]) and scan.ranges[-1] == pytest.approx(ranges[0])
    assert read_params(log)["laser_front_laser_resolution"] == "1.0"


def _occupied_cells(path: Path, start: float, step: float) -> int:
    pts = []
    for rec in list(read_carmen_records(path))[0::2]:
        r = rec.scan.ranges
        a = start + step * np.arange(r.size)
        ok = np.isfinite(r)
        x, y = r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])
        c, s = math.cos(rec.pose.theta), math.sin(rec.pose.theta)
        pts.append(np.column_stack([c * x - s * y + rec.pose.x, s * x + c * y + rec.pose.y]))
    return len(np.unique(np.floor(np.vstack(pts) / 0.05).astype(np.int64), axis=0))


#: Per shared log: beams, how the reader decides, the sharper convention (docs/realdata.md).
SHARED_GEOMETRY = {
    "belgioioso": (361, "resolution parameter 0.5°", True),
    "csail": (361, "resolution parameter 0.5°", True),
    "edmonton": (180, "beam count 180: 180°/n", False),
    "fhw": (180, "resolution parameter 1°", False),
    "freiburg-101": (360, "resolution parameter 0.5°", False),
    "intel": (180, "beam count 180: 180°/n", False),
    "orebro": (181, "beam count 181: 180°/(n-1)", True),
    "seattle": (361, "beam count 361: 180°/(n-1)", True),
}


@pytest.mark.parametrize("name", sorted(SHARED_GEOMETRY))
def test_the_shared_logs_read_with_the_sharper_convention(shared_dir: Path, name: str) -> None:
    """The even scans drawn at their logged poses occupy fewer 5 cm cells with the reader's
    angles than with the other convention (full logs; the smallest margin measured is 1.9 %,
    edmonton 22 676 vs 23 118 cells)."""
    path = shared_dir / "data" / "carmen" / f"{name}-corrected.log.gz"
    n, source, inclusive = SHARED_GEOMETRY[name]
    rec = next(read_carmen_records(path))
    g = beam_geometry(n, read_params(path))
    assert rec.scan.n == n and g.source == source and g.inclusive == inclusive
    assert rec.scan.angle_step == pytest.approx(math.pi / (n - 1) if inclusive else math.pi / n)
    own = _occupied_cells(path, rec.scan.angle_start, rec.scan.angle_step)
    other = _occupied_cells(path, -math.pi / 2, math.pi / n if inclusive else math.pi / (n - 1))
    assert own < 0.985 * other, (own, other)


# ---------------------------------------------------------------------------- odometry
def test_odom_line_to_sample() -> None:
    od = parse_odom("ODOM 1.5 -2.25 7.0 0.3 -0.1 0 12.3456 host 12.35\n")
    assert od is not None and od.source == "ODOM"
    assert (od.x, od.y, od.stamp_ms, od.tv, od.rv) == (1.5, -2.25, 12346, 0.3, -0.1)
    assert od.theta == pytest.approx(7.0 - 2 * math.pi)  # wrapped
    assert parse_odom("FLASER 2 1 1 0 0 0 0 0 0 1 h 1") is None
    nan = parse_odom("ODOM nan 0 0 0 0 0 1.0 h 1.0")
    assert nan is not None and math.isnan(nan.x)  # passed on: the odometry buffer rejects it


@pytest.mark.parametrize("line", [
    "ODOM 1 2 3",  # too few fields
    "ODOM 1 2 3 0 0 0",  # no timestamp
    "ODOM 1 two 3 0 0 0 1.0 h 1.0",  # not a number
    "ODOM 1 2 3 0 0 x 1.0 h 1.0",  # accel not a number
])
def test_malformed_odom_lines(line: str) -> None:
    with pytest.raises(ValueError):
        parse_odom(line)


def test_malformed_lines_in_a_log_name_file_and_line(tmp_path: Path) -> None:
    good = _line([1.0] * 180, (0.0, 0.0, 0.0), 1.0)
    log = tmp_path / "bad.log"
    log.write_text("PARAM only_a_name\n" + good + "ODOM 1 2 3 0 0 0 1.5 h 1.5\nODOM 1 2\n" + good)
    with pytest.raises(RecordingError, match=r"bad\.log:4: bad ODOM line"):
        list(iter_carmen(log))
    with pytest.raises(RecordingError, match=r"bad\.log:4"):
        read_odometry(log)
    # Reading scans only never looks at the ODOM lines.
    assert len(list(read_carmen(log))) == 2
    log.write_text(good + "FLASER 180 1 2 x\n")
    with pytest.raises(RecordingError, match=r"bad\.log:2: bad FLASER line"):
        list(read_carmen(log))
    log.write_text(good.replace("1.00 ", "one ", 1))
    with pytest.raises(RecordingError, match=r":1: bad FLASER"):
        list(read_carmen(log))


def test_flaser_odom_fields_are_exposed(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    log.write_text(_line([2.0] * 180, (1.0, 2.0, 0.5), 3.0, odom=(10.0, 20.0, 7.0)))
    (rec,) = read_carmen_records(log)
    assert (rec.pose.x, rec.pose.y, rec.pose.theta) == (1.0, 2.0, 0.5)
    assert (rec.odom.x, rec.odom.y, rec.odom.stamp_ms, rec.odom.source) == (10.0, 20.0, 3000, "FLASER")
    assert rec.odom.theta == pytest.approx(7.0 - 2 * math.pi) and rec.lineno == 1


def test_scans_with_odometry_in_file_order(tmp_path: Path) -> None:
    scan = [2.0] * 180
    log = tmp_path / "raw.log"
    log.write_text(
        "ODOM 0 0 0 0 0 0 0.9 h 0.9\n"
        + _line(scan, (0, 0, 0), 1.0, odom=(5, 5, 0))
        + "ODOM 0.1 0 0 0.1 0 0 0.95 h 0.95\n"  # logged after the scan, older than it
        + "ODOM 0.2 0 0 0.1 0 0 1.05 h 1.05\n"  # the first one after its stamp: release
        + "ODOM 0.3 0 0 0.1 0 0 1.15 h 1.15\n"
        + _line(scan, (0, 0, 0), 2.0, odom=(6, 5, 0))
        + _line(scan, (0, 0, 0), 3.0, odom=(7, 5, 0))  # no ODOM after it: released at the end
        + "ODOM 0.4 0 0 0.1 0 0 2.5 h 2.5\n"
    )
    got = [(s.stamp_ms, [o.stamp_ms for o in od]) for s, od in scans_with_odometry(log)]
    assert got == [(1000, [900, 950, 1050]), (2000, [1150]), (3000, [2500])]
    assert [len(od) for _, od in scans_with_odometry(log, max_scans=2)] == [3, 1]
    # The FLASER odom fields instead, on request or when the log has no ODOM line.
    fl = [[(o.x, o.source) for o in od] for _, od in scans_with_odometry(log, "flaser")]
    assert fl == [[(5.0, "FLASER")], [(6.0, "FLASER")], [(7.0, "FLASER")]]
    plain = tmp_path / "plain.log"
    plain.write_text(_line(scan, (0, 0, 0), 1.0, odom=(5, 5, 0)) + _line(scan, (0, 0, 0), 2.0, odom=(6, 5, 0)))
    assert [od[0].x for _, od in scans_with_odometry(plain)] == [5.0, 6.0]
    assert [od for _, od in scans_with_odometry(log, "none")] == [[], [], []]
    with pytest.raises(ValueError):
        list(scans_with_odometry(log, "wheels"))
    assert [o.x for o in read_odometry(log)] == [0.0, 0.1, 0.2, 0.3, 0.4]


def test_stamps_increase() -> None:
    assert stamps_increase([1, 2, 5]) and stamps_increase([])
    assert not stamps_increase([0, 0]) and not stamps_increase([3, 2])


# ---------------------------------------------------------------------------- localize --odometry
def _raw_log_with_odom(src: Path, dst: Path, scans: int) -> tuple[list[Pose2D], int]:
    """The first FLASER lines of ``src`` with ODOM lines made from their logged poses, in an
    odometry frame of its own (turned 30°, shifted), five samples per scan interval; one of
    them NaN. Returns the logged poses and the number of finite ODOM samples written."""
    flaser = []
    with gzip.open(src, "rt") as f:
        for line in f:
            if line.startswith("FLASER"):
                flaser.append(line)
                if len(flaser) == scans:
                    break
    recs = [parse_flaser_record(ln) for ln in flaser]
    assert all(r is not None for r in recs)
    poses = [r.pose for r in recs if r is not None]
    stamps = [r.scan.stamp_ms / 1000.0 for r in recs if r is not None]
    off = np.array([3.0, -1.0, math.radians(30.0)])

    def odom_line(p: np.ndarray, t: float) -> str:
        q = compose(off, p)
        return f"ODOM {q[0]:.6f} {q[1]:.6f} {q[2]:.6f} 0.3 0 0 {t:.4f} host {t:.4f}\n"

    out = [odom_line(poses[0].as_array(), stamps[0] - 0.1), flaser[0]]
    finite = 1
    for k in range(1, len(flaser)):
        a, b = poses[k - 1].as_array(), poses[k].as_array()
        d = between(a, b)
        for j in range(1, 6):
            u = j / 5.0
            t = stamps[k - 1] + u * (stamps[k] - stamps[k - 1])
            out.append(odom_line(compose(a, u * d), t))
            finite += 1
            if k == 3 and j == 2:
                out.append(f"ODOM nan 0 0 0 0 0 {t + 0.01:.4f} host {t + 0.01:.4f}\n")
        out.append(flaser[k])
    with gzip.open(dst, "wt") as f:
        f.writelines(out)
    return poses, finite


def test_localize_feeds_the_logs_odometry(shared_dir: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    src = shared_dir / "data" / "carmen" / "fhw-corrected.log.gz"
    items = list(read_carmen(src, max_scans=40))
    room = map_from_poses([s for s, _ in items], [p for _, p in items], "fhw")
    (tmp_path / "fhw.json").write_text(json.dumps(room_to_doc(room)))
    log = tmp_path / "raw.log.gz"
    poses, finite = _raw_log_with_odom(src, log, 12)
    p0 = poses[0]
    base = ["localize", "--room", str(tmp_path / "fhw.json"), "--input", str(log),
            "--initial", f"{p0.x},{p0.y},{p0.theta}"]
    for mode in ("auto", "log", "none"):
        out = tmp_path / f"{mode}.jsonl"
        assert main([*base, "--output", str(out), "--odometry", mode]) == 0
        err = capsys.readouterr().err
        if mode == "none":
            assert err == ""
        else:
            # Every ODOM line went through the buffer: the finite ones taken, the NaN one
            # rejected and counted.
            assert f"odometry: {finite} samples taken, rejected: non-finite value 1" in err
        msgs = [json.loads(x) for x in out.read_text().splitlines()]
        assert len(msgs) == 12
        errs = [math.hypot(m["x"] - p.x, m["y"] - p.y) for m, p in zip(msgs, poses, strict=True)
                if m["x"] is not None]
        assert len(errs) >= 10 and float(np.median(errs)) < 0.05, (mode, errs)


def test_localize_odometry_log_needs_odometry(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path
    assert main(["sim", "--scene", "paper", "--trajectory", "static:1", "--frames-per-pose", "2",
                 "--seed", "1", "--output", str(d / "rec.cola"), "--room", str(d / "room.json")]) == 0
    capsys.readouterr()
    argv = ["localize", "--room", str(d / "room.json"), "--input", str(d / "rec.cola"),
            "--output", str(d / "out.jsonl")]
    assert main([*argv, "--odometry", "log"]) == 2
    assert "--odometry log" in capsys.readouterr().err
    assert main([*argv, "--odometry", "auto"]) == 0  # auto: none there, localized without
