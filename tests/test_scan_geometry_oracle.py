"""A scan's returns as points (``core.scanpoints``) and in the room frame for display
(``core.scanroom``), against per-beam closed forms: polar to Cartesian beam by beam, the pose
composition written out with cos/sin, and a sensor driving a circular arc at constant speed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core.scanpoints import scan_to_points, valid_mask
from roompose.core.scanroom import MAX_TWIST_DT_S, scan_in_room
from roompose.core.types import Scan


def _scan(ranges: list[float], **kw: float) -> Scan:
    return Scan(ranges=np.array(ranges, dtype=np.float64), angle_start=kw.pop("angle_start", -0.5),
                angle_step=kw.pop("angle_step", 0.25), stamp_ms=1000, **kw)  # type: ignore[arg-type]


def test_scan_to_points_beam_by_beam() -> None:
    """Valid beams are finite and within [range_min, range_max] (both limits included); each
    gives x = r cos a, y = r sin a at a = start + i·step, time i·time_increment and its beam
    index (int64). Guards the mask's limits and directions, the angle and time formulas, the
    float32 ranges widened to float64 and the index kept for every point."""
    ranges = [1.0, np.nan, 0.5, 0.49999, 8.0, 8.00001, np.inf, 0.0, 3.25, -1.0, 2.0]
    s = Scan(ranges=np.array(ranges, dtype=np.float32), angle_start=-0.5, angle_step=0.25,
             stamp_ms=0, time_increment=0.001, range_min=0.5, range_max=8.0)
    r32 = np.array(ranges, dtype=np.float32).astype(np.float64)
    want = [i for i, r in enumerate(r32) if math.isfinite(r) and 0.5 <= r <= 8.0]
    assert want == [0, 2, 4, 8, 10]
    assert valid_mask(s).tolist() == [i in want for i in range(len(ranges))]
    sp = scan_to_points(s)
    assert sp.index.tolist() == want and sp.index.dtype == np.int64
    assert sp.ranges.dtype == np.float64 and sp.xy.dtype == np.float64
    for k, i in enumerate(want):
        a = -0.5 + 0.25 * i
        assert sp.angles[k] == pytest.approx(a, abs=1e-15)
        assert sp.ranges[k] == r32[i]
        assert sp.xy[k].tolist() == pytest.approx([r32[i] * math.cos(a), r32[i] * math.sin(a)], abs=1e-12)
        assert sp.times[k] == pytest.approx(0.001 * i, abs=1e-15)
    assert sp.xy.shape == (5, 2)


def test_an_unbounded_range_limit_still_drops_infinite_returns() -> None:
    """With ``range_max`` infinite only the finiteness test drops inf (and NaN)."""
    s = Scan(ranges=np.array([1.0, np.inf, np.nan, 1e9]), angle_start=0.0, angle_step=0.1,
             stamp_ms=0, range_min=0.0, range_max=np.inf)
    assert valid_mask(s).tolist() == [True, False, False, True]


def _compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _inverse_mount(sensor: tuple[float, float, float], mount: tuple[float, float, float]) -> tuple[float, float, float]:
    """The vehicle pose whose sensor, mounted at ``mount``, sits at ``sensor``."""
    th = sensor[2] - mount[2]
    c, s = math.cos(th), math.sin(th)
    return (sensor[0] - (c * mount[0] - s * mount[1]), sensor[1] - (s * mount[0] + c * mount[1]), th)


def _arc(start: tuple[float, float, float], v: float, w: float, t: float) -> tuple[float, float, float]:
    """The sensor pose after t s of driving forward at v m/s while turning at w rad/s."""
    if w == 0.0:
        dx, dy = v * t, 0.0
    else:
        dx, dy = v / w * math.sin(w * t), v / w * (1.0 - math.cos(w * t))
    return _compose(start, (dx, dy, w * t))


RANGES = [2.0 + 0.01 * i for i in range(40)]
MOUNT = (0.3, -0.1, 0.2)


def _beam_points(scan: Scan, sensor_at: list[tuple[float, float, float]]) -> np.ndarray:
    out = []
    for i, r in enumerate(scan.ranges):
        a = scan.angle_start + scan.angle_step * i
        out.append(_compose(sensor_at[i], (r * math.cos(a), r * math.sin(a), 0.0))[:2])
    return np.array(out)


def test_scan_in_room_without_a_next_pose_maps_every_beam_from_the_start_pose() -> None:
    """No next pose (or one too far away in time, or not after the scan): every return is
    mapped with the sensor pose at the start, vehicle ∘ mount; the valid count and step 1."""
    scan = _scan(RANGES, time_increment=0.002)
    vehicle = (1.5, -2.0, 0.7)
    sensor = _compose(vehicle, MOUNT)
    want = _beam_points(scan, [sensor] * len(RANGES))
    nxt = np.array(_compose(vehicle, (0.4, 0.0, 0.3)))
    for kw in ({}, {"T_room_vehicle_next": nxt, "next_dt_s": 0.0},
               {"T_room_vehicle_next": nxt, "next_dt_s": -0.1},
               {"T_room_vehicle_next": nxt, "next_dt_s": math.nextafter(MAX_TWIST_DT_S, 1.0)},
               {"next_dt_s": 0.1}):
        pts, T_rs, n, step = scan_in_room(scan, np.array(vehicle), np.array(MOUNT), 1000, **kw)
        assert n == len(RANGES) and step == 1
        assert T_rs.tolist() == pytest.approx(list(sensor), abs=1e-12)
        np.testing.assert_allclose(pts, want, atol=1e-12)


@pytest.mark.parametrize(("v", "w", "dt"), [(1.0, 0.0, 0.1), (0.0, 1.2, 0.25), (1.5, -0.8, MAX_TWIST_DT_S)])
def test_scan_in_room_deskews_by_the_arc_to_the_next_pose(v: float, w: float, dt: float) -> None:
    """The sensor drives an arc (straight, turning on the spot, both; the last at exactly the
    time limit): with the next scan's vehicle pose ``dt`` later, each beam is mapped from the
    sensor's pose at its own time on that arc (closed form)."""
    ti = 0.004
    scan = _scan(RANGES, time_increment=ti)
    start_sensor = (1.5, -2.0, 0.7)
    end_sensor = _arc(start_sensor, v, w, dt)
    vehicle, vehicle_next = _inverse_mount(start_sensor, MOUNT), _inverse_mount(end_sensor, MOUNT)
    want = _beam_points(scan, [_arc(start_sensor, v, w, i * ti) for i in range(len(RANGES))])
    pts, T_rs, n, step = scan_in_room(scan, np.array(vehicle), np.array(MOUNT), 1000,
                                      T_room_vehicle_next=np.array(vehicle_next), next_dt_s=dt)
    assert (n, step) == (len(RANGES), 1)
    assert T_rs.tolist() == pytest.approx(list(start_sensor), abs=1e-12)
    np.testing.assert_allclose(pts, want, atol=1e-9)
    # The motion is large enough for the test to tell: the last beam moved by centimetres.
    static = _beam_points(scan, [start_sensor] * len(RANGES))
    assert np.hypot(*(static[-1] - want[-1])) > 0.05


