"""Small pure pieces of the survey (``core.survey``) against closed forms: polygon areas,
the corner order around a cycle of edges, the caller's poses of the usable frames."""

from __future__ import annotations

import numpy as np
import pytest

from roompose.core.geom import compose, transform_points
from roompose.core.survey.frames import Frame, coverage, frame_direction, prepare, velocities
from roompose.core.survey.landmarks import _area, _cluster, _cycle, polygons
from roompose.core.survey.pipeline import _given_poses, _into_standard_frame
from roompose.core.survey.standard import _find_marker, _Walls, longest_run, standard_frame
from roompose.core.types import Pose2D, Scan
from roompose.errors import SurveyError


def test_area_is_the_polygons_area_in_either_orientation() -> None:
    """A 3 x 2 rectangle (6 m²) shifted off the origin, a right triangle (½·4·3), an L (5 m²),
    clockwise or counter-clockwise."""
    rect = np.array([[1.0, 1.0], [4.0, 1.0], [4.0, 3.0], [1.0, 3.0]])
    tri = np.array([[-2.0, 0.0], [2.0, 0.0], [-2.0, 3.0]])
    ell = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [1.0, 1.0], [1.0, 3.0], [0.0, 3.0]])
    for poly, want in ((rect, 6.0), (tri, 6.0), (ell, 5.0)):
        assert _area(poly) == pytest.approx(want, abs=1e-12)
        assert _area(poly[::-1]) == pytest.approx(want, abs=1e-12)


def _edges(n: int, pairs: list[tuple[int, int]]) -> np.ndarray:
    e = np.zeros((n, n), dtype=bool)
    for a, b in pairs:
        e[a, b] = e[b, a] = True
    return e


def test_cycle_walks_the_ring_from_its_first_member() -> None:
    """A ring 0-3-1-4-2-0 (plus an unrelated ring 5-6-7): the walk from member 0 visits every
    member once along the edges; a triangle closes too."""
    e = _edges(8, [(0, 3), (3, 1), (1, 4), (4, 2), (2, 0), (5, 6), (6, 7), (7, 5)])
    cyc = _cycle(e, np.array([0, 1, 2, 3, 4]))
    assert cyc is not None and cyc[0] == 0 and sorted(cyc) == [0, 1, 2, 3, 4]
    assert cyc in ([0, 3, 1, 4, 2], [0, 2, 4, 1, 3])
    assert _cycle(e, np.array([5, 6, 7])) in ([5, 6, 7], [5, 7, 6])


def test_cycle_of_members_that_do_not_form_one_ring_is_none() -> None:
    """Two rings given as one component's members: the walk closes before visiting them all."""
    e = _edges(6, [(0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 3)])
    assert _cycle(e, np.arange(6)) is None


def test_given_poses_are_the_usable_frames_rows() -> None:
    """One pose per input scan, as ``Pose2D`` or as an (n, 3) array; the rows of the usable
    frames are returned, as float64; a wrong count is refused naming both counts."""
    poses = [Pose2D(float(i), 2.0 * i, 0.1 * i) for i in range(5)]
    got = _given_poses(poses, 5, [0, 2, 3])
    assert got.dtype == np.float64 and got.shape == (3, 3)
    np.testing.assert_array_equal(got, [[0.0, 0.0, 0.0], [2.0, 4.0, 0.2], [3.0, 6.0, 0.30000000000000004]])
    arr = np.array([[1, 2, 3], [4, 5, 6]])
    got = _given_poses(arr, 2, [1])
    assert got.dtype == np.float64 and got.tolist() == [[4.0, 5.0, 6.0]]
    with pytest.raises(SurveyError) as exc:
        _given_poses(poses[:4], 5, [0])
    assert str(exc.value) == "4 poses for 5 frames"


def _perimeter(w: float, h: float, step: float, x0: float = -1.23, y0: float = 0.57) -> np.ndarray:
    t = np.arange(0.0, 1.0, step)
    corners = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])
    return np.vstack([a + t[:, None] * (b - a) for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True)])


def _coverage_reference(p: np.ndarray) -> float:
    lo = p.min(axis=0)
    hi = p.max(axis=0)
    cells = {(int(np.floor((x - lo[0]) / 0.1)), int(np.floor((y - lo[1]) / 0.1))) for x, y in p}
    return min(1.0, len(cells) * 0.1 / (2.0 * float((hi - lo).sum())))


