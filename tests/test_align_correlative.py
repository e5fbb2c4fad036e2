"""Global correlative search with branch and bound."""

from __future__ import annotations

import math

import numpy as np
from tests.helpers.localize import inside_poses, lshape, make_scan

from roompose.core.align import correlative
from roompose.core.fields import build_field
from roompose.core.scanpoints import scan_to_points


def _close(c: correlative.Candidate, pose: np.ndarray) -> bool:
    dth = abs(math.remainder(float(c.pose[2] - pose[2]), 2 * math.pi))
    return bool(np.hypot(*(c.pose[:2] - pose[:2])) < 0.2 and dth < math.radians(3))


def test_finds_random_poses_without_a_prior() -> None:
    room = lshape()
    grids = correlative.build_score_grids(build_field(room, res=0.02))
    rng = np.random.default_rng(5)
    hits = 0
    poses = inside_poses(room, 12, rng)
    for pose in poses:
        pts = scan_to_points(make_scan(room, pose, rng)).xy
        cands = correlative.search(grids, pts)
        hits += bool(cands) and _close(cands[0], pose)
    assert hits == len(poses)


def test_region_and_heading_window_limit_the_search() -> None:
    room = lshape()
    grids = correlative.build_score_grids(build_field(room, res=0.02))
    rng = np.random.default_rng(6)
    pose = np.array([3.0, 6.5, 0.4])
    pts = scan_to_points(make_scan(room, pose, rng)).xy
    inside = correlative.search(grids, pts, region=(2.0, 5.5, 4.0, 7.5), theta_center=0.3,
                                theta_halfwidth=0.3)
    assert inside and _close(inside[0], pose)
    elsewhere = correlative.search(grids, pts, region=(8.0, 0.5, 11.0, 4.0))
    assert all(not _close(c, pose) for c in elsewhere)
