"""Phase 2, step 1: filter the raw radial data with statistics of the survey / reference room.

Before a pose is known, a return can be judged only by what the room allows:

- ``range``: longer than any in-room distance (through an open door, a window) or shorter than
  the device's minimum;
- ``speckle``: isolated single returns, far from both beam neighbours (dust, mixed pixels);
- ``foreground``: short blobs standing clearly in front of the boundary on both sides — people,
  legs, posts, a pallet in the aisle. They are kept for the alignment (whose error is truncated,
  and a post may be part of the reference room) but withheld from the corner detector, whose
  curvature peaks they would otherwise pollute.

After a pose is known, :func:`room_consistent` keeps the points that lie on the reference room
within the room's own spread (the survey's sigma) — the "not part of the room" test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from roompose.core.room import Room
from roompose.core.scanpoints import ScanPoints
from roompose.core.types import FloatArray

BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class RoomStats:
    """What the reference room says about plausible returns."""

    max_range: float  # longest in-room distance (+ margin)
    min_range: float = 0.0
    sigma: float = 0.012  # typical boundary spread (median survey sigma, or the sensor's)
    blob_size: float = 0.6  # foreground blobs at most this long are withheld from corners
    jump_abs: float = 0.15
    jump_rel: float = 0.06


def room_stats(room: Room, sensor_sigma: float = 0.012) -> RoomStats:
    """Statistics of a room: its diagonal bounds the ranges; survey sigmas give the spread."""
    xmin, ymin, xmax, ymax = room.bounds()
    diag = math.hypot(xmax - xmin, ymax - ymin)
    sigma = sensor_sigma
    if room.points is not None and len(room.points):
        s = room.points[:, 2]
        s = s[s > 0]
        if len(s):
            sigma = float(max(np.median(s), 0.003))
    return RoomStats(max_range=diag + 0.5, sigma=sigma)


@dataclass(frozen=True)
class FilterResult:
    """Masks over the input points (True = keep) and how many each test removed."""

    keep: BoolArray  # passes range and speckle tests: used for alignment
    foreground: BoolArray  # short blobs in front of the boundary: withheld from corners
    removed: dict[str, int] = field(default_factory=dict)

    @property
    def corner_mask(self) -> BoolArray:
        return self.keep & ~self.foreground


def filter_points(sp: ScanPoints, stats: RoomStats, *, circular: bool = False) -> FilterResult:
    """Vectorised pre-pose filter of one scan's valid points (beam order)."""
    r = sp.ranges
    n = len(r)
    if n == 0:
        e = np.zeros(0, dtype=bool)
        return FilterResult(e, e, {"range": 0, "speckle": 0, "foreground": 0})
    in_range = (r <= stats.max_range) & (r >= stats.min_range)
    xy = sp.xy
    if circular:
        prv, nxt = np.roll(xy, 1, axis=0), np.roll(xy, -1, axis=0)
    else:
        prv = np.vstack([xy[:1] + 1e6, xy[:-1]])
        nxt = np.vstack([xy[1:], xy[-1:] + 1e6])
    thr = np.maximum(stats.jump_abs, stats.jump_rel * r)
    dp = np.hypot(*(xy - prv).T)
    dn = np.hypot(*(xy - nxt).T)
    speckle = (dp > thr) & (dn > thr)
    keep = in_range & ~speckle

    # Segments of the kept points, split at range jumps.
    fg = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(keep)
    if len(idx) >= 3:
        p = xy[idx]
        rr = r[idx]
        step = np.hypot(*np.diff(p, axis=0).T)
        brk = step > np.maximum(stats.jump_abs, stats.jump_rel * np.minimum(rr[:-1], rr[1:]))
        seg = np.concatenate([[0], np.cumsum(brk)])
        starts = np.flatnonzero(np.concatenate([[True], brk]))
        ends = np.flatnonzero(np.concatenate([brk, [True]]))
        nseg = len(starts)
        chord = np.hypot(*(p[ends] - p[starts]).T)
        # Range just outside each end of a segment (the neighbouring segment's end points).
        if circular and nseg > 1:
            before = rr[np.roll(ends, 1)]
            after = rr[np.roll(starts, -1)]
        else:
            before = np.concatenate([[np.inf], rr[ends[:-1]]]) if nseg > 1 else np.array([np.inf])
            after = np.concatenate([rr[starts[1:]], [np.inf]]) if nseg > 1 else np.array([np.inf])
        margin = np.maximum(stats.jump_abs, stats.jump_rel * rr[starts])
        blob = (chord <= stats.blob_size) & (before > rr[starts] + margin) & (after > rr[ends] + margin)
        if nseg > 1:
            fg[idx] = blob[seg]
    removed = {
        "range": int((~in_range).sum()),
        "speckle": int((in_range & speckle).sum()),
        "foreground": int((fg & keep).sum()),
    }
    return FilterResult(keep, fg & keep, removed)


def room_consistent(residuals: FloatArray, stats: RoomStats, k: float = 4.0, floor: float = 0.03) -> BoolArray:
    """Post-pose: points within ``max(k·sigma, floor)`` of the reference room are part of it."""
    return np.asarray(residuals <= max(k * stats.sigma, floor))