def test_coverage_is_the_share_of_the_bounding_perimeter_seen() -> None:
    """Distinct 10 cm cells × 0.1 m over the bounding box's perimeter (a set of cells, by
    hand), capped at 1: a whole rectangle's outline, three of its sides, one side and a bit;
    fewer than 10 points say nothing (0)."""
    full = _perimeter(4.0, 3.0, 0.002)
    three = full[: int(0.75 * len(full))]
    one = np.vstack([full[: int(0.25 * len(full))], [[-1.23, 0.9]]])
    for p in (full, three, one):
        assert coverage(p) == pytest.approx(_coverage_reference(p), abs=1e-12)
    assert 0.9 < coverage(full) <= 1.0 and 0.6 < coverage(three) < 0.9
    assert coverage(full[:9]) == 0.0 and coverage(full[:10]) > 0.0
    # A filled square (its inside seen too: 2.5 × its perimeter in cells) is capped at 1.
    g = np.arange(0.005, 1.0, 0.01)
    filled = np.array([[x, y] for x in g for y in g])
    assert _coverage_reference(filled) == 1.0 and coverage(filled) == 1.0
    # Dense points (over 20 000) are subsampled evenly: still the whole outline.
    dense = _perimeter(4.0, 3.0, 0.00002)
    assert len(dense) > 20_000
    assert coverage(dense) == pytest.approx(_coverage_reference(dense), abs=0.02)


def test_frame_direction_of_a_turned_room_corner() -> None:
    """Two perpendicular walls turned by 0.3 rad (and by 0.3 + π/2: the same modulo π/2): the
    frame's dominant direction is 0.3, every wall line agreeing."""
    t = np.linspace(0.0, 3.0, 300)
    for turn in (0.3, 0.3 + np.pi / 2):
        c, s = np.cos(turn), np.sin(turn)
        a = np.column_stack([3.0 + 0 * t, -1.5 + t])  # a wall along y at x = 3
        b = np.column_stack([3.0 - t[1:], 1.5 + 0 * t[1:]])  # then along x at y = 1.5
        xy = np.vstack([a, b]) @ np.array([[c, s], [-s, c]])
        direction, share = frame_direction(xy)
        assert direction == pytest.approx(0.3, abs=1e-3) and share > 0.95


def _longest_run_by_hand(v: list[float], gap: float) -> tuple[float, float] | None:
    """Every stretch of the sorted values tried: the widest one whose neighbours are at most
    ``gap`` apart, if it holds at least four values."""
    v = sorted(v)
    best: tuple[float, float] | None = None
    for i in range(len(v)):
        for j in range(i + 3, len(v)):
            if all(v[k + 1] - v[k] <= gap for k in range(i, j)) and (
                    best is None or v[j] - v[i] > best[1] - best[0]):
                best = (v[i], v[j])
    return best


def test_longest_run_against_every_stretch() -> None:
    """Four values already make a run (the fewest the function accepts); three do not; the
    widest run wins over a longer-counted but narrower one; values come in any order."""
    cases = [
        [0.0, 0.05, 0.1, 0.15],
        [0.0, 0.05, 0.1],
        [0.3, 0.0, 0.2, 0.1],
        [0.0, 0.01, 0.02, 0.03, 0.04, 0.5, 0.55, 0.6, 0.65, 0.7],
        [0.0, 0.05, 0.2, 0.25, 0.3],
    ]
    for v in cases:
        assert longest_run(np.array(v), 0.06) == _longest_run_by_hand(v, 0.06), v
    assert longest_run(np.array([0.0, 0.05, 0.1, 0.15]), 0.06) == (0.0, 0.15)


def test_standard_frame_without_two_wall_pairs_centres_the_points() -> None:
    """A single straight wall (y = 0.4, x from -1 to 3) has no walls along y: the standard
    frame then only moves the points' bounding box centre to the origin, keeping the wall
    horizontal, and finds no marker."""
    x = np.linspace(-1.0, 3.0, 400)
    pts = np.column_stack([x, np.full_like(x, 0.4)])
    std = standard_frame(pts)
    assert std.marker is None
    moved = transform_points(std.transform, pts)
    lo, hi = moved.min(axis=0), moved.max(axis=0)
    assert 0.5 * (lo + hi) == pytest.approx([0.0, 0.0], abs=1e-6)
    assert hi[1] - lo[1] == pytest.approx(0.0, abs=1e-6)
    assert hi[0] - lo[0] == pytest.approx(4.0, abs=1e-6)


def _frame(stamp_ms: int) -> Frame:
    one = np.zeros((1, 2))
    return Frame(one, np.zeros(1), np.ones(1, dtype=bool), stamp_ms, False, np.ones(1, dtype=bool))


