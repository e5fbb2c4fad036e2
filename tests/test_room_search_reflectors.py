"""``core.room_search`` against brute force, hand-built rooms, hand-computed reaches and
ground truth (issue 18).

Written against ``make mutate``'s mutants of ``core/room_search``. ``reflector_matches`` (the
symmetry breaker by the device's own reflectors) and the search after a gap (``sparse_fits``)
were reached by no test of the core suite; the ranking, tie and twin rules of ``pick``,
``break_tie``, ``rival`` and ``distinct`` only through whole localizer runs, where most of their
limits never land on their values. Fits are built as ``gn.FitResult`` records where only the
rule is under test (their counts, shares and poses chosen to sit on each limit), and come from
real scans (``tests.helpers.localize``, its own ray caster) of an L-shaped room, a hall with a
pillar every metre and a rectangle where the search itself is: its result is then held against
the simulated pose, and its arguments against the options' documented meaning.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from tests.helpers.localize import lshape, make_scan

from roompose.core.align import correlative, gn
from roompose.core.fields import build_field
from roompose.core.localizer_options import (
    FieldOptions,
    LocalizerOptions,
    SearchOptions,
    SensorOptions,
)
from roompose.core.prefilter import FilteredPoints
from roompose.core.room import Room, parse_room
from roompose.core.room_search import RoomSearch, SearchArea, box_around, position_std
from roompose.core.scanpoints import scan_to_points
from roompose.core.track_state import Track
from roompose.core.types import FloatArray, ReflectorObservation, Scan

LANDMARKS = [(2.0, 1.0), (8.0, 1.0), (8.0, 6.0)]


def _search(with_reflectors: bool = True) -> RoomSearch:
    lms = [{"id": f"R{i}", "kind": "reflector", "x": x, "y": y} for i, (x, y) in enumerate(LANDMARKS)]
    lms.append({"id": "M", "kind": "marker", "x": 1.0, "y": 6.0})  # not a reflector
    room = parse_room({"format": "roompose.room/1", "name": "hall",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]],
                       "landmarks": lms if with_reflectors else lms[-1:]})
    return RoomSearch(room, build_field(room), LocalizerOptions(), gn.FitOptions())


def _scan(obs: list[ReflectorObservation]) -> Scan:
    return Scan(np.full(10, 3.0), 0.0, 0.1, 0, reflectors=tuple(obs))


def test_reflector_matches_counts_observations_on_a_reflector() -> None:
    """Bugs caught: the observation mapped into the room with a wrong rotation or offset, the
    distance/bearing form's cos/sin swapped, an observation with neither form counted, markers
    taken for reflectors, the distance to the nearest landmark taken along one axis, ``<=``
    or another bound for the match radius (0.25 m), half a position (x without y, a distance
without a bearing) used. Reference: each observation mapped by
    hand and compared with every reflector."""
    rs = _search()
    radius = LocalizerOptions().search.reflector_match_m
    pose = np.array([3.0, 2.0, 0.7])
    c, s = math.cos(0.7), math.sin(0.7)

    def seen_at(x: float, y: float) -> tuple[float, float]:
        """The sensor-frame position of room point (x, y)."""
        dx, dy = x - 3.0, y - 2.0
        return c * dx + s * dy, -s * dx + c * dy

    obs = []
    # R1 seen exactly, R2 0.2 m off along the diagonal, R3 0.3 m off; the marker seen exactly.
    x1, y1 = seen_at(2.0, 1.0)
    obs.append(ReflectorObservation(x=x1, y=y1))
    x2, y2 = seen_at(8.0 + 0.2 / math.sqrt(2), 1.0 + 0.2 / math.sqrt(2))
    obs.append(ReflectorObservation(distance=math.hypot(x2, y2), bearing=math.atan2(y2, x2)))
    x3, y3 = seen_at(8.3, 6.0)
    obs.append(ReflectorObservation(x=x3, y=y3))
    xm, ym = seen_at(1.0, 6.0)
    obs.append(ReflectorObservation(x=xm, y=ym))
    obs.append(ReflectorObservation(quality=5))  # no position at all
    # Half a position is none: x without y (the polar form is used), a distance without bearing.
    obs.append(ReflectorObservation(x=x1, distance=math.hypot(x3, y3), bearing=math.atan2(y3, x3)))
    obs.append(ReflectorObservation(distance=math.hypot(x1, y1)))
    assert rs.reflector_matches(_scan(obs), pose) == 2
    # Brute force over the same observations.
    def count(pose_: np.ndarray) -> int:
        n = 0
        for o in obs:
            if o.x is not None and o.y is not None:
                ox, oy = o.x, o.y
            elif o.distance is not None and o.bearing is not None:
                ox, oy = o.distance * math.cos(o.bearing), o.distance * math.sin(o.bearing)
            else:
                continue
            cc, ss = math.cos(pose_[2]), math.sin(pose_[2])
            wx, wy = cc * ox - ss * oy + pose_[0], ss * ox + cc * oy + pose_[1]
            if min(math.hypot(wx - lx, wy - ly) for lx, ly in LANDMARKS) < radius:
                n += 1
        return n

    rng = np.random.default_rng(3)
    for _ in range(50):
        p = pose + rng.normal(0.0, [0.15, 0.15, 0.03])
        assert rs.reflector_matches(_scan(obs), p) == count(p)
    # Just inside and just outside the radius, along y alone.
    xi, yi = seen_at(2.0, 1.0 + 0.9 * radius)
    xo, yo = seen_at(2.0, 1.0 + 1.1 * radius)
    assert rs.reflector_matches(_scan([ReflectorObservation(x=xi, y=yi)]), pose) == 1
    assert rs.reflector_matches(_scan([ReflectorObservation(x=xo, y=yo)]), pose) == 0


def test_no_reflectors_or_no_observations_match_nothing() -> None:
    """Bugs caught: a room without reflector landmarks, or a scan without (usable) observations,
    reported as matching."""
    x, y = 1.0, 0.0
    assert _search(False).reflector_matches(_scan([ReflectorObservation(x=x, y=y)]), np.zeros(3)) == 0
    assert _search().reflector_matches(_scan([]), np.array([1.0, 1.0, 0.0])) == 0
    assert _search().reflector_matches(_scan([ReflectorObservation(size=1.0)]), np.array([1.0, 1.0, 0.0])) == 0


# --------------------------------------------------------------------------------------------
# The other rules of the search.

TRUTH = np.array([3.5, 6.5, 0.4])  # in the L's upper arm, 1 m from the nearest wall
#: Fit options other than the defaults, so that a fit made with the defaults instead shows.
FIT = gn.FitOptions(inlier=0.04, scale_final=0.05)


@pytest.fixture(scope="module")
def room() -> Room:
    return lshape()


@pytest.fixture(scope="module")
def search(room: Room) -> RoomSearch:
    return RoomSearch(room, build_field(room, res=0.02), LocalizerOptions(), FIT)


def _points(scan: Scan) -> FilteredPoints:
    sp = scan_to_points(scan)
    return FilteredPoints(sp.xy, sp.ranges, sp.times, sp.index, int(sp.index.shape[0]))


@pytest.fixture(scope="module")
def scan(room: Room) -> Scan:
    return make_scan(room, TRUTH, np.random.default_rng(21))


def _res(pose: tuple[float, float, float], n_matched: int, n_points: int = 1000,
         ratio: float | None = None, finite: bool = True) -> gn.FitResult:
    """A fit record: only what the rules read is meaningful."""
    z = np.zeros((3, 3))
    cov = np.eye(3) * 1e-4 if finite else np.full((3, 3), np.inf)
    return gn.FitResult(np.array(pose, dtype=np.float64), cov, z, z,
                        n_matched / n_points if ratio is None else ratio, n_points, n_matched,
                        0.01, 5, True, np.zeros(n_points, dtype=bool))


def _fit(pose: tuple[float, float, float], n_matched: int, **kw: object) -> tuple[gn.FitResult, FloatArray]:
    return _res(pose, n_matched, **kw), np.zeros(3)  # type: ignore[arg-type]


def _dth(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


# --------------------------------------------------------------------------------------------
# Small helpers and rules on their limits.


def test_box_and_position_std_by_hand() -> None:
    assert box_around(np.array([1.5, -2.0, 3.0]), 0.25) == (1.25, -2.25, 1.75, -1.75)
    # The larger of the two position variances (x here, then y), never the heading's.
    assert position_std(np.diag([0.25, 0.0625, 9.0])) == 0.5
    assert position_std(np.diag([0.0625, 0.25, 9.0])) == 0.5


def test_region_blocks_grow_past_sixty_degrees_only(search: RoomSearch) -> None:
    # 3 000 blocks per level up to ±60°, proportionally more beyond (FieldOptions).
    assert search.region_blocks(0.1) == 3000
    assert search.region_blocks(math.pi / 3) == 3000
    assert search.region_blocks(2 * math.pi / 3) == 6000
    assert search.region_blocks(math.pi) == 9000
    assert search.region_blocks(math.pi / 2) == 4500


def test_tie_points_are_six_or_five_percent(search: RoomSearch) -> None:
    assert search.tie_points(100) == 6
    assert search.tie_points(120) == 6
    assert search.tie_points(200) == pytest.approx(10.0, abs=1e-12)
    assert search.tie_points(1000) == pytest.approx(50.0, abs=1e-12)


def _exact_options(**search: float) -> LocalizerOptions:
    """Options whose distinctness limits are exact binary fractions, so a pose can sit on them."""
    return LocalizerOptions(search=SearchOptions(distinct_xy_m=0.25, distinct_theta=0.125, **search))


def test_distinct_is_strictly_beyond_either_limit(room: Room) -> None:
    rs = RoomSearch(room, build_field(room, res=0.05), _exact_options(), gn.FitOptions())
    a = np.array([1.0, 2.0, 0.5])
    assert not rs.distinct(a, np.array([1.25, 2.0, 0.5]))  # 0.25 m: on the limit
    assert not rs.distinct(a, np.array([1.0, 1.75, 0.5]))
    assert rs.distinct(a, np.array([1.0, 2.0 + 0.2509765625, 0.5]))
    assert rs.distinct(a, np.array([1.2509765625, 2.0, 0.5]))
    # 0.15 m along each axis: 0.21 m apart, not distinct; an axis alone would not be either.
    assert not rs.distinct(a, np.array([1.15, 2.15, 0.5]))
    assert rs.distinct(a, np.array([1.19, 2.19, 0.5]))  # 0.269 m
    assert not rs.distinct(a, np.array([1.0, 2.0, 0.625]))  # 0.125 rad: on the limit
    assert not rs.distinct(a, np.array([1.0, 2.0, 0.375]))
    assert rs.distinct(a, np.array([1.0, 2.0, 0.6259765625]))
    assert rs.distinct(a, np.array([1.0, 2.0, 0.3740234375]))
    # Headings compare across ±π.
    assert not rs.distinct(np.array([1.0, 2.0, math.pi - 0.05]), np.array([1.0, 2.0, -math.pi + 0.05]))
    assert rs.distinct(np.array([1.0, 2.0, math.pi - 0.1]), np.array([1.0, 2.0, -math.pi + 0.1]))


def test_rival_within_eight_percent_or_six_points(room: Room) -> None:
    rs = RoomSearch(room, build_field(room, res=0.05), _exact_options(), gn.FitOptions())
    best = _res((1.0, 1.0, 0.0), 90, n_points=100)  # tol = max(6, 8 % of 100) = 8
    far = (4.0, 1.0, 0.0)
    assert rs.rival(best, [_res(far, 82, n_points=100)]) is not None
    assert rs.rival(best, [_res(far, 81, n_points=100)]) is None
    small = _res((1.0, 1.0, 0.0), 40, n_points=50)  # tol = max(6, 4) = 6
    assert rs.rival(small, [_res(far, 34, n_points=50)]) is not None
    assert rs.rival(small, [_res(far, 33, n_points=50)]) is None
    # The same pose again is no rival however well it fits; the first distinct one is returned.
    same = _res((1.125, 1.0, 0.0625), 95, n_points=100)
    r1, r2 = _res(far, 85, n_points=100), _res((1.0, 5.0, 0.0), 89, n_points=100)
    assert rs.rival(best, [same]) is None
    assert rs.rival(best, [same, r1, r2]) is r1
    assert rs.rival(best, []) is None


# --------------------------------------------------------------------------------------------
# pick and break_tie: the records' shares, counts and poses chosen on each limit.


def test_pick_takes_the_best_share_that_is_finite_and_enough(search: RoomSearch, scan: Scan) -> None:
    pts = np.zeros((0, 2))
    assert search.symmetries == []  # the L has no turn onto itself: no twins are added
    assert search.pick([], pts, scan, None) is None
    # reloc_min_matched = 0.55: on the limit is enough, below it is not; an infinite covariance
    # is no fit however many points it matches.
    low = _fit((1.0, 1.0, 0.0), 549, ratio=0.549)
    inf = _fit((5.0, 1.0, 0.0), 990, finite=False)
    assert search.pick([low, inf], pts, scan, None) is None
    edge = _fit((3.0, 3.0, 0.0), 550, ratio=0.55)
    got = search.pick([low, edge, inf], pts, scan, None)
    assert got is not None
    assert got[0] is edge and got[1] is False
    # The best share wins, wherever it is in the list (its twist comes along).
    a, b, c = _fit((1.0, 1.0, 0.0), 700), _fit((1.05, 1.0, 0.0), 900), _fit((1.1, 1.0, 0.0), 800)
    got = search.pick([a, b, c], pts, scan, None)
    assert got is not None and got[0] is b and got[1] is False


def test_pick_ambiguity_margin_is_six_points_or_four_per_mille(search: RoomSearch, scan: Scan) -> None:
    pts = np.zeros((0, 2))
    far = (8.0, 2.0, 0.0)
    # 1000 points: the margin is max(6, 4) = 6 points, strictly within.
    best = _fit((3.0, 3.0, 0.0), 900)
    assert search.pick([best, _fit(far, 895)], pts, scan, None) == (best, True)
    assert search.pick([best, _fit(far, 894)], pts, scan, None) == (best, False)
    # 3000 points: 12 points.
    best3 = _fit((3.0, 3.0, 0.0), 2700, n_points=3000)
    assert search.pick([best3, _fit(far, 2689, n_points=3000)], pts, scan, None) == (best3, True)
    assert search.pick([best3, _fit(far, 2688, n_points=3000)], pts, scan, None) == (best3, False)
    # As good but the same pose (within 0.3 m and 5°): no twin.
    assert search.pick([best, _fit((3.2, 3.0, 0.05), 900)], pts, scan, None) == (best, False)


def test_break_tie_by_the_prior_nearer_than_half_the_other(search: RoomSearch) -> None:
    pts = np.zeros((0, 2))
    plain = Scan(np.full(10, 3.0), 0.0, 0.1, 0)
    a, b = _fit((3.0, 3.0, 0.0), 900), _fit((9.0, 2.0, 0.0), 898)
    # No prior and no reflectors: ambiguous, the best share reported.
    assert search.pick([b, a], pts, plain, None) == (a, True)
    # The prior picks the twin nearer than half the other's distance.
    assert search.pick([a, b], pts, plain, np.array([8.0, 2.0, 0.0])) == (b, False)
    assert search.pick([a, b], pts, plain, np.array([3.5, 3.0, 0.0])) == (a, False)
    assert search.pick([a, b], pts, plain, np.array([6.0, 2.0, 0.0])) == (a, True)  # 3.16 m, 3 m
    # Exactly half is no side: c at 1 m, d at 2 m (on one line, heading 0).
    c, d = _fit((2.0, 7.0, 0.0), 900), _fit((5.0, 7.0, 0.0), 899)
    assert search.pick([c, d], pts, plain, np.array([3.0, 7.0, 0.0])) == (c, True)
    assert search.pick([c, d], pts, plain, np.array([2.96875, 7.0, 0.0])) == (c, False)
    assert search.pick([c, d], pts, plain, np.array([4.03125, 7.0, 0.0])) == (d, False)
    # A heading difference counts 2 m per rad: f sits on the prior's spot turned by it, e 2 m off.
    e = _fit((2.0, 6.0, 0.0), 900)
    near = np.array([2.0, 8.0, 0.0])
    f1 = _fit((2.0, 8.0, 0.4375), 899)  # 0.875 < 0.5 x 2
    assert search.pick([e, f1], pts, plain, near) == (f1, False)
    f2 = _fit((2.0, 8.0, 0.5625), 899)  # 1.125: no side
    assert search.pick([e, f2], pts, plain, near) == (e, True)
    f3 = _fit((2.0, 8.0, 2 * math.pi - 0.4375), 899)  # the same turn the other way round
    assert search.pick([e, f3], pts, plain, near) == (f3, False)
    # The heading difference, not the sum: prior and f2 both turned by 0.5 rad.
    turned = np.array([2.0, 8.0, 0.5])
    e2 = _fit((2.0, 6.0, 0.5), 900)
    f4 = _fit((2.0, 8.0, 0.5 + 0.4375), 899)
    assert search.pick([e2, f4], pts, plain, turned) == (f4, False)


def _reflector_search() -> RoomSearch:
    # Reflectors off the hall's half-turn symmetry: they tell the twins apart.
    lms = [{"id": "R1", "kind": "reflector", "x": 8.0, "y": 6.0},
           {"id": "R2", "kind": "reflector", "x": 1.0, "y": 6.0}]
    room = parse_room({"format": "roompose.room/1", "name": "hall",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]], "landmarks": lms})
    return RoomSearch(room, build_field(room, res=0.05), LocalizerOptions(), FIT)


def _seen(*xy: tuple[float, float]) -> Scan:
    return Scan(np.full(10, 3.0), 0.0, 0.1, 0, reflectors=tuple(ReflectorObservation(x=x, y=y) for x, y in xy))


def test_break_tie_by_the_one_pose_the_reflectors_confirm() -> None:
    rs = _reflector_search()
    a = _fit((5.0, 3.5, 0.0), 900)
    b = _fit((5.0, 3.5, math.pi), 899)  # a's twin by the hall's half turn
    c = _fit((3.0, 2.0, 0.0), 898)
    # Mapped by hand: (3, 2.5) is R1 from a and nothing from b or c; (4, -2.5) is R2 from b
    # only; (-4, 2.5) is R2 from a only.
    assert rs.break_tie([b, a, c], _seen((3.0, 2.5)), None, b) == (a, False)
    # a and b confirmed by one each: no side, and no prior: ambiguous.
    assert rs.break_tie([b, a, c], _seen((3.0, 2.5), (4.0, -2.5)), None, b) == (b, True)
    # a by two, b by one: a, although the prior sits on b.
    at_b = np.array([5.0, 3.5, math.pi])
    assert rs.break_tie([b, a, c], _seen((3.0, 2.5), (4.0, -2.5), (-4.0, 2.5)), at_b, b) == (a, False)
    # No reflector matches: the prior decides; without one, ambiguous.
    none = _seen((0.5, 0.5))
    assert rs.break_tie([a, b, c], none, np.array([3.0, 2.0, 0.0]), a) == (c, False)
    assert rs.break_tie([a, b, c], none, None, a) == (a, True)


# --------------------------------------------------------------------------------------------
# The search after a gap, on a real scan of the L: its reach computed by hand from the options'
# documented meaning, its best fit held against the simulated pose.


def _reference(rs: RoomSearch, fp: FilteredPoints, p: FloatArray, rivals: tuple[FloatArray, ...],
               region: tuple[float, float, float, float] | None, hw: float, blocks: int,
               limit: float | None) -> list[tuple[float, gn.FitResult]]:
    """The search after a gap spelled out: the candidates of one correlative search of the
    reach (250 points, blocks kept down to 0.85 of the best, 10 candidates) and the last
    frame's rivals, each fitted from a 0.3 m start scale; fits beyond ``limit`` or without a
    finite covariance dropped; ranked by matched share less 0.005 per m and 0.01 per rad from
    the last pose."""
    assert rs.grids is not None
    cands = correlative.search(rs.grids, fp.xy, region=region, theta_center=float(p[2]),
                               theta_halfwidth=hw, n_points=250, keep=0.85, max_candidates=10,
                               max_blocks=blocks)
    out = []
    for start in [c.pose for c in cands] + list(rivals):
        res = gn.fit(rs.field, fp.xy, start, FIT, scale_start=0.3, ranges=fp.ranges)
        d = math.hypot(*(res.pose[:2] - p[:2]))
        if limit is not None and d > limit:
            continue
        if not np.all(np.isfinite(res.covariance)):
            continue
        out.append((res.matched_ratio - 0.005 * d - 0.01 * _dth(float(res.pose[2]), float(p[2])), res))
    return sorted(out, key=lambda sr: -sr[0])


def _same(got: list[tuple[float, gn.FitResult]], want: list[tuple[float, gn.FitResult]]) -> None:
    assert len(got) == len(want)
    for (sg, rg), (sw, rw) in zip(got, want, strict=True):
        assert sg == pytest.approx(sw, abs=1e-12)
        assert np.array_equal(rg.pose, rw.pose)
        assert rg.n_matched == rw.n_matched


def _pillar_hall() -> Room:
    """A 40 m x 3 m hall with a 0.2 m pillar every metre along one side: seen to 4 m, every
    bay looks like the next, so a search finds one candidate per bay and only the distance
    from the last pose ranks them (the near-tie rule)."""
    walls = [[[-20, -1.5], [20, -1.5], [20, 1.5], [-20, 1.5]]]
    walls += [[[k - 0.1, 0.6], [k + 0.1, 0.6], [k + 0.1, 0.8], [k - 0.1, 0.8]] for k in range(-18, 19)]
    return parse_room({"format": "roompose.room/1", "name": "pillars", "walls": walls})


HALL_TRUTH = np.array([0.5, -0.3, 0.05])


@pytest.fixture(scope="module")
def hall_scan() -> tuple[Room, Scan, FilteredPoints]:
    room = _pillar_hall()
    scan = make_scan(room, HALL_TRUTH, np.random.default_rng(21))
    sp = scan_to_points(scan)
    near = sp.ranges < 4.0
    return room, scan, FilteredPoints(sp.xy[near], sp.ranges[near], sp.times[near], sp.index[near],
                                      int(near.sum()))


@pytest.fixture(scope="module")
def hall(hall_scan: tuple[Room, Scan, FilteredPoints]) -> tuple[RoomSearch, FilteredPoints]:
    room, _, fp = hall_scan
    return RoomSearch(room, build_field(room, res=0.02), LocalizerOptions(), FIT), fp


def _bays(got: list[tuple[float, gn.FitResult]]) -> list[float]:
    """The x of each fit, rounded to the pillar bays' centres."""
    return [round(float(f.pose[0]) - 0.5) + 0.5 for _, f in got]


