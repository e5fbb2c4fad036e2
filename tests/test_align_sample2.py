"""Alignment, corners and the geometric first pose on small hand-built inputs (issue 18:
written against the survivors of a fresh ``make mutate`` sample of ``core/``). Each test's
oracle is a closed form or the documented contract on an input small enough to work out."""

from __future__ import annotations

import math

import numpy as np

from roompose.core import corners, geometric
from roompose.core.align import correlative, gn
from roompose.core.align import paper as A
from roompose.core.fields import build_field
from roompose.core.room import parse_room
from roompose.core.types import FloatArray

# --------------------------------------------------------------------------------------------
# correlative: branch and bound on a hand-made score grid.


def _pooled(base: np.ndarray, depth: int) -> tuple[np.ndarray, ...]:
    """Level h holds the maximum over the 2^h x 2^h window starting at each cell (cells past
    the grid's end read 0), computed cell by cell."""
    h, w = base.shape
    out = [base]
    for lv in range(1, depth + 1):
        s = 1 << lv
        pad = np.zeros((h + s, w + s), dtype=np.uint8)
        pad[:h, :w] = base
        out.append(np.array([[pad[i:i + s, j:j + s].max() for j in range(w)] for i in range(h)],
                            dtype=np.uint8))
    return tuple(out)


def _two_heading_search() -> tuple[correlative._Scorer, correlative._Blocks, int, int]:
    """A 3 x 3 cell box searched at two "headings" of one point each (top level 2, one block per
    heading). Heading 0 reads the grid at the box's cells, heading 1 ten columns to the right.

    Heading 0: every leaf in the box scores 10 except (2, 2), 50; the cell (3, 3), just past
    the box's corner, scores 250, so the block bounds above (2, 2) are 250. Heading 1: its best
    leaf (1, 1) scores 200, the rest 10. The best pose is heading 1 at (1, 1)."""
    ix0 = iy0 = 2
    base = np.zeros((12, 24), dtype=np.uint8)
    base[iy0:iy0 + 4, ix0:ix0 + 4] = 10
    base[iy0 + 2, ix0 + 2] = 50
    base[iy0 + 3, ix0 + 3] = 250
    base[iy0:iy0 + 3, ix0 + 10:ix0 + 13] = 10
    base[iy0 + 1, ix0 + 11] = 200
    grids = correlative.ScoreGrids(np.stack(_pooled(base, 2)), (0.0, 0.0), 0.1, 0, (ix0, iy0, ix0 + 3, iy0 + 3), 30.0)
    cells = np.array([[0], [10]], dtype=np.int32)
    sc = correlative._Scorer(grids, cells, np.ones((2, 1), dtype=np.uint16), 1, ix0 + 3, iy0 + 3)
    blocks = correlative._Blocks(np.array([0, 1], dtype=np.int64), np.array([ix0, ix0], dtype=np.int64),
                                 np.array([iy0, iy0], dtype=np.int64))
    return sc, blocks, ix0, iy0


def test_the_first_bound_is_a_leaf_score_not_a_coarser_levels_bound() -> None:
    """Bug caught (``_descend``, the first descent): the greedy descent skipping every other level, so at an
    even top level it stops one level short and returns a 2 x 2 block's bound (250 here, the
    cell past the box's corner) as the "best score found": ``keep`` x that prunes the true
    best pose (200) and the search reports nothing. Oracle: the grid's leaves, by hand; with
    no budget cut the one leaf within ``keep`` = 0.9 of the best is the best itself."""
    sc, blocks, ix0, iy0 = _two_heading_search()
    leaves, scores = correlative._branch_and_bound(sc, 2, blocks, sc.score(2, blocks), 0.9, 10**9)
    assert scores.tolist() == [200]
    assert (int(leaves.t[0]), int(leaves.x[0]), int(leaves.y[0])) == (1, ix0 + 1, iy0 + 1)