def test_velocities_of_two_frames_are_their_difference_quotient() -> None:
    """Two frames 0.1 s apart, the second at the end of a 0.1 m arc turning by 0.02 rad from
    the first pose (heading 30°): both frames get the body twist of that constant-velocity
    arc, (1 m/s, 0, 0.2 rad/s) — the fewest frames that have a neighbour to differ from."""
    th = np.radians(30.0)
    p0 = np.array([1.0, 2.0, th])
    # An arc of length L turning by dth ends at chord 2 (L / dth) sin(dth / 2) along th + dth/2.
    L, dth = 0.1, 0.02
    chord = 2 * (L / dth) * np.sin(dth / 2)
    p1 = p0 + np.array([chord * np.cos(th + dth / 2), chord * np.sin(th + dth / 2), dth])
    tw = velocities([_frame(1000), _frame(1100)], np.vstack([p0, p1]))
    for k in (0, 1):
        assert tw[k] == pytest.approx([L / 0.1, 0.0, dth / 0.1], abs=1e-9)
    # One frame: nothing to differentiate.
    assert velocities([_frame(1000)], p0[None]).tolist() == [[0.0, 0.0, 0.0]]


def test_cluster_keeps_a_point_seen_in_enough_frames() -> None:
    """A lone point seen in one frame is a cluster when one frame suffices; three points
    within 1 cm seen in frames 0, 1 and 2 form one when three frames are asked for (their
    median is the centre), not when four are; two far-apart points are two clusters."""
    one = _cluster(np.array([[1.0, 2.0]]), np.array([0]), 0.05, 1)
    assert one.tolist() == [[1.0, 2.0]]
    tight = np.array([[1.0, 1.0], [1.004, 1.0], [1.0, 1.008]])
    frames = np.array([0, 1, 2])
    assert _cluster(tight, frames, 0.05, 3) == pytest.approx(np.array([[1.0, 1.0]]))
    assert _cluster(tight, frames, 0.05, 4).shape == (0, 2)
    two = _cluster(np.array([[0.0, 0.0], [5.0, 5.0]]), np.array([0, 1]), 0.05, 1)
    assert sorted(map(tuple, two.tolist())) == [(0.0, 0.0), (5.0, 5.0)]
    assert _cluster(np.zeros((0, 2)), np.zeros(0, dtype=np.int64), 0.05, 1).shape == (0, 2)


def test_coverage_of_more_than_20000_points_uses_20000_evenly_spread() -> None:
    """The progress coverage thins more than 20 000 points to 20 000 evenly spread along the
    list (its cost stays bounded however long the survey): of 20 001 points exactly one is left
    out, the one at index 19 999. Here that one is the only point inside three sides of a
    4 m x 3 m outline (20 000 points), so the coverage is the three sides' alone."""
    outline = _perimeter(4.0, 3.0, 1.0 / 6667)[:20_000]
    assert len(outline) == 20_000 and _coverage_reference(outline) < 0.8
    pts = np.insert(outline, 19_999, [[0.77, 2.07]], axis=0)
    assert coverage(pts) == pytest.approx(_coverage_reference(outline), abs=1e-12)
    assert _coverage_reference(pts) > _coverage_reference(outline) + 0.005  # the input tells them apart


def _ring_scan(n: int) -> Scan:
    """``n`` beams of a 1440-beam revolution (0.25° apart) inside a round room of 3 m."""
    return Scan(ranges=np.full(n, 3.0), angle_start=0.0, angle_step=2 * np.pi / 1440, stamp_ms=0)


def test_prepare_joins_the_ends_of_a_revolution_missing_at_most_one_beam() -> None:
    """A frame is circular (its last point followed by its first, for the filter and the corner
    detector) when its beams cover the revolution up to one missing beam — the rule the
    localizer applies to the same scans (``PaperLocalizer``), so the corner classifier is
    trained on the features it will see. 1440 and 1439 beams of 0.25° are circular; 1438 (a
    0.75° hole at the seam) and a 270° sector are not."""
    frames, used = prepare([_ring_scan(n) for n in (1440, 1439, 1438, 1080)])
    assert used == [0, 1, 2, 3]
    assert [f.circular for f in frames] == [True, True, False, False]


def _square_ring(x0: float, y0: float, w: float, h: float) -> np.ndarray:
    return np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])