def test_search_after_a_gap_covers_the_reach_of_its_time(hall: tuple[RoomSearch, FilteredPoints]) -> None:
    """Bugs caught: the reach (0.3 m + 0.6 m/s × dt, ±0.3 rad + 0.6 rad/s × dt) computed with
    another term, the last pose's spread added when the track is not doubtful, the region or
    heading range not handed to the search, another point count, keep share or candidate count,
    the block count of ±180° used for a narrower range, fits beyond the reach + 0.5 m kept, the
    ranking's distance and heading terms, the order."""
    rs, fp = hall
    # The last pose 0.3 m and 0.1 rad from the truth; a loose covariance that, the track not
    # being doubtful, must not widen anything.
    p = HALL_TRUTH + np.array([0.3, -0.1, -0.1])
    tr = Track(p.copy(), np.diag([0.01, 0.04, 0.01]), 0)
    for dt, bays in ((1.0, [0.5, 1.5]), (3.0, [0.5, 1.5, -0.5, 2.5, -1.5])):
        got = rs.sparse_fits(fp, tr, dt)
        r = 0.3 + 0.6 * dt
        hw = 0.3 + 0.6 * dt
        _same(got, _reference(rs, fp, p, (), box_around(p, r), hw, rs.region_blocks(hw), r + 0.5))
        # The bays within reach, the truth's first, then by distance from the last pose.
        assert _bays(got) == bays
        best = got[0][1]
        assert math.hypot(*(best.pose[:2] - HALL_TRUTH[:2])) < 0.01  # the simulated pose
        assert _dth(float(best.pose[2]), float(HALL_TRUTH[2])) < math.radians(0.2)
        assert all(abs(f.pose[1] - HALL_TRUTH[1]) < 0.01 for _, f in got)
        assert all(got[i][0] > got[i + 1][0] for i in range(len(got) - 1))
    assert rs.region_blocks(0.3 + 0.6 * 3.0) == 6016  # 2.1 rad: past ±60°