def test_a_budget_cut_search_reports_no_leaf_below_keep_of_the_best_it_saw() -> None:
    """Bug caught (``_branch_and_bound``): with the block budget cut to one block the levels
    follow heading 0 (bound 250) to its single leaf in the box, (2, 2) scoring 50, while the
    first descent already saw 200 (heading 1). Returning that lone leaf without the final
    ``keep`` cut reports a pose scoring a quarter of one the search had found, as a candidate
    "within ``keep`` of the best". Only a budget cut can do this: without one a lone leaf left
    is the best one seen. Oracle: the leaves by hand; every returned leaf must score at least
    ``keep`` x 200 (an empty answer does)."""
    sc, blocks, _, _ = _two_heading_search()
    _, scores = correlative._branch_and_bound(sc, 2, blocks, sc.score(2, blocks), 0.9, 1)
    assert all(int(s) >= 0.9 * 200 for s in scores)


# --------------------------------------------------------------------------------------------
# gn: points off the grid during the iterations.


def test_points_near_and_off_the_grid_are_dropped_during_the_iterations() -> None:
    """Bug caught (``_iterate``): the iterations' passes made without the grid check, so points
    off the grid read clipped border cells as if they were walls instead of being dropped with
    the iterations' 1 m margin; the fit then keeps them (its mask and matched share are of 60
    or 67 points, not of the 50 on the wall). Oracle: the points placed by hand, 50 on the top
    wall, 10 half a metre inside the grid's left edge and 7 beyond its right edge."""
    room = parse_room({"format": "roompose.room/1", "name": "bare",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})
    field = build_field(room, res=0.02)
    x0 = field.origin[0]
    x1 = x0 + field.shape[1] * field.res
    rng = np.random.default_rng(41)
    on_wall = np.column_stack([rng.uniform(1.0, 9.0, 50), np.full(50, 7.0) + rng.normal(0.0, 0.003, 50)])
    near_border = np.column_stack([np.full(10, x0 + 0.5), rng.uniform(1.0, 6.0, 10)])
    beyond = np.column_stack([np.full(7, x1 + 0.5), rng.uniform(1.0, 6.0, 7)])
    pose = np.array([5.0, 3.5, 0.0])
    sensor = np.vstack([on_wall, near_border, beyond]) - pose[:2]
    res = gn.fit(field, sensor, pose)
    assert res.n_points == 67 and res.matched.shape == (50,) and res.matched.all()
    assert res.n_matched == 50 and res.matched_ratio == 50 / 67
    assert abs(res.pose[1] - 3.5) < 0.01


# --------------------------------------------------------------------------------------------
# paper: the brute force's error and the Gauss-Newton's inliers.


def _room_reference() -> A.ReferenceField:
    segs = np.array([[0, 0, 5, 0], [5, 0, 5, 3], [5, 3, 0, 3], [0, 3, 0, 0]], dtype=np.float64)
    p, n = A.sample_segments(segs)
    return A.build_field(p, n)


def test_the_brute_force_error_of_a_point_left_of_the_grid_is_the_cap() -> None:
    """Bug caught (``pose_errors``): the column of a point left of the grid not clamped at 0:
    the negative column wraps to a cell of an earlier row (half a grid to the left: the middle
    of the row below, on the bottom wall) and the point far off the room reads as lying on that
    wall, so a pose throwing points off the grid scores as if they matched. Oracle: the field's
    own lookup (a point off the grid is ``OUTSIDE_M`` away) truncated at the cap."""
    ref = _room_reference()
    w = ref.shape[1]
    iy = int((0.02 - ref.origin[1]) / ref.res)  # the bottom wall's row plus one
    pts = np.array([[1.0, 0.01], [2.5, 2.99], [4.99, 1.5],
                    [ref.origin[0] - 0.5 * w * ref.res, ref.origin[1] + (iy + 0.5) * ref.res]])
    cap = 0.1
    pose = np.array([0.0, 0.0, 0.0])
    want = float(np.mean(np.minimum(A.residuals(ref, pts, pose) ** 2, cap * cap)))
    assert A.residuals(ref, pts, pose)[3] == A.OUTSIDE_M
    got = float(A.pose_errors(ref, pts, pose[None], cap)[0])
    assert abs(got - want) < 1e-7


