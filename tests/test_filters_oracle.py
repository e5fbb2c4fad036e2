"""The pre-pose filter (``core.filters``) against a beam-by-beam reference written from its
docstrings, on dyadic data where every threshold comparison can land exactly on its value."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from roompose.core.filters import (
    FilterResult,
    RoomStats,
    filter_points,
    room_consistent,
    room_stats,
)
from roompose.core.room import parse_room
from roompose.core.scanpoints import ScanPoints

#: Dyadic thresholds: distances on a 1/8 m grid and ranges in 1/8 m compare exactly with them.
STATS = RoomStats(max_range=8.0, min_range=0.5, sigma=0.0078125, blob_size=0.5,
                  jump_abs=0.25, jump_rel=0.0625)


def _reference(xy: np.ndarray, r: np.ndarray, st: RoomStats, circular: bool) -> tuple[list[bool], list[bool], dict[str, int]]:
    """Plain loops: range test, speckle (far from both beam neighbours), then the kept points
    cut into segments at jumps, and a segment short enough with both outer neighbours further
    away by the margin is foreground (only when there is more than one segment)."""
    n = len(r)

    def dist(i: int, j: int) -> float:
        return math.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1])

    in_range = [st.min_range <= r[i] <= st.max_range for i in range(n)]
    speckle = []
    for i in range(n):
        thr = max(st.jump_abs, st.jump_rel * r[i])
        if circular:
            dp, dn = dist(i, (i - 1) % n), dist(i, (i + 1) % n)
        else:
            dp = dist(i, i - 1) if i > 0 else math.inf
            dn = dist(i, i + 1) if i < n - 1 else math.inf
        speckle.append(dp > thr and dn > thr)
    keep = [in_range[i] and not speckle[i] for i in range(n)]
    fg = [False] * n
    kept = [i for i in range(n) if keep[i]]
    if len(kept) >= 3:
        segs: list[list[int]] = [[kept[0]]]
        for a, b in itertools.pairwise(kept):
            if dist(a, b) > max(st.jump_abs, st.jump_rel * min(r[a], r[b])):
                segs.append([b])
            else:
                segs[-1].append(b)
        m = len(segs)
        if m > 1:
            for s, seg in enumerate(segs):
                first, last = seg[0], seg[-1]
                if circular:
                    before, after = r[segs[s - 1][-1]], r[segs[(s + 1) % m][0]]
                else:
                    before = r[segs[s - 1][-1]] if s > 0 else math.inf
                    after = r[segs[s + 1][0]] if s < m - 1 else math.inf
                margin = max(st.jump_abs, st.jump_rel * r[first])
                blob = (dist(first, last) <= st.blob_size and before > r[first] + margin
                        and after > r[last] + margin)
                for i in seg:
                    fg[i] = blob
    fgk = [fg[i] and keep[i] for i in range(n)]
    removed = {"range": sum(not x for x in in_range),
               "speckle": sum(in_range[i] and speckle[i] for i in range(n)),
               "foreground": sum(fgk)}
    return keep, fgk, removed


def _dyadic_scan(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Points on a 1/8 m grid walked in axis steps of 0 to 1 m (so neighbour distances hit
    0.25 and 0.5 exactly), ranges in 1/8 m between 0.375 and 8.125 (some out of range)."""
    steps = rng.choice([0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 1.0], size=n,
                       p=[0.05, 0.25, 0.25, 0.15, 0.1, 0.1, 0.1])
    axis = rng.integers(0, 2, size=n)
    sign = rng.choice([-1.0, 1.0], size=n)
    d = np.zeros((n, 2))
    d[np.arange(n), axis] = steps * sign
    xy = np.cumsum(d, axis=0)
    # Pairs a margin apart (2 and 2.25, 4 and 4.25, 6 and 6.375: max(0.25, r/16)), far ranges
    # where the relative threshold exceeds the absolute one (6, 8), and some out of range.
    levels = rng.choice([2.0, 2.25, 3.0, 4.0, 4.25, 1.0, 6.0, 6.375, 8.0, 8.125, 0.5, 0.375], size=n,
                        p=[0.15, 0.1, 0.1, 0.15, 0.1, 0.05, 0.1, 0.05, 0.1, 0.04, 0.03, 0.03])
    # Runs of equal range (walls) with a level change now and then (blobs, far walls).
    hold = rng.random(n) < 0.7
    r = levels.copy()
    for i in range(1, n):
        if hold[i]:
            r[i] = r[i - 1]
    return xy, r


def _sp(xy: np.ndarray, r: np.ndarray) -> ScanPoints:
    n = len(r)
    a = np.arctan2(xy[:, 1], xy[:, 0]) if n else np.zeros(0)
    return ScanPoints(xy=xy, ranges=r, angles=a, times=np.zeros(n), index=np.arange(n))


@pytest.mark.parametrize("circular", [False, True])
def test_filter_points_matches_the_beam_by_beam_reference(circular: bool) -> None:
    """400 random dyadic scans, 1 to 40 points: keep, foreground and the removal counts equal
    the loop reference exactly. Guards every comparison's direction and its boundary (``>`` for
    ``>=`` at a distance of exactly the jump threshold, ``<=`` at the blob size, the range
    limits), the neighbour choice at both ends (a sentinel for an open scan, the wrap for a
    closed one), the segment ends and their outer neighbours, and the counts."""
    rng = np.random.default_rng(18)
    seen_fg = seen_speckle = seen_range = 0
    for _ in range(400):
        n = int(rng.integers(1, 41))
        xy, r = _dyadic_scan(rng, n)
        res = filter_points(_sp(xy, r), STATS, circular=circular)
        keep, fg, removed = _reference(xy, r, STATS, circular)
        assert res.keep.tolist() == keep
        assert res.foreground.tolist() == fg
        assert res.removed == removed
        assert res.keep.dtype == np.bool_ and res.foreground.dtype == np.bool_
        assert res.corner_mask.tolist() == [k and not f for k, f in zip(keep, fg, strict=True)]
        seen_fg += removed["foreground"]
        seen_speckle += removed["speckle"]
        seen_range += removed["range"]
    # The data exercise every test (else the comparison above proves little).
    assert seen_fg > 50 and seen_speckle > 50 and seen_range > 50