def test_search_after_a_gap_widens_by_a_doubtful_pose_and_follows_its_rivals(
        hall: tuple[RoomSearch, FilteredPoints]) -> None:
    """Bugs caught: the doubtful track's 3 σ (position: the larger of x and y; heading) not
    added, or added as variance; the rivals not fitted, or the ones after a dropped fit
    skipped; a whole-room search (reach beyond the 10 m hint radius) limited to a box, to the
    last heading ± its reach, to the region's block count, or its far fits dropped; a fit that
    failed (infinite covariance) kept."""
    rs, fp = hall
    p = HALL_TRUTH + np.array([0.3, -0.1, -0.1])
    # σ 0.2 m (from y, the larger) and 0.1 rad: the reach grows by 0.6 m and 0.3 rad.
    cov = np.diag([0.01, 0.04, 0.01])
    rival = np.array([-10.0, 0.0, 0.0])  # ten bays away
    lost = np.array([60.0, 60.0, 0.0])  # far outside the room: its fit fails
    next_bay = HALL_TRUTH + np.array([1.03, 0.02, 0.01])  # within reach: its fit is kept
    rivals = (lost, rival, next_bay)
    tr = Track(p.copy(), cov, 0, rivals=rivals, doubtful=True)
    got = rs.sparse_fits(fp, tr, 1.0)
    r = 0.3 + 0.6 * 1.0 + 3 * 0.2
    hw = 0.3 + 0.6 * 1.0 + 3 * 0.1
    assert rs.region_blocks(hw) == 3438  # 1.2 rad over the 60° of 3 000 blocks
    _same(got, _reference(rs, fp, p, rivals, box_around(p, r), hw, 3438, r + 0.5))
    # 1.5 m of reach: four bays, not two; the next bay twice (its candidate and the rival).
    assert _bays(got) == [0.5, 1.5, 1.5, -0.5, 2.5]
    # Twenty seconds: 0.3 + 12 m is cut to the 10 m hint radius, the 0.6 m of doubt take it
    # beyond: the whole room, every heading, the global block count, nothing dropped for its
    # distance (the rival's fit is back), the failed fit still dropped.
    got_far = rs.sparse_fits(fp, tr, 20.0)
    _same(got_far, _reference(rs, fp, p, rivals, None, math.pi, 3000, None))
    assert -9.5 in _bays(got_far)
    assert all(np.all(np.isfinite(f.covariance)) for _, f in got_far)
    # Not doubtful, the same twenty seconds stay within the 10 m hint radius: a box, and the
    # rival's fit, 10.3 m away, is kept (within the reach's 0.5 m slack).
    plain = Track(p.copy(), cov, 0, rivals=rivals, doubtful=False)
    got_box = rs.sparse_fits(fp, plain, 20.0)
    _same(got_box, _reference(rs, fp, p, rivals, box_around(p, 10.0), math.pi, 9000, 10.5))
    assert -9.5 in _bays(got_box)
    # One second, but a position σ of 3.5 m: 0.9 + 10.5 m is beyond the hint radius, so the
    # whole room at every heading, although the heading reach is only 1.2 rad.
    vague = Track(p.copy(), np.diag([12.25, 1.0, 0.01]), 0, doubtful=True)
    _same(rs.sparse_fits(fp, vague, 1.0), _reference(rs, fp, p, (), None, math.pi, 3000, None))


