"""Small, independent scan generator for the localizer tests.

An exact vectorised ray cast against a room's segments with Gaussian range noise, optional
motion during the scan (constant body twist) and optional round "people". It is deliberately
separate from ``roompose.sim`` so the localizer is not tested against the simulator it may be
tuned on.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from roompose.core.localizer import Localizer
from roompose.core.room import Room, parse_room
from roompose.core.scanpoints import scan_to_points
from roompose.core.types import FloatArray, Pose2D, Scan

BEAMS = 1440
PERIOD = 0.125
PERIOD_MS = round(PERIOD * 1000)  # one NAV-350 revolution at 8 Hz


def paper_hall(marker: bool = True) -> Room:
    """A 10.7 m x 8.9 m hall (the paper's), with a marker box on the bottom wall."""
    hx, hy = 5.35, 4.45
    if marker:
        outer = [[-hx, -hy], [-0.3, -hy], [-0.3, -hy + 0.25], [0.3, -hy + 0.25], [0.3, -hy],
                 [hx, -hy], [hx, hy], [-hx, hy]]
    else:
        outer = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]
    return parse_room({"format": "roompose.room/1", "name": "hall", "walls": [outer]})


def corridor() -> Room:
    """A long featureless corridor along x: 40 m x 2.4 m."""
    return parse_room({
        "format": "roompose.room/1", "name": "corridor",
        "walls": [[[-20, -1.2], [20, -1.2], [20, 1.2], [-20, 1.2]]],
    })


def lshape() -> Room:
    """An asymmetric L-shaped room with a pillar."""
    return parse_room({
        "format": "roompose.room/1", "name": "lroom",
        "walls": [
            [[0, 0], [12, 0], [12, 5], [6, 5], [6, 9], [0, 9]],
            [[2.0, 2.0], [2.6, 2.0], [2.6, 2.6], [2.0, 2.6]],
        ],
    })


def raycast(segments: FloatArray, origin: FloatArray, angles: FloatArray) -> FloatArray:
    """Range along each ray (n,) to the nearest segment; inf when nothing is hit.

    ``origin`` is one (2,) point or one origin per ray (n, 2).
    """
    o = np.broadcast_to(np.asarray(origin, dtype=np.float64), (angles.shape[0], 2))
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    x0, y0, x1, y1 = (segments[:, k][None, :] for k in range(4))
    ex, ey = x1 - x0, y1 - y0
    ox, oy = x0 - o[:, 0:1], y0 - o[:, 1:2]
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ox * ey - oy * ex) / den
        u = (ox * dy - oy * dx) / den
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf)
    out: FloatArray = t.min(axis=1)
    return out


def people_segments(centres: FloatArray, radius: float = 0.25, sides: int = 8) -> FloatArray:
    a = np.linspace(0, 2 * math.pi, sides + 1)
    parts = []
    for c in centres:
        px = c[0] + radius * np.cos(a)
        py = c[1] + radius * np.sin(a)
        parts.append(np.column_stack([px[:-1], py[:-1], px[1:], py[1:]]))
    return np.vstack(parts) if parts else np.zeros((0, 4))


def make_scan(
    room: Room,
    pose: FloatArray,
    rng: np.random.Generator,
    sigma: float = 0.012,
    twist: FloatArray | None = None,
    stamp_ms: int = 0,
    extra_segments: FloatArray | None = None,
    beams: int = BEAMS,
    fov: float = 2 * math.pi,
) -> Scan:
    """Scan from sensor ``pose`` at beam 0; with ``twist`` (vx, vy, w in the body frame) the
    sensor moves during the revolution."""
    seg = room.segments()
    if extra_segments is not None and len(extra_segments):
        seg = np.vstack([seg, extra_segments])
    step = fov / beams
    start = -math.pi if fov >= 2 * math.pi - 1e-9 else -fov / 2
    idx = np.arange(beams)
    dt = PERIOD / beams
    t = idx * dt
    if twist is None:
        px = np.full(beams, pose[0])
        py = np.full(beams, pose[1])
        th = np.full(beams, pose[2])
    else:
        vx, vy, w = twist
        th = pose[2] + w * t
        # Body-frame constant velocity: integrate exactly.
        if abs(w) > 1e-9:
            s0, c0 = math.sin(pose[2]), math.cos(pose[2])
            st, ct = np.sin(th), np.cos(th)
            ix = (vx * (st - s0) + vy * (ct - c0)) / w
            iy = (-vx * (ct - c0) + vy * (st - s0)) / w
        else:
            c0, s0 = math.cos(pose[2]), math.sin(pose[2])
            ix = (c0 * vx - s0 * vy) * t
            iy = (s0 * vx + c0 * vy) * t
        px, py = pose[0] + ix, pose[1] + iy
    angles = start + idx * step
    ranges = np.empty(beams)
    # Cast per beam origin in chunks (origins differ while moving).
    world = th + angles
    chunk = 180
    for k in range(0, beams, chunk):
        sl = slice(k, k + chunk)
        ranges[sl] = raycast(seg, np.column_stack([px[sl], py[sl]]), world[sl])
    ranges = ranges + rng.normal(0.0, sigma, beams)
    ranges[~np.isfinite(ranges)] = np.nan
    return Scan(ranges=ranges, angle_start=start, angle_step=step, stamp_ms=stamp_ms,
                time_increment=dt)