@pytest.mark.parametrize(("max_points", "step"), [(40, 1), (39, 1), (20, 2), (19, 3), (13, 3), (12, 4), (1, 39), (0, 39), (-3, 39)])
def test_scan_in_room_decimates_evenly_to_at_most_max_points(max_points: int, step: int) -> None:
    """Step = ceil(valid / max(1, max_points)), at least 1 (39 valid returns: the table); the kept returns are every step-th
    valid one, each deskewed at its own beam's time (a turning sensor: the times must be
    decimated with the points); invalid beams do not count."""
    ranges = list(RANGES)
    ranges[5] = math.nan
    ti, dt, w = 0.004, 0.2, 1.0
    scan = _scan(ranges, time_increment=ti)
    start_sensor = (0.0, 0.0, 0.0)
    vehicle = _inverse_mount(start_sensor, MOUNT)
    vehicle_next = _inverse_mount(_arc(start_sensor, 0.5, w, dt), MOUNT)
    valid = [i for i, r in enumerate(ranges) if math.isfinite(r)]
    assert len(valid) == 39
    pts, _, n, got_step = scan_in_room(scan, np.array(vehicle), np.array(MOUNT), max_points,
                                       T_room_vehicle_next=np.array(vehicle_next), next_dt_s=dt)
    assert got_step == step and n == 39
    kept = valid[::step]
    full = _beam_points(scan, [_arc(start_sensor, 0.5, w, i * ti) for i in range(len(ranges))])
    np.testing.assert_allclose(pts, full[kept], atol=1e-9)
    assert len(pts) <= max(1, max_points)


def test_scan_in_room_of_a_scan_without_returns() -> None:
    """No valid return: no points, count 0, step 1 (and no failure in the deskew)."""
    scan = _scan([math.nan, 0.0, math.inf])
    pts, T_rs, n, step = scan_in_room(scan, np.zeros(3), np.array(MOUNT), 10,
                                      T_room_vehicle_next=np.array([0.1, 0.0, 0.1]), next_dt_s=0.1)
    assert pts.shape == (0, 2) and (n, step) == (0, 1)
    assert T_rs.tolist() == pytest.approx(list(MOUNT), abs=1e-15)
