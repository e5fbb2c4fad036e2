"""Phase 4: the standard orientation.

Room centre at the origin, walls axis-aligned, the marker wall at the bottom. The marker is
found as returns beyond an outer wall line (a recess) or, failing that, a box inside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roompose.core.align import paper as align
from roompose.core.geom import compose, rotate_points, transform_points
from roompose.core.geometric import dominant_direction
from roompose.core.types import FloatArray

#: The rotation that brings the marker's wall to the bottom.
_TURN_TO_BOTTOM = {"bottom": 0.0, "right": -math.pi / 2, "top": math.pi, "left": math.pi / 2}


@dataclass(frozen=True)
class Standard:
    transform: FloatArray  # (3,) SE(2) applied to everything: standard = T ⊕ survey frame
    marker: tuple[float, float] | None  # in the standard frame


@dataclass(frozen=True)
class _Walls:
    """Outer wall positions in the snapped (axis-aligned) survey frame."""

    x0: float
    x1: float
    y0: float
    y1: float

    @property
    def centre(self) -> FloatArray:
        return np.array([0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1)])


def extremes(vals: FloatArray, res: float = 0.02, share: float = 0.1) -> tuple[float, float] | None:
    """Outermost wall positions along one axis: the extreme histogram bins holding at least
    ``share`` of the strongest bin (a recess floor or a post does not count as a wall; an
    outer wall seen only from afar still does)."""
    if len(vals) < 10:
        return None
    lo = float(vals.min())
    bins = np.floor((vals - lo) / res).astype(np.int64)
    cnt = np.bincount(bins)
    strong = np.flatnonzero(cnt >= share * cnt.max())
    a, b = lo + (strong[0] + 0.5) * res, lo + (strong[-1] + 0.5) * res
    # Refine each on its own points.
    ma = vals[np.abs(vals - a) < 0.03]
    mb = vals[np.abs(vals - b) < 0.03]
    return float(np.median(ma)), float(np.median(mb))


def longest_run(v: FloatArray, gap: float = 0.06) -> tuple[float, float] | None:
    """Longest stretch of sorted values without a gap larger than ``gap`` (m)."""
    if len(v) < 4:
        return None
    v = np.sort(v)
    cut = np.flatnonzero(np.diff(v) > gap)
    starts = np.concatenate([[0], cut + 1])
    ends = np.concatenate([cut, [len(v) - 1]])
    k = int(np.argmax(v[ends] - v[starts]))
    if ends[k] - starts[k] < 3:
        return None
    return float(v[starts[k]]), float(v[ends[k]])


def _find_marker(xy: FloatArray, walls: _Walls) -> tuple[str, float, float] | None:
    """The marker's wall side, its position along the wall and the wall coordinate.

    The marker is a structure on one outer wall: a recess (returns 3–60 cm *beyond* the wall
    line — nothing else puts returns there) or a box (returns 3–60 cm inside it, away from
    the corners). Runs of such returns along the wall of 0.15–1.5 m qualify; reflector posts
    are too small, a recess wins over a box.
    """
    x0, x1, y0, y1 = walls.x0, walls.x1, walls.y0, walls.y1
    best: tuple[float, str, float, float] | None = None  # (score, side, along, wall coordinate)
    for side, along_axis, wall_c, outward, lo_a, hi_a in (
        ("bottom", 0, y0, -1.0, x0, x1), ("top", 0, y1, 1.0, x0, x1),
        ("left", 1, x0, -1.0, y0, y1), ("right", 1, x1, 1.0, y0, y1),
    ):
        perp = (xy[:, 1 - along_axis] - wall_c) * outward  # > 0 beyond the wall
        along = xy[:, along_axis]
        for sel, bonus in (
            ((perp > 0.03) & (perp < 0.6) & (along > lo_a + 0.05) & (along < hi_a - 0.05), 2.0),  # recess
            ((perp < -0.03) & (perp > -0.6) & (along > lo_a + 0.65) & (along < hi_a - 0.65), 1.0),  # box
        ):
            run = longest_run(along[sel])
            if run is None:
                continue
            length = run[1] - run[0]
            if 0.15 <= length <= 1.5:
                score = bonus * length
                if best is None or score > best[0]:
                    best = (score, side, 0.5 * (run[0] + run[1]), wall_c)
    return None if best is None else best[1:]


def standard_frame(points: FloatArray) -> Standard:
    """Room centre to the origin, walls exactly axis-aligned (the first frame only made them
    roughly so), the marker wall at the bottom; ``points`` (m, ≥2) in the survey frame."""
    f = align.build_field(points[:, :2], res=0.03, margin=0.5)
    ang = np.arctan2(f.normals[:, 1], f.normals[:, 0])
    tilt, _ = dominant_direction(ang)
    snap = np.array([0.0, 0.0, -tilt])
    xy = transform_points(snap, points[:, :2])
    nrm = rotate_points(-tilt, f.normals)
    vert = np.abs(nrm[:, 0]) > 0.9  # normal along x: a wall running along y
    horiz = np.abs(nrm[:, 1]) > 0.9
    ex = extremes(xy[vert, 0])
    ey = extremes(xy[horiz, 1])
    if ex is None or ey is None:
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        c = 0.5 * (lo + hi)
        return Standard(compose(np.array([-c[0], -c[1], 0.0]), snap), None)
    walls = _Walls(ex[0], ex[1], ey[0], ey[1])
    c = walls.centre
    found = _find_marker(xy, walls)
    if found is None:
        # No marker: the walls cannot be told apart, so by convention the longer extent runs
        # along x (the paper's hall is wider than deep).
        th0 = math.pi / 2 if (walls.y1 - walls.y0) > (walls.x1 - walls.x0) else 0.0
        t0 = -rotate_points(th0, c[None, :])[0]
        return Standard(compose(np.array([t0[0], t0[1], th0]), snap), None)
    side, mid, wall_c = found
    th = _TURN_TO_BOTTOM[side]
    mx, my = (mid, wall_c) if side in ("bottom", "top") else (wall_c, mid)
    t = -rotate_points(th, c[None, :])[0]
    turn = np.array([t[0], t[1], th])
    mk = transform_points(turn, np.array([[mx, my]]))[0]
    return Standard(compose(turn, snap), (float(mk[0]), float(mk[1])))
