"""Global correlative search with branch and bound; against the brute-force maximum (issue 18)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from tests.helpers.localize import inside_poses, lshape, make_scan

from roompose.core.align import block_scores, correlative
from roompose.core.fields import build_field
from roompose.core.room import parse_room
from roompose.core.scanpoints import scan_to_points
from roompose.core.types import FloatArray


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
    offs = block_scores.numpy_offsets(pts, thetas, grids.res, grids.width)
    ix0, iy0, ix1, iy1 = grids.box
    sc = correlative._Scorer.of(grids, pts, thetas, ix1, iy1)
    k = 500
    blocks = correlative._Blocks(rng.integers(0, len(thetas), k), rng.integers(ix0, ix1, k),
                                 rng.integers(iy0, iy1, k))
    return sc, blocks, offs, grids


def _naive(grids: correlative.ScoreGrids, offs: np.ndarray, level: int, b: correlative._Blocks) -> np.ndarray:
    """Every point's cell read one by one: the score the distinct-cell sums must equal."""
    grid = grids.stack[level].reshape(-1).astype(np.int64)
    return np.array([int(grid[offs[t] + y * grids.width + x].sum()) for t, x, y in zip(b.t, b.x, b.y, strict=True)])


def test_block_scores_equal_the_sum_over_every_point() -> None:
    # 120 points: uint16 sums; 300 points (255 x 300 > 65535): uint32 sums.
    for n_points in (120, 300):
        sc, blocks, offs, grids = _scorer_and_blocks(n_points, 7)
        assert int(sc.weights.sum(axis=1).min()) == n_points == int(sc.weights.sum(axis=1).max())
        assert sc.cells.shape[1] < n_points  # points do share cells: the weights are exercised
        for level in (0, 2, grids.stack.shape[0] - 1):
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


def test_budget_keeps_the_same_blocks_whatever_lower_blocks_are_listed() -> None:
    """Bugs caught (``_best_first``): more or fewer than k kept, a block above the cut value
    dropped, ties broken by the list's order or by lower blocks present (then a better lower
    bound, which only drops lower blocks, would change what the search reports). Oracle: the
    same blocks kept from any shuffled list that holds the blocks at or above the cut."""
    rng = np.random.default_rng(44)
    n, k = 3000, 700
    b = correlative._Blocks(rng.integers(0, 300, n), rng.integers(0, 500, n), rng.integers(0, 500, n))
    scores = rng.integers(0, 40, n) * 100  # few distinct values: many ties at the cut
    sel = correlative._best_first(scores, b, k)
    v = np.sort(scores)[-k]
    assert int(sel.sum()) == k and bool(np.all(sel[scores > v])) and not np.any(sel[scores < v])
    assert 0 < int((sel & (scores == v)).sum()) < int((scores == v).sum())  # the tie is split
    want = {(t, x, y) for t, x, y in zip(b.t[sel], b.x[sel], b.y[sel], strict=True)}
    for seed in range(5):
        r = np.random.default_rng(seed)
        # Drop a random part of the blocks below the cut value and shuffle the rest.
        rest = np.flatnonzero((scores >= v) | (r.random(n) < 0.5))
        rest = rest[r.permutation(len(rest))]
        sub = correlative._best_first(scores[rest], b[rest], k)
        got = {(t, x, y) for t, x, y in zip(b.t[rest][sub], b.x[rest][sub], b.y[rest][sub], strict=True)}
        assert got == want