def test_search_after_a_gap_reaches_the_heading_of_its_time_and_doubt(
        hall_scan: tuple[Room, Scan, FilteredPoints], hall: tuple[RoomSearch, FilteredPoints]) -> None:
    """Bugs caught: the heading reach's doubt term subtracted, always or never added, or 1 rad
    without doubt; the distance in heading taken without wrapping by a full turn. The truth is
    1 rad from the last heading: outside the 0.9 rad of a plain second, inside the 1.2 rad of
    a doubtful one."""
    rs = hall[0]
    room = hall_scan[0]
    truth = np.array([0.5, -0.3, math.pi - 0.02])  # across ±π from the last heading below
    sp = scan_to_points(make_scan(room, truth, np.random.default_rng(25)))
    near = sp.ranges < 4.0
    fp = FilteredPoints(sp.xy[near], sp.ranges[near], sp.times[near], sp.index[near], int(near.sum()))
    p = truth + np.array([0.3, -0.1, 1.0 - 2 * math.pi])
    cov = np.diag([0.01, 0.04, 0.01])
    doubt = rs.sparse_fits(fp, Track(p.copy(), cov, 0, doubtful=True), 1.0)
    _same(doubt, _reference(rs, fp, p, (), box_around(p, 1.5), 1.2, 3438, 2.0))
    assert math.hypot(*(doubt[0][1].pose[:2] - truth[:2])) < 0.01
    assert _dth(float(doubt[0][1].pose[2]), float(truth[2])) < math.radians(0.2)
    sure = rs.sparse_fits(fp, Track(p.copy(), cov, 0), 1.0)
    _same(sure, _reference(rs, fp, p, (), box_around(p, 0.9), 0.9, 3000, 1.4))
    # 0.45 rad across ±π: ranked by the wrapped 0.45 rad, not the raw 5.8 rad.
    p2 = truth + np.array([0.3, -0.1, 0.45 - 2 * math.pi])
    close = rs.sparse_fits(fp, Track(p2.copy(), cov, 0), 1.0)
    _same(close, _reference(rs, fp, p2, (), box_around(p2, 0.9), 0.9, 3000, 1.4))
    assert close[0][0] == pytest.approx(close[0][1].matched_ratio - 0.005 * math.hypot(
        *(close[0][1].pose[:2] - p2[:2])) - 0.01 * _dth(float(close[0][1].pose[2]), float(p2[2])), abs=1e-12)
    assert 0.4 < _dth(float(close[0][1].pose[2]), float(p2[2])) < 0.5