def test_an_empty_scan_removes_nothing() -> None:
    """No points: empty boolean masks and all three counts present and zero."""
    res = filter_points(_sp(np.zeros((0, 2)), np.zeros(0)), STATS)
    assert res.keep.shape == (0,) and res.foreground.shape == (0,)
    assert res.keep.dtype == np.bool_ and res.foreground.dtype == np.bool_
    assert res.removed == {"range": 0, "speckle": 0, "foreground": 0}


def test_a_post_in_front_of_a_wall_is_foreground_in_an_open_and_a_closed_scan() -> None:
    """A wall at 4 m, a 3-point post at 2 m in its middle: the post is foreground and kept for
    alignment; the wall is not foreground (its outer neighbours are the post and nothing)."""
    wall = [(4.0, y) for y in np.arange(-2.0, 2.01, 0.125)]
    post = [(2.0, -0.125), (2.0, 0.0), (2.0, 0.125)]
    pts = wall[:12] + post + wall[12:]
    xy = np.array(pts)
    r = np.hypot(xy[:, 0], xy[:, 1])
    st = RoomStats(max_range=10.0)
    for circular in (False, True):
        res = filter_points(_sp(xy, r), st, circular=circular)
        assert res.keep.all()
        assert np.flatnonzero(res.foreground).tolist() == [12, 13, 14]
        assert res.removed == {"range": 0, "speckle": 0, "foreground": 3}


def test_room_stats_bound_the_ranges_and_take_the_median_survey_sigma() -> None:
    """``max_range`` is the room's diagonal + 0.5 m; sigma is the median of the points' positive
    sigmas, floored at 3 mm, and the sensor's sigma without points (or with zero sigmas only)."""
    walls = parse_room({"format": "roompose.room/1", "name": "w",
                        "walls": [[[-3, -1], [5, -1], [5, 5], [-3, 5]]]})
    st = room_stats(walls)
    assert st.max_range == pytest.approx(math.hypot(8, 6) + 0.5, abs=1e-12)
    assert st.sigma == 0.012 and st.min_range == 0.0
    assert room_stats(walls, sensor_sigma=0.02).sigma == 0.02
    pts = [[x, y, s] for x, y, s in
           [(0, 0, 0.0), (1, 0, 0.01), (2, 0, 0.03), (0, 1, 0.02), (0, 3, 0.05), (4, 3, 0.0),
            (1, 1, 0.04)]]
    with_pts = parse_room({"format": "roompose.room/1", "name": "p", "points": pts})
    st = room_stats(with_pts)
    assert st.max_range == pytest.approx(5.5, abs=1e-12)
    assert st.sigma == pytest.approx(0.03, abs=1e-15)  # median of 0.01, 0.03, 0.02, 0.05, 0.04
    tiny = parse_room({"format": "roompose.room/1", "name": "t",
                       "points": [[0, 0, 0.001], [3, 4, 0.002], [1, 1, 0.0]]})
    assert room_stats(tiny).sigma == 0.003
    zero = parse_room({"format": "roompose.room/1", "name": "z",
                       "points": [[0, 0, 0.0], [3, 4, 0.0], [1, 1, 0.0]]})
    assert room_stats(zero, sensor_sigma=0.017).sigma == 0.017


def test_room_consistent_keeps_points_up_to_k_sigma_or_the_floor() -> None:
    """A residual of exactly ``max(k·sigma, floor)`` is on the room, the next float above is
    not; the floor wins when k·sigma is smaller, and k and floor are the documented 4 and 3 cm."""
    loose = RoomStats(max_range=1.0, sigma=0.0078125)  # 4 sigma = 0.03125 > 0.03
    thr = 0.03125
    res = room_consistent(np.array([0.0, thr, np.nextafter(thr, 1.0)]), loose)
    assert res.tolist() == [True, True, False] and res.dtype == np.bool_
    tight = RoomStats(max_range=1.0, sigma=0.001)  # 4 sigma = 0.004 < floor
    assert room_consistent(np.array([0.03, np.nextafter(0.03, 1.0)]), tight).tolist() == [True, False]
    assert room_consistent(np.array([0.0625, 0.0626]), tight, k=8.0, floor=0.0625).tolist() == [True, False]


def test_filter_result_corner_mask_withholds_the_foreground() -> None:
    """``corner_mask`` is keep and not foreground."""
    fr = FilterResult(np.array([True, True, False, False]), np.array([True, False, True, False]))
    assert fr.corner_mask.tolist() == [False, True, False, False]
    assert fr.removed == {}


def test_a_scan_is_open_unless_said_circular() -> None:
    """By default the first and last points are not neighbours: a first point far from the
    second is a speckle even when it lies next to the last one (which a closed scan would
    count as its neighbour)."""
    xy = np.array([[1.0, 0.0], [3.0, 0.0], [3.0, 0.125], [3.0, 0.25], [1.0, 0.125]])
    r = np.hypot(xy[:, 0], xy[:, 1])
    st = RoomStats(max_range=10.0)
    assert filter_points(_sp(xy, r), st).keep.tolist() == [False, True, True, True, False]
    assert filter_points(_sp(xy, r), st, circular=True).keep.tolist() == [True] * 5
