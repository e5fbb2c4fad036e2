"""``core.mapping``'s per-cell aggregation against a brute-force reference: points grouped by
their cell in a dict, the mean and the smaller eigenvalue of each cell's covariance from
``numpy.linalg.eigvalsh``, and the room's selection of cells (hits, range, the point limit)."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
from tests.helpers.localize import corridor, make_scan

from roompose.core import mapping
from roompose.core.geom import transform_points
from roompose.core.mapping import _cells, map_from_poses
from roompose.core.prefilter import prefilter
from roompose.core.room import MapAccuracy
from roompose.core.types import Pose2D, Scan


def _reference_cells(p: np.ndarray, cell: float, floor: float) -> dict[tuple[int, int], tuple[float, float, float, int]]:
    groups: dict[tuple[int, int], list[np.ndarray]] = defaultdict(list)
    for q in p:
        groups[(math.floor(q[0] / cell), math.floor(q[1] / cell))].append(q)
    out = {}
    for key, qs in groups.items():
        a = np.array(qs)
        mean = a.mean(axis=0)
        cov = (a - mean).T @ (a - mean) / len(a)
        lam = float(np.linalg.eigvalsh(cov)[0])
        out[key] = (float(mean[0]), float(mean[1]), max(math.sqrt(max(lam, 0.0)), floor), len(a))
    return out


def test_cells_match_the_brute_force_grouping() -> None:
    """Random points (negative coordinates, a slanted cluster per cell, single points): one
    entry per occupied cell, in row-major order of the cells, with the cell's mean, the spread
    across its points' principal direction (floored) and the count. Guards the cell index (floor,
    the shift by the minimum, the row key), every moment, the eigenvalue's sign, the floors."""
    rng = np.random.default_rng(3)
    centres = rng.uniform(-2.0, 1.0, size=(60, 2))
    pts = [c + rng.normal(0.0, 0.01, size=(int(rng.integers(1, 9)), 2)) @ np.array([[1.0, 0.6], [0.0, 0.3]])
           for c in centres]
    p = np.vstack(pts)
    cell, floor = 0.1, 0.001
    mx, my, sigma, counts = _cells(p, cell, floor)
    ref = _reference_cells(p, cell, floor)
    keys = sorted(ref)
    assert len(mx) == len(keys) and counts.dtype == np.int64
    for k, key in enumerate(keys):
        x, y, s, c = ref[key]
        assert (mx[k], my[k]) == pytest.approx((x, y), abs=1e-12)
        assert sigma[k] == pytest.approx(s, abs=1e-7)
        assert counts[k] == c
    assert (sigma > floor).sum() > 10 and (sigma == floor).sum() > 10  # both branches exercised


def test_cells_of_a_wide_grid_do_not_collide() -> None:
    """Cells far apart in y (the row key's width is the y extent + 1): two points in the same
    column, one in the y-extreme cell, stay in separate cells."""
    p = np.array([[0.01, 0.01], [0.01, 9.99], [0.02, 0.02], [0.21, 0.01], [0.21, 9.99]])
    mx, my, sigma, counts = _cells(p, 0.1, 0.001)
    assert counts.tolist() == [2, 1, 1, 1]
    assert mx.tolist() == pytest.approx([0.015, 0.01, 0.21, 0.21], abs=1e-12)
    assert my.tolist() == pytest.approx([0.015, 9.99, 0.01, 9.99], abs=1e-12)
    # Two points: the spread across their line is zero, so the floor.
    assert sigma.tolist() == pytest.approx([0.001] * 4, abs=1e-9)


def _scene() -> tuple[list[Scan], list[Pose2D]]:
    room = corridor()
    rng = np.random.default_rng(11)
    poses = [np.array([-3.0, 0.1, 0.05]), np.array([2.0, -0.2, -0.1])]
    scans = [make_scan(room, p, rng, beams=720) for p in poses]
    return scans, [Pose2D(*p) for p in poses]


def _room_points(scans: list[Scan], poses: list[Pose2D], max_range: float) -> np.ndarray:
    parts = []
    for scan, pose in zip(scans, poses, strict=True):
        fp = prefilter(scan)
        parts.append(transform_points(pose.as_array(), fp.xy[fp.ranges <= max_range]))
    return np.vstack(parts)