def test_polygons_are_the_supported_rings_outer_first() -> None:
    """A 6 m x 4 m room with a 0.6 m pillar, their outlines sampled every 1 cm as the reference
    points, the pillar's corners listed first: two polygons, the room's (larger) first, each
    its four corners in ring order (docs/paper-method.md, phase 1.7: the walls, outer first).
    Catches a surveyed room that gets no walls, or a pillar taken for the outer wall."""
    from roompose.core.align.paper import sample_segments

    room = _square_ring(-1.0, -1.0, 6.0, 4.0)
    pillar = _square_ring(2.0, 0.5, 0.6, 0.6)
    segs = np.vstack([np.hstack([p, np.roll(p, -1, axis=0)]) for p in (room, pillar)])
    ref, _ = sample_segments(segs, 0.01)
    polys = polygons(np.vstack([pillar, room]), ref)
    assert len(polys) == 2
    for got, want in zip(polys, (room, pillar), strict=True):
        # The same ring, walked from any corner in either direction.
        k = [tuple(c) for c in want.tolist()].index(tuple(got[0].tolist()))
        rolled = np.roll(want, -k, axis=0)
        assert got.tolist() in (rolled.tolist(), np.roll(rolled[::-1], 1, axis=0).tolist())


@pytest.mark.parametrize(("x0", "y0", "w", "h", "turn"), [
    (-6.0, 0.0, 8.0, 4.0, 0.0),  # wider than deep, off to the left
    (5.0, 0.0, 4.0, 10.0, np.pi / 2),  # deeper than wide, off to the right
])
def test_standard_frame_without_marker_turns_the_long_side_along_x_wherever_the_room_lies(
        x0: float, y0: float, w: float, h: float, turn: float) -> None:
    """Without a marker the longer extent of the room runs along x (docs/paper-method.md):
    the rectangle's width and depth decide, not where it lies in the survey frame. Catches a
    reference room turned by 90° depending on where the survey happened to start."""
    pts = _perimeter(w, h, 0.002, x0, y0)
    std = standard_frame(pts)
    assert std.marker is None
    assert abs(float(std.transform[2])) == pytest.approx(turn, abs=1e-3)
    moved = transform_points(std.transform, pts)
    assert (moved.max(axis=0) - moved.min(axis=0)) == pytest.approx([max(w, h), min(w, h)], abs=0.01)


def _recessed_room(depth: float) -> np.ndarray:
    """The outline (every 1 cm) of a 6 m x 4 m room on y = 0 .. 4 with a 0.6 m wide recess
    ``depth`` deep behind the bottom wall, centred at x = 0."""
    from roompose.core.align.paper import sample_segments

    poly = np.array([[-3.0, 0.0], [-0.3, 0.0], [-0.3, -depth], [0.3, -depth], [0.3, 0.0],
                     [3.0, 0.0], [3.0, 4.0], [-3.0, 4.0]])
    pts, _ = sample_segments(np.hstack([poly, np.roll(poly, -1, axis=0)]), 0.01)
    return pts


def test_marker_recess_is_less_than_60cm_deep() -> None:
    """The marker recess is a run of returns 3–60 cm beyond the wall line (docs/paper-method.md,
    phase 1.5), 60 cm excluded: behind the bottom wall (y = 0) a recess 59 cm deep is the
    marker, in the middle of the bottom wall; one 60 cm deep (its back wall exactly 60 cm
    beyond the wall line) is not, and nothing else in the room is a marker."""
    walls = _Walls(-3.0, 3.0, 0.0, 4.0)
    found = _find_marker(_recessed_room(0.59), walls)
    assert found is not None
    assert found[0] == "bottom" and found[1] == pytest.approx(0.0, abs=1e-9) and found[2] == 0.0
    assert _find_marker(_recessed_room(0.6), walls) is None


def test_into_standard_frame_thins_the_points_to_200000_evenly() -> None:
    """Reference points beyond 200 000 (a long survey) are thinned to 200 000 evenly along the
    list: of 200 001 exactly the one at index 199 999 is left out, the rest are the points moved
    into the standard frame, as are the poses. Catches a long survey whose reference room keeps
    only a handful of its points (the localizer would have nothing to align to)."""
    outline = _perimeter(6.0, 4.0, 1.0 / 50_001, -1.0, 2.0)
    pts = np.column_stack([outline[:200_001], np.linspace(0.005, 0.02, 200_001)])
    assert len(pts) == 200_001
    est = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.5]])
    std, got, moved_est = _into_standard_frame(pts, est)
    keep = np.delete(pts, 199_999, axis=0)
    assert got.shape == (200_000, 3)
    np.testing.assert_array_equal(got[:, :2], transform_points(std.transform, keep[:, :2]))
    np.testing.assert_array_equal(got[:, 2], keep[:, 2])
    np.testing.assert_array_equal(moved_est, [compose(std.transform, p) for p in est])