def test_gauss_newton_uses_a_cell_whose_line_is_exactly_horizontal() -> None:
    """Bug caught (``gauss_newton``): the has-a-line test of a cell (normal not (0, 0))
    written so that a line with nx exactly 0 (a horizontal wall; estimated normals give such
    cells) counts as none: the points on it are no inliers, and a frame seeing only such a
    wall is refused. Oracle: every cell holds the line y = 0.5, the points lie 1 cm above it,
    so one step moves the pose 1 cm down and every point is an inlier."""
    h = w = 20
    table = np.tile(np.array([0.0, 1.0, 0.5], dtype=np.float32), (h * w, 1))
    ref = A.ReferenceField(table, (0.0, 0.0), 0.1, (h, w), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1))
    pts = np.column_stack([np.linspace(0.2, 1.8, 10), np.full(10, 0.51)])
    pose, rms, ratio = A.gauss_newton(ref, pts, np.array([0.0, 0.0, 0.0]))
    assert ratio == 1.0
    assert abs(pose[1] + 0.01) < 1e-6 and abs(pose[0]) < 1e-9 and abs(pose[2]) < 1e-9
    assert rms < 1e-6


# --------------------------------------------------------------------------------------------
# corners: boundary flags, curvature chords, open scans.


def test_both_ends_of_a_jump_get_their_occluding_side() -> None:
    """Bug caught (``boundary``): the near side of a jump flagged only where the range grows
    past it, not where it shrinks (the first point after a jump towards a nearer wall), so a
    corner next to that edge is not known to be at an occluding edge. Oracle: two jumps by
    hand, 5 m -> 2 m -> 5 m."""
    far1 = np.column_stack([np.full(5, 5.0), np.linspace(-0.2, 0.0, 5)])
    near = np.column_stack([np.full(5, 2.0), np.linspace(0.05, 0.13, 5)])
    far2 = np.column_stack([np.full(5, 5.0), np.linspace(0.4, 0.6, 5)])
    b = corners.boundary(np.vstack([far1, near, far2]))
    assert b.seg.tolist() == [0] * 5 + [1] * 5 + [2] * 5
    assert np.flatnonzero(b.near_side).tolist() == [5, 9]


def test_a_chord_of_exactly_half_the_scale_has_a_curvature() -> None:
    """Bug caught (``curvature``): a back chord of exactly scale/2 taken as too short (NaN),
    though only chords *shorter* than scale/2 are. Oracle: points 0.25 m apart on a straight
    line (exact binary fractions), scale 0.5: the second point's back chord is 0.25 m."""
    xy = np.column_stack([np.arange(6) * 0.25, np.zeros(6)])
    b = corners.boundary(xy, corners.CornerParams(smooth=0, jump_abs=1.0))
    k = corners.curvature(b, 0.5)
    assert math.isnan(k[0]) and k[1] == 0.0 and k[4] == 0.0 and math.isnan(k[5])


def test_an_open_scans_first_corner_is_not_at_an_occluding_edge() -> None:
    """Bug caught (``detect``): an open scan (not circular) padded with its own last point
    before its first, so its start reads as a jump from the last (farther) return: a corner
    near the first beam gets ``break_near`` = 1, as if beside an occluding edge (which the
    classifier takes as a false corner). Oracle: the corner 8 cm after the first point, the
    scan's far end 5 m off; nothing comes before the first beam."""
    a = np.column_stack([np.full(9, 2.0), np.linspace(-0.08, 0.0, 9)])  # up to the corner
    t = np.linspace(0.01, 0.6, 60)
    b = np.column_stack([2.0 - t, np.zeros_like(t)])  # the other wall, away from it
    far = np.column_stack([np.linspace(-5.0, -5.0, 20), np.linspace(1.0, 1.2, 20)])
    c = corners.detect(np.vstack([a, b, far]))
    at = np.flatnonzero(np.hypot(*(c.peak - [2.0, 0.0]).T) < 0.03)
    assert len(at) == 1
    i = corners.FEATURE_NAMES.index("break_near")
    assert c.features[at[0], i] == 0.0


# --------------------------------------------------------------------------------------------
# geometric: translations, weights, hypotheses.


def test_three_translations_per_heading_by_default() -> None:
    """Bug caught (``_translations``): the default number of distinct translations kept per
    heading (3) raised, so every frame brings more wrong placements to the scorer. Oracle: a
    4 x 3 rectangle's corners seen in place: the identity (4 corners) and four shifts by a
    side (2 corners each) have two or more matches."""
    ref = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])
    out = geometric._translations(ref.copy(), ref, 0.25)
    assert len(out) == 3
    assert np.array_equal(out[0][0], [0.0, 0.0]) and out[0][1:] == (4, 0.0)
    assert all(o[1] == 2 for o in out[1:])