# --------------------------------------------------------------------------------------------
# refine, run, search_area and the construction, on real scans.


def _refit(rs: RoomSearch, fp: FilteredPoints, init: FloatArray, scale: float,
           prior: tuple[FloatArray, FloatArray] | None) -> tuple[gn.FitResult, FloatArray, FloatArray]:
    """The joint pose+twist fit, and its pose refitted from the final scale (5 cm in ``FIT``)."""
    res, tw, _ = gn.fit_with_twist(rs.field, fp.xy, fp.times, init, None, FIT, scale, prior=prior)
    again = gn.fit(rs.field, fp.xy, res.pose, FIT, scale_start=0.05, ranges=fp.ranges, prior=prior)
    return res, tw, again.pose


def test_refine_keeps_a_twist_only_when_the_scan_shows_one(room: Room, search: RoomSearch) -> None:
    """Bugs caught: the twist kept for a standing scan (or dropped for a moving one), the
    standing scan's refit from another scale or without the prior, the joint fit without its
    start scale or prior, the plain fit used with de-skew on. Oracle: the simulated pose and
    body twist."""
    init = TRUTH + np.array([0.05, -0.05, 0.02])
    prior = (TRUTH + np.array([0.002, 0.0, 0.0]), np.diag([1e4, 1e4, 1e5]))
    moving = np.array([1.0, 0.2, 0.6])  # m/s, m/s, rad/s during the scan
    scan = make_scan(room, TRUTH, np.random.default_rng(22), twist=moving)
    fp = _points(scan)
    res, tw = search.refine(scan, fp, init, 0.1, prior)
    joint, jtw, _ = _refit(search, fp, init, 0.1, prior)
    assert np.array_equal(res.pose, joint.pose) and np.array_equal(tw, jtw)
    assert np.all(np.abs(tw - moving) < [0.02, 0.02, 0.01])  # measured: 0.009, 0.001, 0.004
    assert math.hypot(*(res.pose[:2] - TRUTH[:2])) < 0.005
    # Standing: the joint fit's twist is noise (χ² 0.5 of 25); the pose is refitted without it.
    still = make_scan(room, TRUTH, np.random.default_rng(23))
    fp = _points(still)
    res, tw = search.refine(still, fp, init, 0.1, prior)
    _, _, pose = _refit(search, fp, init, 0.1, prior)
    assert np.array_equal(tw, np.zeros(3))
    assert np.array_equal(res.pose, pose)
    assert math.hypot(*(res.pose[:2] - TRUTH[:2])) < 0.005
    # 5 cm/s and 0.02 rad/s: χ² 38, shown by the scan, kept.
    slow = make_scan(room, TRUTH, np.random.default_rng(21), twist=np.array([0.05, 0.0, 0.02]))
    fp = _points(slow)
    _, tw = search.refine(slow, fp, init, 0.1, None)
    assert tw[0] == pytest.approx(0.05, abs=0.02) and tw[2] == pytest.approx(0.02, abs=0.01)