def test_map_from_poses_keeps_the_cells_of_the_returns_within_range() -> None:
    """The room's points are the cells of all scans' filtered returns up to ``max_range``
    (inclusive) at their poses, those hit at least ``min_hits`` times; its meta and accuracy."""
    scans, poses = _scene()
    for max_range, min_hits, cell in ((30.0, 1, 0.05), (6.0, 2, 0.1), (4.0, 3, 0.2)):
        allp = _room_points(scans, poses, max_range)
        ref = _reference_cells(allp, cell, 0.004)
        want = [ref[k] for k in sorted(ref) if ref[k][3] >= min_hits]
        out = map_from_poses(scans, poses, "m", cell=cell, min_hits=min_hits, sigma_floor=0.004,
                             max_range=max_range, pose_sigma_xy_m=0.03, pose_sigma_theta_rad=0.004)
        assert out.points is not None and out.points.shape == (len(want), 3)
        np.testing.assert_allclose(out.points[:, :2], [w[:2] for w in want], atol=1e-12)
        np.testing.assert_allclose(out.points[:, 2], [w[2] for w in want], atol=1e-7)
        assert out.name == "m"
        assert dict(out.meta) == {"source": "logged-poses", "frames": 2, "cell_m": cell}
        assert out.accuracy == MapAccuracy(0.03, 0.004)
    # A range limit at exactly one return's range keeps it.
    fp = prefilter(scans[0])
    r0 = float(np.sort(fp.ranges)[len(fp.ranges) // 2])
    at = map_from_poses(scans[:1], poses[:1], "m", max_range=r0)
    below = map_from_poses(scans[:1], poses[:1], "m", max_range=float(np.nextafter(r0, 0.0)))
    assert at.points is not None and below.points is not None
    ref_at = _reference_cells(_room_points(scans[:1], poses[:1], r0), 0.05, 0.005)
    assert len(at.points) == len(ref_at) and len(below.points) <= len(at.points)


def test_map_from_poses_keeps_the_best_supported_cells_within_the_point_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    """Over the document's point limit (lowered here to 20-odd) the cells with the most returns are
    kept, in their row-major order."""
    scans, poses = _scene()
    allp = _room_points(scans, poses, 30.0)
    ref = _reference_cells(allp, 0.5, 0.005)
    keys = sorted(ref)
    counts = np.array([ref[k][3] for k in keys])
    order = np.argsort(-counts, kind="stable")
    # A limit where the counts do not tie across it (else the choice would be ambiguous).
    limit = next(k for k in range(20, len(order)) if counts[order[k - 1]] > counts[order[k]])
    monkeypatch.setattr(mapping, "MAX_POINTS", limit)
    top = sorted(order[:limit].tolist())
    out = map_from_poses(scans, poses, "m", cell=0.5)
    assert out.points is not None and out.points.shape == (limit, 3) and limit < len(keys)
    np.testing.assert_allclose(out.points[:, :2], [ref[keys[i]][:2] for i in top], atol=1e-12)
    # The default floor of the spread is 5 mm.
    np.testing.assert_allclose(out.points[:, 2], [ref[keys[i]][2] for i in top], atol=1e-7)


def test_map_from_poses_refuses_unpaired_scans_and_handles_no_returns() -> None:
    """One pose per scan, or ``ValueError``; no scans at all give an empty points room that
    says how many frames it saw."""
    scans, poses = _scene()
    with pytest.raises(ValueError) as exc:
        map_from_poses(scans, poses[:1], "m")
    assert str(exc.value) == "one pose per scan is needed"
    empty = map_from_poses([], [], "e")
    assert empty.points is not None and empty.points.shape == (0, 3)
    assert dict(empty.meta) == {"source": "logged-poses", "frames": 0}
    assert empty.accuracy is None and empty.name == "e"
    # Scans whose returns are all beyond the range limit: empty too, with the frame count.
    far = map_from_poses(scans, poses, "f", max_range=0.01)
    assert far.points is not None and far.points.shape == (0, 3)
    assert dict(far.meta) == {"source": "logged-poses", "frames": 2}


def test_map_from_poses_drops_returns_beyond_30_m_by_default() -> None:
    """The default range limit is 30 m: of a scan seeing a circular wall at 30.5 m on one half
    and 29.5 m on the other, only the near half is mapped."""
    n = 720
    ranges = np.where(np.arange(n) < n // 2, 29.5, 30.5)
    scan = Scan(ranges=ranges, angle_start=-math.pi, angle_step=2 * math.pi / n, stamp_ms=0,
                range_max=80.0)
    out = map_from_poses([scan], [Pose2D(0.0, 0.0, 0.0)], "far")
    assert out.points is not None and len(out.points) > 100
    d = np.hypot(out.points[:, 0], out.points[:, 1])
    assert d.max() < 30.0
    wide = map_from_poses([scan], [Pose2D(0.0, 0.0, 0.0)], "far", max_range=31.0)
    assert wide.points is not None and np.hypot(wide.points[:, 0], wide.points[:, 1]).max() > 30.0
