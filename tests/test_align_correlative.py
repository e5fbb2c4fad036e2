"""Global correlative search with branch and bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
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


def _scorer_and_blocks(n_points: int, seed: int) -> tuple[correlative._Scorer, correlative._Blocks,
                                                           np.ndarray, correlative.ScoreGrids]:
    """A scorer of ``n_points`` consecutive points of a real scan (repeated when it has fewer;
    neighbours share cells) and random blocks."""
    room = lshape()
    grids = correlative.build_score_grids(build_field(room, res=0.02))
    rng = np.random.default_rng(seed)
    pts = scan_to_points(make_scan(room, np.array([3.0, 6.5, 0.4]), rng)).xy
    pts = np.resize(pts, (n_points, 2))
    thetas = np.linspace(-math.pi, math.pi, 24, endpoint=False)
    offs = correlative._offsets(pts, thetas, grids.res, grids.width)
    ix0, iy0, ix1, iy1 = grids.box
    sc = correlative._Scorer.of(grids, offs, ix1, iy1)
    k = 500
    blocks = correlative._Blocks(rng.integers(0, len(thetas), k), rng.integers(ix0, ix1, k),
                                 rng.integers(iy0, iy1, k))
    return sc, blocks, offs, grids


def _naive(grids: correlative.ScoreGrids, offs: np.ndarray, level: int, b: correlative._Blocks) -> np.ndarray:
    """Every point's cell read one by one: the score the distinct-cell sums must equal."""
    grid = grids.levels[level].reshape(-1).astype(np.int64)
    return np.array([int(grid[offs[t] + y * grids.width + x].sum()) for t, x, y in zip(b.t, b.x, b.y, strict=True)])


def test_block_scores_equal_the_sum_over_every_point() -> None:
    # 120 points: uint16 sums; 300 points (255 x 300 > 65535): uint32 sums.
    for n_points in (120, 300):
        sc, blocks, offs, grids = _scorer_and_blocks(n_points, 7)
        assert int(sc.weights.sum(axis=1).min()) == n_points == int(sc.weights.sum(axis=1).max())
        assert sc.cells.shape[1] < n_points  # points do share cells: the weights are exercised
        for level in (0, 2, len(grids.levels) - 1):
            assert np.array_equal(sc.score(level, blocks), _naive(grids, offs, level, blocks))
            kids, got = sc.score_children(level, blocks, 2)
            want = sc.children(blocks, 2)
            assert np.array_equal(kids.t, want.t) and np.array_equal(kids.x, want.x)
            assert np.array_equal(kids.y, want.y)
            assert np.array_equal(got, _naive(grids, offs, level, want))


def test_leaves_skip_only_blocks_whose_leaves_the_final_cut_drops(monkeypatch: pytest.MonkeyPatch) -> None:
    # A first batch of 4 blocks: the rest are chosen by the bound test, which is what is checked.
    monkeypatch.setattr(correlative, "_FIRST_LEAF_BLOCKS", 4)
    sc, _, _, grids = _scorer_and_blocks(120, 8)
    # Blocks about the scan's true pose, so that many are near the best and the cut matters.
    rng = np.random.default_rng(9)
    cx = round((3.0 - grids.origin[0]) / grids.res)
    cy = round((6.5 - grids.origin[1]) / grids.res)
    k = 400
    blocks = correlative._Blocks(rng.integers(0, 24, k), cx + rng.integers(-4, 4, k) * 2,
                                 cy + rng.integers(-4, 4, k) * 2)
    bounds = sc.score(1, blocks)
    all_kids, all_scores = sc.score_children(0, blocks, 1)
    keep = 0.85
    kids, scores, best = sc.leaves(blocks, bounds, keep, 0)
    assert best == int(all_scores.max())
    assert len(scores) < len(all_scores)  # some blocks were skipped
    cut = all_scores >= keep * best
    assert 10 < int(cut.sum()) < len(all_scores) // 2
    kept = scores >= keep * best
    for a, b in ((kids.t[kept], all_kids.t[cut]), (kids.x[kept], all_kids.x[cut]),
                 (kids.y[kept], all_kids.y[cut]), (scores[kept], all_scores[cut])):
        assert np.array_equal(a, b)


def test_score_grids_report_their_bytes() -> None:
    """Bug caught: ``nbytes`` (the grids' memory, reported with the room's field) not the sum
    over every level: one uint8 per cell of one padded shape."""
    grids = correlative.build_score_grids(build_field(lshape(), res=0.02))
    h, w = grids.levels[0].shape
    assert all(lv.shape == (h, w) and lv.dtype == np.uint8 for lv in grids.levels)
    assert len(grids.levels) > 2
    assert grids.nbytes() == len(grids.levels) * h * w