def inside_poses(
    room: Room, n: int, rng: np.random.Generator, clearance: float = 1.0
) -> FloatArray:
    seg = room.segments()
    outer = room.outer
    assert outer is not None
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    out: list[list[float]] = []
    while len(out) < n:
        p = rng.uniform(lo, hi)
        # Point-in-polygon by crossing count against the outer polygon.
        x, y = p
        xs, ys = outer[:, 0], outer[:, 1]
        xs2, ys2 = np.roll(xs, -1), np.roll(ys, -1)
        cross = ((ys > y) != (ys2 > y)) & (x < (xs2 - xs) * (y - ys) / (ys2 - ys + 1e-300) + xs)
        if not cross.sum() % 2:
            continue
        a, b = seg[:, 0:2], seg[:, 2:4]
        ab = b - a
        tt = np.clip(((p - a) * ab).sum(1) / (ab * ab).sum(1), 0, 1)
        d = np.hypot(*(a + tt[:, None] * ab - p).T).min()
        inside_obstacle = False
        for poly in room.polygons[1:]:
            xs, ys = poly[:, 0], poly[:, 1]
            xs2, ys2 = np.roll(xs, -1), np.roll(ys, -1)
            c2 = ((ys > y) != (ys2 > y)) & (x < (xs2 - xs) * (y - ys) / (ys2 - ys + 1e-300) + xs)
            inside_obstacle |= bool(c2.sum() % 2)
        if d >= clearance and not inside_obstacle:
            out.append([float(x), float(y), float(rng.uniform(-math.pi, math.pi))])
    return np.array(out)


#: The true sensor pose of :func:`hall_points`.
HALL_TRUTH = np.array([3.0, 2.0, 0.3])


def box_hall() -> Room:
    """A 10 m x 7 m hall with a 1 m x 0.5 m box on its floor: not symmetric."""
    return parse_room({"format": "roompose.room/1", "name": "hall",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]],
                                 [[6, 4], [7, 4], [7, 4.5], [6, 4.5]]]})


def hall_points(room: Room) -> FloatArray:
    """(n, 2) sensor-frame points of one scan of ``room`` from :data:`HALL_TRUTH` (5 mm noise)."""
    return scan_to_points(make_scan(room, HALL_TRUTH, np.random.default_rng(31), sigma=0.005)).xy


def blind(scan: Scan, keep: int = 10) -> Scan:
    """``scan`` with only its first ``keep`` returns left: too few to fit (someone standing at
    the sensor)."""
    ranges = np.full(scan.n, np.nan)
    ranges[:keep] = scan.ranges[:keep]
    return Scan(ranges, scan.angle_start, scan.angle_step, scan.stamp_ms, scan.time_increment)


def occluded(scan: Scan, share: float, range_m: float = 0.8) -> Scan:
    """``scan`` with its first ``share`` of the beams on an unmapped object ``range_m`` away (a
    pallet stack next to the sensor): those points lie on no wall of the room."""
    r = scan.ranges.copy()
    r[: int(share * scan.n)] = range_m
    return Scan(r, scan.angle_start, scan.angle_step, scan.stamp_ms, scan.time_increment)


def position_error_m(pose: Pose2D | None, truth: FloatArray | tuple[float, float]) -> float:
    """Distance (m) of a reported pose from the true position (x, y, ...); the pose must exist."""
    assert pose is not None
    return math.hypot(pose.x - float(truth[0]), pose.y - float(truth[1]))


def tracked_localizer(room: Room, frames: int, odom: Pose2D | None = None,
                      **options: Any) -> tuple[Localizer, np.random.Generator]:
    """A default localizer that found and tracked the sensor at ``HALL_TRUTH`` for ``frames``
    frames (stamps 0, 125, ... ms), each reported as it should be; and the generator of its
    scans' noise, for the frames that follow."""
    loc = Localizer(room, field_res=0.05, **options)
    rng = np.random.default_rng(1)
    for k in range(frames):
        est = loc.update(make_scan(room, HALL_TRUTH, rng, stamp_ms=PERIOD_MS * k), odom=odom)
        assert est.status == ("initializing" if k == 0 else "tracking"), (k, est.status, est.reason)
    return loc, rng