def test_refine_without_deskew_or_scan_time_is_one_plain_fit(room: Room) -> None:
    field = build_field(room, res=0.02)
    init = TRUTH + np.array([0.05, -0.05, 0.02])
    prior = (TRUTH + np.array([0.002, 0.0, 0.0]), np.diag([1e4, 1e4, 1e5]))
    scan = make_scan(room, TRUTH, np.random.default_rng(22), twist=np.array([1.0, 0.2, 0.6]))
    fp = _points(scan)
    plain = gn.fit(field, fp.xy, init, FIT, scale_start=0.1, ranges=fp.ranges, prior=prior)
    off = RoomSearch(room, field, LocalizerOptions(sensor=SensorOptions(deskew=False)), FIT)
    res, tw = off.refine(scan, fp, init, 0.1, prior)
    assert np.array_equal(tw, np.zeros(3)) and np.array_equal(res.pose, plain.pose)
    # A scan whose beams all share its stamp (time increment 0) has no motion to fit.
    on = RoomSearch(room, field, LocalizerOptions(), FIT)
    flat = Scan(scan.ranges, scan.angle_start, scan.angle_step, 0, time_increment=0.0)
    assert flat.duration() == 0.0
    res, tw = on.refine(flat, fp, init, 0.1, prior)
    assert np.array_equal(tw, np.zeros(3)) and np.array_equal(res.pose, plain.pose)


def _rectangle() -> Room:
    return parse_room({"format": "roompose.room/1", "name": "hall",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]]})


RECT_TRUTH = np.array([3.0, 2.0, 0.3])


@pytest.fixture(scope="module")
def rect() -> tuple[RoomSearch, Scan, FilteredPoints]:
    room = _rectangle()
    rs = RoomSearch(room, build_field(room, res=0.05), LocalizerOptions(), FIT)
    scan = make_scan(room, RECT_TRUTH, np.random.default_rng(24))
    return rs, scan, _points(scan)


def test_run_stops_at_the_first_unambiguous_search(search: RoomSearch, scan: Scan) -> None:
    """Bugs caught: a search run although a given fit is already unambiguous, the next search
    skipped after one that found nothing, the searches' fits not added. Oracle: the simulated
    pose; the number of fits added says how many searches ran."""
    fp = _points(scan)
    given = search.refine(scan, fp, TRUTH + np.array([0.02, 0.0, 0.0]), 0.1, None)
    fits = [given]
    best = search.run(scan, fp, fits, [SearchArea(), SearchArea()], None, None)
    assert best is not None and best[0] is given and best[1] is False
    assert len(fits) == 1
    # A region off the room finds nothing: the whole room is searched next, and only once.
    fits = []
    best = search.run(scan, fp, fits, [SearchArea((30.0, 30.0, 31.0, 31.0)), SearchArea(), SearchArea()],
                      None, None)
    assert best is not None and best[1] is False
    assert math.hypot(*(best[0][0].pose[:2] - TRUTH[:2])) < 0.005
    one = len(fits)
    assert 1 <= one <= 3
    fits2: list[tuple[gn.FitResult, FloatArray]] = []
    search.search_area(scan, fp, fits2, SearchArea(), None)
    assert len(fits2) == one
    assert search.run(scan, fp, [], [], None, None) is None