def test_descents_only_add_leaves_the_budget_cut_the_way_to(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bugs caught (``_branch_and_bound``'s descents from every level of 16-cell blocks and
    finer): a descent's bound pruning a block that holds a kept leaf, its leaves lost or
    listed twice, the result's order changed. Oracle: the same search with only the first
    descent, from the top; with a budget small enough to cut the way to the best."""
    room = lshape()
    grids = correlative.build_score_grids(build_field(room, res=0.02))
    rng = np.random.default_rng(45)
    pts = scan_to_points(make_scan(room, np.array([3.0, 6.5, 0.4]), rng)).xy
    sel = correlative._select_points(pts, grids.max_range, 120)
    thetas = correlative._rotations(sel, grids.res, 0.0, math.pi, None)
    ix0, iy0, ix1, iy1 = grids.box
    sc = correlative._Scorer.of(grids, sel, thetas, ix1, iy1)
    top = grids.stack.shape[0] - 1
    sz = 1 << top
    bx, by = np.arange(ix0, ix1, sz), np.arange(iy0, iy1, sz)
    blocks = correlative._Blocks(np.repeat(np.arange(len(thetas)), len(bx) * len(by)),
                                 np.tile(np.repeat(bx, len(by)), len(thetas)),
                                 np.tile(np.tile(by, len(bx)), len(thetas)))
    first = sc.score(top, blocks)
    for budget in (40, 150, 600, 10**9):
        got_b, got = correlative._branch_and_bound(sc, top, blocks, first, 0.85, budget)
        with monkeypatch.context() as m:
            m.setattr(correlative, "_PROBE_LEVEL", 0)
            ref_b, ref = correlative._branch_and_bound(sc, top, blocks, first, 0.85, budget)
        assert got.shape[0] and bool(np.all(got[:-1] >= got[1:]))
        keys = list(zip(got_b.t.tolist(), got_b.x.tolist(), got_b.y.tolist(), strict=True))
        assert len(set(keys)) == len(keys)
        if got[0] == ref[0]:
            assert np.array_equal(got, ref) and np.array_equal(got_b.t, ref_b.t)
            assert np.array_equal(got_b.x, ref_b.x) and np.array_equal(got_b.y, ref_b.y)
        else:
            assert got[0] > ref[0]
            # Every leaf of the reference that clears the better cut is still there.
            have = dict(zip(keys, got.tolist(), strict=True))
            for t, x, y, v in zip(ref_b.t, ref_b.x, ref_b.y, ref, strict=True):
                if v >= 0.85 * got[0]:
                    assert have[(int(t), int(x), int(y))] == v


def test_score_grids_report_their_bytes() -> None:
    """Bug caught: ``nbytes`` (the grids' memory, reported with the room's field) not the sum
    over every level: one uint8 per cell of one padded shape."""
    grids = correlative.build_score_grids(build_field(lshape(), res=0.02))
    depth, h, w = grids.stack.shape
    assert grids.stack.dtype == np.uint8 and depth > 2
    assert grids.nbytes() == depth * h * w


# --------------------------------------------------------------------------------------------
# correlative: branch and bound against the brute-force maximum.


def _brute(grids: correlative.ScoreGrids, sel: FloatArray, thetas: FloatArray,
           window: tuple[int, int, int, int]) -> FloatArray:
    """The level-0 score of every (heading, x cell, y cell) of the window, point by point."""
    ix0, iy0, ix1, iy1 = window
    grid = grids.stack[0].astype(np.int64)
    out = np.zeros((len(thetas), ix1 - ix0, iy1 - iy0), dtype=np.int64)
    for k, th in enumerate(thetas):
        c, s = math.cos(th), math.sin(th)
        ox = np.floor((c * sel[:, 0] - s * sel[:, 1]) / grids.res + 0.5).astype(np.int64)
        oy = np.floor((s * sel[:, 0] + c * sel[:, 1]) / grids.res + 0.5).astype(np.int64)
        for i, x in enumerate(range(ix0, ix1)):
            out[k, i] = grid[oy[None, :] + np.arange(iy0, iy1)[:, None], ox[None, :] + x].sum(axis=1)
    return out


@pytest.mark.parametrize(("region", "center", "halfwidth"), [
    ((2.5, 6.0, 3.4, 6.9), 0.4, 0.05),   # a hint's box and heading window
    ((2.7, 6.2, 3.2, 6.7), 0.0, math.pi),  # a small box at every heading
])
def test_search_finds_the_brute_force_maximum(region: tuple[float, float, float, float], center: float,
                                              halfwidth: float) -> None:
    """Bugs caught: a block pruned that holds the best pose (bounds, levels, children, the
    first bound's descent, the leaves' cut), the window cut from the region, the headings'
    step (the 90th-percentile point moves one cell) or range, the points selected, the score's
    scale, candidates below ``keep`` × the best, not sorted, or closer than the separation.
    Oracle: every heading and cell of the window scored point by point."""
    room = lshape()
    grids = correlative.build_score_grids(build_field(room, res=0.02))
    truth = np.array([3.0, 6.5, 0.4])
    pts = scan_to_points(make_scan(room, truth, np.random.default_rng(34))).xy
    n = 120
    cands = correlative.search(grids, pts, region=region, theta_center=center, theta_halfwidth=halfwidth,
                               n_points=n, keep=0.9, max_candidates=30, max_blocks=10**9)
    # The 120 points evenly spaced over the scan (all within the 30 m range).
    assert float(np.hypot(pts[:, 0], pts[:, 1]).max()) < 30.0
    sel = pts[np.linspace(0, len(pts) - 1, n).astype(np.intp)]
    r90 = float(np.percentile(np.hypot(sel[:, 0], sel[:, 1]), 90))
    step = min(max(0.1 / r90, math.radians(0.25)), math.radians(3.0))
    if halfwidth >= math.pi:
        thetas = np.arange(-math.pi, math.pi, step)
    else:
        m = math.ceil(halfwidth / step)
        thetas = center + step * np.arange(-m, m + 1)
    ox, oy = grids.origin
    ix0, iy0, ix1, iy1 = grids.box
    window = (max(ix0, math.floor((region[0] - ox) / 0.1)), max(iy0, math.floor((region[1] - oy) / 0.1)),
              min(ix1, math.ceil((region[2] - ox) / 0.1) + 1), min(iy1, math.ceil((region[3] - oy) / 0.1) + 1))
    brute = _brute(grids, sel, thetas, window)
    best = int(brute.max())
    assert cands and cands[0].score == best / (255.0 * n)
    for c in cands:
        k = int(np.argmin(np.abs(thetas - c.pose[2])))
        assert abs(thetas[k] - c.pose[2]) < 1e-12  # on the heading lattice
        i = round((c.pose[0] - ox) / 0.1 - 0.5) - window[0]
        j = round((c.pose[1] - oy) / 0.1 - 0.5) - window[1]
        assert abs((c.pose[0] - ox) / 0.1 - 0.5 - (i + window[0])) < 1e-9  # at a cell's centre
        assert c.score == brute[k, i, j] / (255.0 * n)
        assert brute[k, i, j] >= 0.9 * best
    assert all(a.score >= b.score for a, b in itertools.pairwise(cands))
    for a_i, a in enumerate(cands):
        for b in cands[a_i + 1:]:
            dth = abs(math.remainder(float(a.pose[2] - b.pose[2]), 2 * math.pi))
            # Non-maximum suppression: no two within 0.5 m and 10° of each other.
            assert not (math.hypot(*(a.pose[:2] - b.pose[:2])) < 0.5 and dth < math.radians(10.0))
    # The best is the simulated pose, to a cell and a heading step.
    assert math.hypot(*(cands[0].pose[:2] - truth[:2])) < 0.15
    assert abs(math.remainder(float(cands[0].pose[2] - truth[2]), 2 * math.pi)) < 2 * step


def test_a_search_of_one_cell_ranks_its_headings_like_brute_force() -> None:
    """Bug caught: a search whose box is a single cell (a point ``region`` on a cell corner:
    the translation is known, only the heading is asked) has no level to descend, so the
    greedy first bound has no leaf; taking the maximum of none raised instead of scoring the
    headings. Oracle: every heading at that cell scored point by point."""
    room = lshape()
    grids = correlative.build_score_grids(build_field(room, res=0.02))
    truth = np.array([3.0, 6.5, 0.4])
    pts = scan_to_points(make_scan(room, truth, np.random.default_rng(34))).xy
    ox, oy = grids.origin
    i, j = round((truth[0] - ox) / grids.res), round((truth[1] - oy) / grids.res)
    x, y = ox + i * grids.res, oy + j * grids.res
    n = 120
    cands = correlative.search(grids, pts, region=(x, y, x, y), n_points=n, keep=0.9,
                               max_candidates=30, max_blocks=10**9)
    sel = pts[np.linspace(0, len(pts) - 1, n).astype(np.intp)]
    r90 = float(np.percentile(np.hypot(sel[:, 0], sel[:, 1]), 90))
    step = min(max(0.1 / r90, math.radians(0.25)), math.radians(3.0))
    thetas = np.arange(-math.pi, math.pi, step)
    brute = _brute(grids, sel, thetas, (i, j, i + 1, j + 1))[:, 0, 0]
    assert cands and cands[0].score == int(brute.max()) / (255.0 * n)
    for c in cands:
        assert (c.pose[0], c.pose[1]) == pytest.approx((x + 0.5 * grids.res, y + 0.5 * grids.res))
        k = int(np.argmin(np.abs(thetas - c.pose[2])))
        assert c.score == brute[k] / (255.0 * n) and brute[k] >= 0.9 * brute.max()
    assert abs(math.remainder(float(cands[0].pose[2] - truth[2]), 2 * math.pi)) < 2 * step


def test_score_grid_cells_are_the_gaussian_of_their_blocks_nearest_wall() -> None:
    """Bugs caught (``build_score_grids``, ``_block_min``): the cell size (0.1 m below 4 000 m²
    of field, 0.2 m from it; a whole number of field cells, one allowed), the field's area,
    the block's minimum distance (blocks cut by the field's edge padded with +inf, not NaN),
    the score's Gaussian and rounding, the 30 m default range and the padding it sets. Oracle:
    each score cell recomputed from the field's distances block by block."""
    for walls, want_res in (([[0, 0], [76, 0], [76, 36], [0, 36]], 0.1),
                            ([[0, 0], [76, 0], [76, 66], [0, 66]], 0.2)):
        room = parse_room({"format": "roompose.room/1", "name": "big", "walls": [walls]})
        field = build_field(room, res=0.1)
        h, w = field.shape
        area = h * w * 0.1**2
        assert (area < 4000.0) == (want_res == 0.1)  # 80 m x 40 m and 80 m x 70 m of field
        grids = correlative.build_score_grids(field)
        assert grids.res == pytest.approx(want_res) and grids.max_range == 30.0
        k = round(want_res / 0.1)
        depth = grids.stack.shape[0] - 1
        assert grids.pad == math.ceil(30.0 / want_res - 1e-9) + (1 << depth) + 2
        pad = grids.pad
        rng = np.random.default_rng(38)
        hb, wb = -(-h // k), -(-w // k)
        # Sampled cells, the last row and column (cut by the field's edge when k = 2) among them.
        cells = [(hb - 1, wb - 1), (hb - 1, 0), (0, wb - 1)] + [
            (int(rng.integers(0, hb)), int(rng.integers(0, wb))) for _ in range(200)]
        for i, j in cells:
            dmin = float(field.dist[i * k:(i + 1) * k, j * k:(j + 1) * k].min())
            want = round(255.0 * math.exp(-0.5 * (dmin / grids.res) ** 2))
            assert int(grids.stack[0][pad + i, pad + j]) == want
    # Field cells already 0.1 m: one field cell per score cell.
    small = build_field(lshape(), res=0.1)
    g = correlative.build_score_grids(small)
    assert g.res == pytest.approx(0.1)
    assert g.box[2] - g.box[0] == small.shape[1] and g.box[3] - g.box[1] == small.shape[0]


def test_the_compiled_search_reports_what_the_numpy_search_does(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bug caught: any step of the compiled path (the rotated cells, the children kept above
    the cut, the descents) that changes a candidate. Oracle: the same searches on the numpy
    implementations, whole room and hinted, with the sparse frames' wide keep."""
    room = lshape()
    grids = correlative.build_score_grids(build_field(room, res=0.02))
    rng = np.random.default_rng(74)
    cases = []
    for pose in inside_poses(room, 6, rng):
        pts = scan_to_points(make_scan(room, pose, rng)).xy
        cases.append((pts, {}))
        cases.append((pts, {"region": (pose[0] - 2.0, pose[1] - 2.0, pose[0] + 2.0, pose[1] + 2.0),
                            "theta_center": float(pose[2]), "theta_halfwidth": 1.0, "n_points": 250,
                            "keep": 0.85, "max_candidates": 10, "max_blocks": 400}))
    assert block_scores.warm_up() == "numba"
    fast = [correlative.search(grids, pts, **kw) for pts, kw in cases]
    monkeypatch.setattr(block_scores, "_load_compiled", lambda: None)
    slow = [correlative.search(grids, pts, **kw) for pts, kw in cases]
    assert all(fast)
    for a, b in zip(fast, slow, strict=True):
        assert [(c.pose.tolist(), c.score) for c in a] == [(c.pose.tolist(), c.score) for c in b]
