"""Survey input: the usable frames of a data set, their motion and the coverage so far."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from roompose.core import corners as corner_mod
from roompose.core.filters import RoomStats, filter_points
from roompose.core.geom import twist_between
from roompose.core.geometric import dominant_direction
from roompose.core.scanpoints import scan_to_points
from roompose.core.types import FloatArray, Scan

MIN_POINTS = 60
#: Returns meeting a wall at a grazing angle are biased by the beam footprint; the reference
#: room is aggregated without them.
MAX_INCIDENCE_COS = math.cos(math.radians(72.0))


@dataclass
class Frame:
    xy: FloatArray  # (n, 2) valid, filtered points (sensor frame)
    times: FloatArray  # (n,) seconds after stamp per point
    cmask: NDArray[np.bool_]  # (n,) points usable for corners
    stamp_ms: int
    circular: bool
    steep: NDArray[np.bool_]  # (n,) not grazing: the beam meets the surface at < 72° incidence


def steep(xy: FloatArray) -> NDArray[np.bool_]:
    """Per point of (n, 2): the beam is not grazing the local surface (tangent from ±2
    neighbours)."""
    b = corner_mod.boundary(xy)
    i = np.arange(len(xy))
    j = np.maximum(i - 2, b.seg_start)
    k = np.minimum(i + 2, b.seg_end)
    t = xy[k] - xy[j]
    tl = np.hypot(t[:, 0], t[:, 1])
    r = np.hypot(xy[:, 0], xy[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        # |sin(beam, tangent)| = |cos(incidence)|
        c = np.abs(xy[:, 0] * t[:, 1] - xy[:, 1] * t[:, 0]) / (r * tl)
    return np.asarray((tl > 0) & (c >= MAX_INCIDENCE_COS))


def frame_direction(xy: FloatArray) -> tuple[float, float]:
    """Dominant wall direction of one frame (mod π/2) from its local point directions."""
    b = corner_mod.boundary(xy)
    n = len(xy)
    i = np.arange(n)
    j = np.clip(i - 3, b.seg_start, None)
    k = np.clip(i + 3, None, b.seg_end)
    d = b.smooth[k] - b.smooth[j]
    length = np.hypot(d[:, 0], d[:, 1])
    ok = length > 0.02
    ang = np.arctan2(d[ok, 1], d[ok, 0])
    return dominant_direction(ang, np.ones(len(ang)))


def prepare(scans: Sequence[Scan]) -> tuple[list[Frame], list[int]]:
    """The usable frames (at least ``MIN_POINTS`` filtered returns) and their scan indices."""
    stats = RoomStats(max_range=math.inf)
    frames: list[Frame] = []
    used: list[int] = []
    for q, scan in enumerate(scans):
        try:
            sp = scan_to_points(scan)
        except Exception:
            continue
        circular = scan.n * abs(scan.angle_step) >= 2 * math.pi - 1.5 * abs(scan.angle_step)
        f = filter_points(sp, stats, circular=circular)
        if int(f.keep.sum()) < MIN_POINTS:
            continue
        xy = sp.xy[f.keep]
        frames.append(Frame(xy, sp.times[f.keep], f.corner_mask[f.keep],
                            int(scan.stamp_ms), circular, steep(xy)))
        used.append(q)
    return frames, used


def coverage(world: FloatArray) -> float:
    """Boundary seen so far (10 cm cells) of room-frame points (n, 2) relative to the
    perimeter of their bounding box."""
    if len(world) < 10:
        return 0.0
    if len(world) > 20_000:  # progress only: an even subsample is plenty
        world = world[np.linspace(0, len(world) - 1, 20_000).astype(np.int64)]
    lo, hi = world.min(axis=0), world.max(axis=0)
    per = 2.0 * float((hi - lo).sum())
    ij = np.floor((world - lo) / 0.1).astype(np.int64)
    cells = np.unique(ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1])
    return float(min(1.0, len(cells) * 0.1 / max(per, 1e-6)))


def velocities(frames: list[Frame], poses: FloatArray) -> FloatArray:
    """Body twist (n, 3) of every frame from its neighbours' poses (n, 3) (central
    differences)."""
    n = len(frames)
    tw = np.zeros((n, 3))
    if n < 2:
        return tw
    t = np.array([f.stamp_ms for f in frames], dtype=np.float64) / 1000.0
    for k in range(n):
        a, b = max(k - 1, 0), min(k + 1, n - 1)
        dt = t[b] - t[a]
        if 0 < dt <= 1.0:
            tw[k] = twist_between(poses[a], poses[b], dt)
    return tw