def test_run_reports_an_ambiguity_found_near_a_hint_as_it_is(
        rect: tuple[RoomSearch, Scan, FilteredPoints]) -> None:
    """Bugs caught: the whole room searched after a region already found the twins (or not
    searched after a whole-room search did, before a region's); the symmetric room's twin not
    added. Oracle: the hall's half turn about its centre (5, 3.5)."""
    rs, scan, fp = rect
    assert len(rs.symmetries) == 1
    twin = np.array([10.0 - RECT_TRUTH[0], 7.0 - RECT_TRUTH[1], RECT_TRUTH[2] - math.pi])
    assert np.allclose(rs.symmetries[0], [10.0, 7.0, math.pi])
    box = SearchArea(box_around(RECT_TRUTH, 1.0), float(RECT_TRUTH[2]), 0.3)
    fits: list[tuple[gn.FitResult, FloatArray]] = []
    best = rs.run(scan, fp, fits, [box, SearchArea()], None, None)
    assert best is not None and best[1] is True
    in_box = len(fits)
    assert in_box >= 1
    assert math.hypot(*(best[0][0].pose[:2] - RECT_TRUTH[:2])) < 0.005
    # Whole room first: ambiguous, so the region is searched after it.
    fits = []
    best = rs.run(scan, fp, fits, [SearchArea(), box], None, None)
    assert best is not None and best[1] is True
    whole: list[tuple[gn.FitResult, FloatArray]] = []
    rs.search_area(scan, fp, whole, SearchArea(), None)
    assert len(fits) == len(whole) + in_box
    # The prior picks the twin it is near: the twin, not the truth.
    got = rs.pick(fits, fp.xy, scan, twin)
    assert got is not None and got[1] is False
    assert math.hypot(*(got[0][0].pose[:2] - twin[:2])) < 0.01
    assert _dth(float(got[0][0].pose[2]), float(twin[2])) < math.radians(0.5)


def _area_reference(rs: RoomSearch, scan: Scan, fp: FilteredPoints, area: SearchArea, blocks: int,
                    candidates: int, prior: tuple[FloatArray, FloatArray] | None, refined: int = 3,
                    ) -> list[tuple[gn.FitResult, FloatArray]]:
    """One search of ``area`` spelled out: 100 points scored, ``blocks`` per level,
    ``candidates`` candidates, each fitted from a 0.3 m start scale; the ``refined`` matching
    most refined from 0.1 m."""
    assert rs.grids is not None
    cands = correlative.search(rs.grids, fp.xy, region=area.region, theta_center=area.theta_center,
                               theta_halfwidth=area.theta_halfwidth, n_points=100, max_blocks=blocks,
                               max_candidates=candidates)
    quick = [gn.fit(rs.field, fp.xy, c.pose, FIT, scale_start=0.3, ranges=fp.ranges, prior=prior)
             for c in cands]
    quick.sort(key=lambda f: -f.n_matched)
    return [rs.refine(scan, fp, q.pose, 0.1, prior) for q in quick[:refined]]


def _same_fits(got: list[tuple[gn.FitResult, FloatArray]], want: list[tuple[gn.FitResult, FloatArray]]) -> None:
    assert len(got) == len(want)
    for (rg, tg), (rw, tw) in zip(got, want, strict=True):
        assert np.array_equal(rg.pose, rw.pose) and np.array_equal(tg, tw)


def test_a_big_room_searches_farther_with_more_blocks_and_candidates(
        hall_scan: tuple[Room, Scan, FilteredPoints], hall: tuple[RoomSearch, FilteredPoints]) -> None:
    """Bugs caught: the big-room limit (the bounds' area beyond ``big_room_m2``) taken at or
    below its value, the big room's 70 m range, 30 000 blocks or 16 candidates not used (or
    used in an ordinary room), a region up to 1 000 m² searched with the big block count, the
    area's heading range not handed on, the candidates' fits without their options, start
    scale or prior, ranked the other way, or another number of them refined. The hall's
    bounds are 40 m x 3 m = 120 m²; the whole scan sees its end walls, so only the true bay
    matches every point."""
    room, scan, _ = hall_scan
    fp = _points(scan)
    field = hall[0].field
    big = RoomSearch(room, field, LocalizerOptions(grid=FieldOptions(big_room_m2=119.5)), FIT)
    on_limit = RoomSearch(room, field, LocalizerOptions(grid=FieldOptions(big_room_m2=120.0)), FIT)
    assert big.grids is not None and on_limit.grids is not None
    assert (big.grids.max_range, on_limit.grids.max_range) == (70.0, 30.0)
    prior = (HALL_TRUTH + np.array([0.004, 0.0, 0.0]), np.diag([1e2, 1e4, 1e4]))
    whole = SearchArea()
    for rs, blocks, cands in ((big, 30000, 16), (on_limit, 3000, 4)):
        got: list[tuple[gn.FitResult, FloatArray]] = []
        rs.search_area(scan, fp, got, whole, prior)
        _same_fits(got, _area_reference(rs, scan, fp, whole, blocks, cands, prior))
        assert len(got) == 3
        # The fit matching most is refined: the simulated pose.
        assert min(math.hypot(*(f.pose[:2] - HALL_TRUTH[:2])) for f, _ in got) < 0.005
    # Every candidate refined: as many fits as the search returns candidates, within the
    # area's heading range.
    # (Refined as plain fits: without de-skew the joint fit is not run, which keeps this quick.)
    every = LocalizerOptions(sensor=SensorOptions(deskew=False), search=SearchOptions(refine_best=40))
    narrow = SearchArea((-3.0, -1.0, 3.0, 1.0), 0.1, 0.2)
    for grid, cands in ((FieldOptions(big_room_m2=119.5), 16), (FieldOptions(), 4)):
        rs = RoomSearch(room, field, dataclasses.replace(every, grid=grid), FIT)
        for area in (whole, narrow):
            got = []
            rs.search_area(scan, fp, got, area, None)
            want = _area_reference(rs, scan, fp, area, 3000 if area is narrow or cands == 4 else 30000,
                                   cands, None, refined=40)
            _same_fits(got, want)
            # The narrow area holds six bays (x from -3 m to 3 m).
            assert len(got) == (cands if area is whole else min(cands, 6))
    # In the big room a region of exactly 1 000 m² is small: the ordinary block count; a larger
    # one is not (40 m x 25 m and 40 m x 25.125 m, both cut to the hall).
    # The scan seen to 4 m only (every bay alike): there the block count changes the candidates.
    big_every = RoomSearch(room, field, dataclasses.replace(every, grid=FieldOptions(big_room_m2=119.5)), FIT)
    near = hall[1]
    for region, blocks in (((-20.0, -12.5, 20.0, 12.5), 3000), ((-20.0, -12.5, 20.0, 12.625), 30000),
                           (None, 30000)):
        area = SearchArea(region)
        got = []
        big_every.search_area(scan, near, got, area, None)
        _same_fits(got, _area_reference(big_every, scan, near, area, blocks, 16, None, refined=40))
    # Fits already there are kept; the new ones are appended.
    first = _fit((0.0, 0.0, 0.0), 10)
    kept = [first]
    on_limit.search_area(scan, fp, kept, whole, None)
    assert kept[0] is first and len(kept) == 4