def test_a_recess_twin_half_a_metre_away_is_kept_as_its_own_translation() -> None:
    """Bug caught (``_translations``): two translations within 1.1 m (not 0.1 m) taken as the
    same, so a recess's twin placement half a metre from the first pairing is dropped and the
    score never sees it. Oracle: frame corners 3 m apart, reference corners at 0, 0.5, 3 and
    3.5 m on one line: shifts 0 and 0.5 m each match both."""
    rc = np.array([[0.0, 0.0], [3.0, 0.0]])
    ref = np.array([[0.0, 0.0], [0.5, 0.0], [3.0, 0.0], [3.5, 0.0]])
    out = geometric._translations(rc, ref, 0.25)
    got = sorted((round(float(o[0][0]), 9), round(float(o[0][1]), 9), o[1]) for o in out)
    assert got == [(0.0, 0.0, 2), (0.5, 0.0, 2)]


def test_short_unsure_arms_weigh_less_in_the_wall_consistency() -> None:
    """Bug caught (``geometric_pose``): the arms' weights not passed to the dominant direction,
    so short, unsure arms (weight 0.05) count as much as the long walls: unweighted only 3 of
    the 6 arm lines agree (0.5, below the 0.6 consistency) and the frame fails with
    "inconsistent walls". Oracle: the weighted share (3 / 3.15) by hand; three corners of a
    4 x 3 rectangle seen in place (its 180-degree twin matches only two of them)."""
    geo = geometric.RoomGeometry(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]),
                                 np.zeros((0, 2)), 0.0, True)
    c = geo.corners[:3].copy()
    # Lines within 10 degrees of the walls: 0 and pi/2; 0.7, 0.4 and 1.1 are not.
    dirs = np.array([[0.0, math.pi / 2], [0.0, 0.7], [0.4, 1.1]])
    w = np.array([[1.0, 1.0], [1.0, 0.05], [0.05, 0.05]])
    assert geometric.dominant_direction(dirs)[1] == 0.5
    assert abs(geometric.dominant_direction(dirs, w)[1] - 3 / 3.15) < 1e-12
    r = geometric.geometric_pose(c, dirs, geo, arm_weights=w)
    assert r.reason is None and r.pose is not None and r.matched == 3
    assert np.allclose(r.pose, [0.0, 0.0, 0.0], atol=1e-9)


def test_a_many_cornered_room_with_over_200_pair_hypotheses_still_answers() -> None:
    """Bug caught (``_pair_hypotheses``): past 200 heading hypotheses the collection returned
    nothing instead of the hypotheses found, so a non-rectilinear room with many corners (a
    24-sided hall: every chord repeats 24 times) fails with "the corners match no placement".
    Oracle: the frame's corners are six consecutive vertices of the hall seen from a known
    pose, and the score (a stand-in for the alignment score) is the distance to that pose."""
    a = 2.0 * math.pi * np.arange(24) / 24
    poly = np.column_stack([6.0 * np.cos(a), 6.0 * np.sin(a)])
    room = parse_room({"format": "roompose.room/1", "name": "round",
                       "walls": [poly.round(6).tolist()]})
    geo = geometric.room_geometry(room)
    assert not geo.rectilinear and len(geo.corners) == 24
    truth = np.array([1.0, -0.5, 0.3])
    world = geo.corners[np.argsort(np.arctan2(geo.corners[:, 1], geo.corners[:, 0]))][12:18]
    c, s = math.cos(truth[2]), math.sin(truth[2])
    sensor = (world - truth[:2]) @ np.array([[c, -s], [s, c]])
    hyps = geometric._pair_hypotheses(sensor, geo.corners, 0.25)
    assert len(hyps) > 200

    def score(poses: FloatArray) -> FloatArray:
        d = poses - truth
        return np.asarray(np.hypot(d[:, 0], d[:, 1]) + np.abs(np.remainder(d[:, 2] + math.pi, 2 * math.pi) - math.pi))

    r = geometric.geometric_pose(sensor, np.zeros((6, 2)), geo, score=score)
    assert r.reason is None and r.pose is not None and r.matched == 6
    assert np.allclose(r.pose, truth, atol=1e-6)