def test_pick_adds_a_symmetric_rooms_twin_once_and_fits_it(
        rect: tuple[RoomSearch, Scan, FilteredPoints]) -> None:
    """Bugs caught: the half turn's twin added again when a fit already stands there, or not
    fitted with the search's options from their final scale; a run's searches and picks
    without the prior or the hint it was given. Oracles: the hall's half turn about its centre
    (5, 3.5) and the simulated pose."""
    rs = _reflector_search()
    assert len(rs.symmetries) == 1  # the reflectors off the symmetry do not break the walls'
    pts = np.zeros((0, 2))
    a = _fit((5.0, 3.5, 0.0), 900)
    b = _fit((5.0, 3.5, math.pi), 900)  # a's twin, already fitted
    # (4, -2.5) is R2 from b only: b, unambiguous, as long as the twin is not added twice.
    assert rs.pick([a, b], pts, _seen((4.0, -2.5)), None) == (b, False)
    # The twin not fitted yet: fitted from the final scale with the room's options, and taken
    # when the reflectors confirm it.
    room = _rectangle()
    lms = [{"id": "R1", "kind": "reflector", "x": 8.0, "y": 6.0}]
    refl_room = parse_room({"format": "roompose.room/1", "name": "hall",
                            "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]], "landmarks": lms})
    hall_rs = RoomSearch(refl_room, build_field(refl_room, res=0.05), LocalizerOptions(), FIT)
    scan = make_scan(room, RECT_TRUTH, np.random.default_rng(26))
    fp = _points(scan)
    twin = np.array([10.0 - RECT_TRUTH[0], 7.0 - RECT_TRUTH[1], RECT_TRUTH[2] - math.pi])
    # R1 as seen from the twin (the true pose here; the search found its look-alike).
    c, s = math.cos(twin[2]), math.sin(twin[2])
    dx, dy = 8.0 - twin[0], 6.0 - twin[1]
    seen = _seen((c * dx + s * dy, -s * dx + c * dy))
    look_alike = hall_rs.refine(scan, fp, RECT_TRUTH + np.array([0.02, 0.0, 0.0]), 0.1, None)
    got = hall_rs.pick([look_alike], fp.xy, seen, None)
    assert got is not None and got[1] is False
    want = gn.fit(hall_rs.field, fp.xy, _half_turn(look_alike[0].pose), FIT,
                  scale_start=FIT.scale_final)
    # (The twin's start is written out here, so it differs from the search's in the last bits.)
    assert np.allclose(got[0][0].pose, want.pose, rtol=0.0, atol=1e-9)
    assert math.hypot(*(got[0][0].pose[:2] - twin[:2])) < 0.005
    assert _dth(float(got[0][0].pose[2]), float(twin[2])) < math.radians(0.2)
    # run hands its hint to every pick: given the look-alike and the twin as hint, it is
    # unambiguous at once and searches nothing.
    plain = _seen()
    fits = [look_alike]
    best = hall_rs.run(plain, fp, fits, [SearchArea()], twin, None)
    assert best is not None and best[1] is False and len(fits) == 1
    assert math.hypot(*(best[0][0].pose[:2] - twin[:2])) < 0.005
    # Searched first, then picked with the hint.
    fits = []
    best = hall_rs.run(plain, fp, fits, [SearchArea(box_around(RECT_TRUTH, 1.0), float(RECT_TRUTH[2]), 0.3)],
                       twin, None)
    assert best is not None and best[1] is False
    assert math.hypot(*(best[0][0].pose[:2] - twin[:2])) < 0.005
    # And its prior to every search.
    prior = (RECT_TRUTH + np.array([0.003, 0.0, 0.0]), np.diag([1e4, 1e4, 1e5]))
    fits = []
    hall_rs.run(plain, fp, fits, [SearchArea(box_around(RECT_TRUTH, 1.0), float(RECT_TRUTH[2]), 0.3)], None, prior)
    ref: list[tuple[gn.FitResult, FloatArray]] = []
    hall_rs.search_area(plain, fp, ref, SearchArea(box_around(RECT_TRUTH, 1.0), float(RECT_TRUTH[2]), 0.3), prior)
    without: list[tuple[gn.FitResult, FloatArray]] = []
    hall_rs.search_area(plain, fp, without, SearchArea(box_around(RECT_TRUTH, 1.0), float(RECT_TRUTH[2]), 0.3), None)
    _same_fits(fits, ref)
    assert not np.array_equal(ref[0][0].pose, without[0][0].pose)


def _half_turn(pose: FloatArray) -> FloatArray:
    """The pose turned by π about the 10 m x 7 m hall's centre (5, 3.5), written out."""
    return np.array([10.0 - pose[0], 7.0 - pose[1], float(pose[2]) + math.pi])
