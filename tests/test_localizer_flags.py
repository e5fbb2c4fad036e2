"""The default localizer's track-state flags, reasons and quality inputs, as a user sees them.

Each test drives ``Localizer`` through a scene with known ground truth (the box hall of
``tests.helpers.localize``, an aisle, the L-shaped room) and pins what one flag means on the
frame it decides: the young track's bar, the reason of a frame after a rejected fit, the
quality of a corridor pose, the de-skew switch, when a tracked frame searches the room. They
were written against mutants that survived ``make mutate`` (issue 18); each docstring names the
bug it catches. The measurements behind the bounds are from the seeds below.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from tests.helpers.localize import (
    HALL_TRUTH,
    PERIOD_MS,
    box_hall,
    lshape,
    make_scan,
    occluded,
    position_error_m,
)

from roompose.core.geom import advance
from roompose.core.localizer import Localizer
from roompose.core.room import Room, parse_room
from roompose.core.room_search import RoomSearch
from roompose.core.types import FloatArray, PoseEstimate, Scan


@pytest.fixture(scope="module")
def hall() -> Room:
    return box_hall()


def _hall_frames(loc: Localizer, room: Room, shares: list[float], seed: int,
                 stamps: list[int] | None = None) -> list[PoseEstimate]:
    """One frame per share, the vehicle standing at ``HALL_TRUTH``, that share occluded."""
    rng = np.random.default_rng(seed)
    stamps = stamps if stamps is not None else [PERIOD_MS * k for k in range(len(shares))]
    return [loc.update(occluded(make_scan(room, HALL_TRUTH, rng, stamp_ms=s), share))
            for share, s in zip(shares, stamps, strict=True)]


def test_a_young_tracks_first_fit_is_held_to_the_relocalization_bar(hall: Room) -> None:
    """A relocalized pose is vouched for only once the next frame's scan matches at least
    ``reloc_min_matched`` (55 %): a look-alike place agrees with the prediction made from it by
    construction. Here the next scan is half hidden by an unmapped pallet stack (matches 50 %),
    so that frame is ``coasting`` with the reason, quality 0, and the track is not confirmed;
    the unoccluded frame after it confirms it (``tracking``).

    Bugs it catches: a young track's first fit accepted with the confirmed track's tolerance
    (``young`` not passed on to the track state, or the young flag taken from
    ``tr.confirmed`` instead of its negation) - the half-matching frame reported ``tracking``
    with quality 0.44 right after a relocalization."""
    out = _hall_frames(Localizer(hall, field_res=0.05), hall, [0.0, 0.5, 0.0], seed=5)
    assert [e.status for e in out] == ["initializing", "coasting", "tracking"]
    young = out[1]
    # Measured: 0.498 matched (half the beams on the stack), the pose 0.3 mm off.
    assert 0.45 < young.matched_ratio < 0.55
    assert young.reason == "the relocalized pose is not confirmed: the scan matches 50%"
    assert young.quality == 0.0
    assert position_error_m(young.pose, HALL_TRUTH) < 0.003


def test_a_confirmed_track_keeps_tracking_through_a_half_hidden_scan(hall: Room) -> None:
    """Once a track is confirmed, a scan that still matches more than ``min_matched`` (45 %)
    is tracked: the relocalization bar is for young tracks only. Measured: the half-hidden
    frame matches 49.8 %, its pose 0.5 mm off, quality 0.44 (the matched share damped by the
    residual), no reason.

    Bug it catches: the young flag taken from ``tr.confirmed`` - every confirmed track held to
    the relocalization bar, so a person or a pallet hiding half the view turns a good pose into
    ``coasting`` ("the relocalized pose is not confirmed") although nothing was relocalized."""
    out = _hall_frames(Localizer(hall, field_res=0.05), hall, [0.0, 0.0, 0.5], seed=5)
    assert [e.status for e in out] == ["initializing", "tracking", "tracking"]
    hidden = out[2]
    assert 0.45 < hidden.matched_ratio < 0.55 and hidden.reason is None
    assert 0.3 < hidden.quality < 0.55  # measured 0.44; 0 if it were coasting
    assert position_error_m(hidden.pose, HALL_TRUTH) < 0.003


def test_after_a_gap_the_young_flag_follows_the_track(hall: Room) -> None:
    """After a gap (2 s between scans: more than ``max_predict_dt``) the frame is searched
    around the last pose instead of predicted. A confirmed track's gap frame is ``tracking``; a
    track relocalized on the frame before the gap is still young, so its gap frame must clear
    ``reloc_min_matched``. With the defaults the gap search already asks for
    ``sparse_min_matched`` (60 %) > 55 %, so the difference shows when an operator raises
    ``reloc_min_matched`` above it: 90 % here, the gap frame matching 80 % (a fifth of the view
    on an unmapped pallet stack; measured 79.9 %).

    Bug it catches: the gap search passing ``young=tr.confirmed`` - the confirmed track's gap
    frame reported ``coasting`` ("the relocalized pose is not confirmed") and a just-relocalized
    pose vouched for (``tracking``) by a scan below the operator's bar."""
    loc = Localizer(hall, field_res=0.05, reloc_min_matched=0.9)
    confirmed = _hall_frames(loc, hall, [0.0, 0.0, 0.2], seed=7, stamps=[0, 125, 2125])
    assert [e.status for e in confirmed] == ["initializing", "tracking", "tracking"]
    assert 0.75 < confirmed[2].matched_ratio < 0.85 and confirmed[2].reason is None
    assert position_error_m(confirmed[2].pose, HALL_TRUTH) < 0.003  # measured 0.3 mm

    loc.reset()
    young = _hall_frames(loc, hall, [0.0, 0.2], seed=7, stamps=[0, 2000])
    assert [e.status for e in young] == ["initializing", "coasting"]
    assert young[1].reason == "the relocalized pose is not confirmed: the scan matches 80%"
    assert young[1].quality == 0.0 and position_error_m(young[1].pose, HALL_TRUTH) < 0.003


def test_a_kidnap_found_on_the_same_frame_says_why_the_fit_was_rejected(hall: Room) -> None:
    """The vehicle is carried 1.7 m away between two scans (a forklift lifts it): the tracking
    fit matches 5 % and is rejected, the search around the prediction finds the new pose on the
    same frame. The frame is ``relocalizing`` at the new pose, and its reason says it was found
    after a rejected fit and why the fit was rejected; the next frame tracks from it.

    Bug it catches: the relocalized frame reported without a reason (or with the generic
    "global relocalization"), so an operator cannot tell a kidnap from a start-up search."""
    rng = np.random.default_rng(9)
    loc = Localizer(hall, field_res=0.05)
    b = HALL_TRUTH + np.array([1.5, 0.8, 0.5])
    out = [loc.update(make_scan(hall, p, rng, stamp_ms=PERIOD_MS * k))
           for k, p in enumerate([HALL_TRUTH, HALL_TRUTH, b, b])]
    assert [e.status for e in out] == ["initializing", "tracking", "relocalizing", "tracking"]
    assert out[2].reason == "relocalized after a rejected fit: only 5% of the points lie on the room"
    assert position_error_m(out[2].pose, b) < 0.003 and position_error_m(out[3].pose, b) < 0.003  # measured 1.1 mm, 0.5 mm


def test_a_frame_the_room_cannot_explain_coasts_with_its_rejection(hall: Room) -> None:
    """A scan of somewhere else entirely (a 1.5 m x 1 m closet: the vehicle driven into a lift)
    right after tracking: the fit is rejected and nothing near the prediction explains it, so
    the frame coasts on the prediction, quality 0, with the rejection as its reason.

    Bug it catches: a coasted frame after a rejected fit reported without its reason."""
    closet = parse_room({"format": "roompose.room/1", "name": "closet",
                         "walls": [[[0, 0], [1.5, 0], [1.5, 1.0], [0, 1.0]]]})
    rng = np.random.default_rng(9)
    loc = Localizer(hall, field_res=0.05)
    out = [loc.update(make_scan(hall, HALL_TRUTH, rng, stamp_ms=PERIOD_MS * k)) for k in range(2)]
    est = loc.update(make_scan(closet, np.array([0.5, 0.5, 0.0]), rng, stamp_ms=2 * PERIOD_MS))
    assert [e.status for e in out] == ["initializing", "tracking"]
    assert est.status == "coasting" and est.quality == 0.0
    assert est.reason == "frame rejected: the fit has no finite covariance"
    assert position_error_m(est.pose, HALL_TRUTH) < 0.003  # the prediction: the vehicle stood still



def test_a_search_result_too_weak_to_take_does_not_replace_the_track(hall: Room) -> None:
    """Two scans of somewhere else (the closet again) after tracking, with ``bad_frames`` 3 so
    both may coast. On the second one the search near the prediction finds the closet's shape
    in a corner of the hall 7.9 m away, matching 55 % - below ``sparse_min_matched`` (60 %),
    so it is not taken. Both frames coast on the tracked pose's prediction (within 3 mm of
    where the vehicle was; measured at most 0.9 mm), and the unconfirmed frames count on (2), so the
    third one is searched for in the whole room as ``bad_frames`` says.

    Bug it catches (found writing these tests, fixed in ``_after_rejected_fit``): the refused
    search result was left in the track state - the frame was reported ``coasting`` with the
    old rejection as its reason but at the refused pose 7.9 m away, the unconfirmed count reset
    to 0, and two frames later that corner was reported ``tracking``."""
    closet = parse_room({"format": "roompose.room/1", "name": "closet",
                         "walls": [[[0, 0], [1.5, 0], [1.5, 1.0], [0, 1.0]]]})
    rng = np.random.default_rng(9)
    loc = Localizer(hall, field_res=0.05, bad_frames=3)
    out = [loc.update(make_scan(hall, HALL_TRUTH, rng, stamp_ms=PERIOD_MS * k)) for k in range(2)]
    out += [loc.update(make_scan(closet, np.array([0.5, 0.5, 0.0]), rng, stamp_ms=PERIOD_MS * k))
            for k in (2, 3)]
    assert [e.status for e in out] == ["initializing", "tracking", "coasting", "coasting"]
    for est in out[2:]:
        assert est.reason == "frame rejected: the fit has no finite covariance"
        assert position_error_m(est.pose, HALL_TRUTH) < 0.003
    assert loc.state.unconfirmed_frames == 2
    track = loc.state.track
    assert track is not None and math.hypot(*(track.T_room_sensor[:2] - HALL_TRUTH[:2])) < 0.003


def _aisle_scan(room: Room, pose: FloatArray, rng: np.random.Generator, stamp_ms: int) -> Scan:
    """A scan of the aisle with the returns beyond 25 m dropped: no end wall in sight."""
    scan = make_scan(room, pose, rng, stamp_ms=stamp_ms)
    r = scan.ranges.copy()
    r[r > 25.0] = np.nan
    return Scan(r, scan.angle_start, scan.angle_step, scan.stamp_ms, scan.time_increment)


def test_a_corridor_pose_has_half_the_quality_of_a_constrained_one(hall: Room) -> None:
    """``quality`` is the matched share damped by the residual (exp(-(rms/3 cm)²)), halved when
    the scan's geometry leaves a direction unconstrained (``degenerate``). In a 120 m aisle the
    first frame (found from an operator's pose) matches every point but says nothing along the
    aisle: degenerate, quality measured 0.46, half of what the same residual gives in the box
    hall, whose first frame is not degenerate (0.88).

    Bug it catches: a corridor pose reported with the quality of a fully constrained one (the
    degeneracy flag left out of the quality), so a client gating on quality trusts a position
    along the aisle that only the operator's guess supplied."""
    aisle = parse_room({"format": "roompose.room/1", "name": "aisle",
                        "walls": [{"polyline": [[-60, -1.5], [60, -1.5]]},
                                  {"polyline": [[-60, 1.5], [60, 1.5]]}]})
    loc = Localizer(aisle, field_res=0.05)
    loc.set_initial_pose(0.0, 0.2, 0.1, 0.05, 0.02)
    est = loc.update(_aisle_scan(aisle, np.array([0.0, 0.2, 0.1]), np.random.default_rng(8), 0))
    assert est.status == "initializing" and est.degenerate and not est.ambiguous
    undamped = est.matched_ratio * math.exp(-((est.extras["rms_m"] / 0.03) ** 2))
    assert est.quality == pytest.approx(0.5 * undamped, rel=1e-9)
    assert 0.4 < est.quality < 0.5

    box = _hall_frames(Localizer(hall, field_res=0.05), hall, [0.0], seed=5)[0]
    assert box.status == "initializing" and not box.degenerate and not box.ambiguous
    full = box.matched_ratio * math.exp(-((box.extras["rms_m"] / 0.03) ** 2))
    assert box.quality == pytest.approx(full, rel=1e-9)
    assert box.quality > 0.8


def test_with_de_skew_off_a_moving_scan_is_fitted_as_measured() -> None:
    """``deskew: false`` is for scans whose driver already compensated the motion: the
    localizer must fit the points as they come. A vehicle at 1 m/s straight through the L room,
    each scan free of motion blur: every frame tracks within 3 mm (measured at most 0.8 mm) and
    matches every point.

    Bug it catches: the de-skew switch ignored once the vehicle moves (``on or moving``): the
    compensated scan is bent again by the predicted motion, 12 cm over a revolution, and the
    poses reported ``tracking`` drift up to 8 cm off, matching 68 % to 99 % of the points."""
    room = lshape()
    rng = np.random.default_rng(13)
    twist = np.array([1.0, 0.0, 0.0])
    loc = Localizer(room, field_res=0.02, deskew=False)
    pose = np.array([3.0, 2.5, 0.0])
    loc.set_initial_pose(3.0, 2.5, 0.0, 0.02, 0.01)
    for k in range(8):
        est = loc.update(make_scan(room, pose, rng, stamp_ms=PERIOD_MS * k))
        assert est.status == ("initializing" if k == 0 else "tracking")
        assert est.matched_ratio > 0.995 and position_error_m(est.pose, pose) < 0.003, k
        pose = advance(pose, twist, PERIOD_MS / 1000.0)
    track = loc.state.track
    assert track is not None and abs(float(track.twist_sensor[0]) - 1.0) < 0.05  # it did move


def test_a_steadily_hidden_view_searches_the_room_only_when_its_match_drops(
        hall: Room, monkeypatch: pytest.MonkeyPatch) -> None:
    """A tracked fit that lost much of the last frame's match (below ``matched_drop_ratio``,
    95 %, of it) is checked by searches near the pose (a kidnap whose fit slid into a look-alike
    basin): the hints' search, then the fit's neighbourhood at its heading; a fit matching as
    well as the last one is not. A pallet stack hides 30 % of the view from the third frame on:
    that frame's match drops from 99.9 % to 69.8 % and it is searched, the frames after it match
    69.8 % like their predecessor and are not. Measured here: a searched frame costs about
    50 ms, a tracked one 0.4 ms (``compute_ms``).

    Bug it catches: the drop measured against ``matched_drop_ratio / last_matched`` - every
    frame after a partly hidden one searched the room, a hundred times the CPU per frame for
    as long as the view stays partly hidden, with the same poses."""
    calls: list[int] = []
    looks: list[int] = []
    real_run, real_quick = RoomSearch.run, RoomSearch.quick_fits

    def counting_run(self: RoomSearch, *args: Any, **kwargs: Any) -> Any:
        calls[-1] += 1
        return real_run(self, *args, **kwargs)

    def counting_quick(self: RoomSearch, *args: Any, **kwargs: Any) -> Any:
        looks[-1] += 1
        return real_quick(self, *args, **kwargs)

    monkeypatch.setattr(RoomSearch, "run", counting_run)
    monkeypatch.setattr(RoomSearch, "quick_fits", counting_quick)
    loc = Localizer(hall, field_res=0.05)
    rng = np.random.default_rng(5)
    out = []
    for k, share in enumerate([0.0, 0.0, 0.3, 0.3, 0.3, 0.3]):
        calls.append(0)
        looks.append(0)
        out.append(loc.update(occluded(make_scan(hall, HALL_TRUTH, rng, stamp_ms=PERIOD_MS * k), share)))
    # The first frame's global relocalization (one search of the room), then only the frame
    # whose match dropped: the hints' search, which the hint's refit decides, and one look at
    # the fit's neighbourhood, whose plain fits find nothing better, so the fit stands.
    assert calls == [1, 0, 1, 0, 0, 0]
    assert looks == [1, 0, 1, 0, 0, 0]
    assert [e.status for e in out] == ["initializing"] + ["tracking"] * 5
    assert all(0.65 < e.matched_ratio < 0.75 for e in out[2:])
    assert max(position_error_m(e.pose, HALL_TRUTH) for e in out) < 0.003


def test_a_pose_found_after_a_rejected_fit_keeps_the_twist_its_scan_shows() -> None:
    """A vehicle driving at 1 m/s while turning at 30°/s through the L room is shifted 0.4 m
    sideways and turned 20° between two scans (a wheel slip on a wet floor): the tracking fit
    is rejected and the pose found again on that frame. The search fits the pose and the twist
    during the scan jointly, and the twist it found (measured 1.01 m/s, 0.527 rad/s) is the
    vehicle's motion, so the next frame is predicted from it and tracks.

    Bug it catches: the track's twist overwritten by the finite difference from the old pose to
    the found one (the slip as a velocity: 2.3 m/s forward, 2.8 m/s sideways, 3.3 rad/s), so
    the next frame's prediction lands 0.4 m and 20° off, its fit is rejected and the vehicle is
    relocalized a second time instead of tracked."""
    room = lshape()
    rng = np.random.default_rng(13)
    twist = np.array([1.0, 0.0, math.radians(30.0)])
    loc = Localizer(room, field_res=0.02)
    pose = np.array([3.0, 2.5, 0.0])
    loc.set_initial_pose(3.0, 2.5, 0.0, 0.02, 0.01)
    out = []
    for k in range(7):
        if k == 4:
            pose = pose + np.array([0.0, 0.4, math.radians(20.0)])
        out.append(loc.update(make_scan(room, pose, rng, twist=twist, stamp_ms=PERIOD_MS * k)))
        assert position_error_m(out[-1].pose, pose) < 0.003, k  # measured at most 1.8 mm (the first frame)
        if k == 4:
            track = loc.state.track
            assert track is not None
            np.testing.assert_allclose(track.twist_sensor, twist, atol=0.05)
        pose = advance(pose, twist, PERIOD_MS / 1000.0)
    assert [e.status for e in out] == (["initializing"] + ["tracking"] * 3 + ["relocalizing"]
                                       + ["tracking"] * 2)
    assert out[4].reason == "relocalized after a rejected fit: only 7% of the points lie on the room"


@pytest.mark.parametrize("length_m", [7.0, 20.0])
@pytest.mark.parametrize("kidnap_m", [0.7, 1.5])
def test_a_kidnap_along_an_aisle_is_found_on_the_same_frame_not_tracked_off(
        length_m: float, kidnap_m: float) -> None:
    """A 3 m wide aisle (a box in one corner breaks its symmetry), the vehicle tracked in its
    middle, then moved ``kidnap_m`` along it between two scans (no odometry). From the
    prediction the fit keeps the long walls and drops the end walls: it matches 70-74 % of
    the points in the 7 m aisle, 90-91 % in the 20 m one, and it does not jump, so nothing
    rejects it. The hints' search ends in that basin again (its refit starts from the same
    pose), so the frame's neighbourhood is searched at the fit's heading: the true pose matches
    100 % and replaces the fit as ``relocalizing``; the next frame tracks from it.

    Bug it catches: the search skipped (or ended by the hint's refit), so the frame and every
    one after it were reported ``tracking`` 0.5-1.5 m off with quality 0.6-0.8 (measured before
    the fix); and a trigger below 91 % of the last frame's match, which misses the 20 m aisle."""
    room = parse_room({"format": "roompose.room/1", "name": "aisle",
                       "walls": [[[0, 0], [length_m, 0], [length_m, 3], [0, 3]],
                                 [[0.0, 0.0], [0.5, 0.0], [0.5, 0.4], [0.0, 0.4]]]})
    start = np.array([length_m / 2, 1.5, 0.0])
    moved = start + np.array([kidnap_m, 0.0, 0.0])
    loc = Localizer(room, field_res=0.05)
    rng = np.random.default_rng(1)
    for k in range(4):
        est = loc.update(make_scan(room, start, rng, stamp_ms=PERIOD_MS * k))
    assert est.status == "tracking" and position_error_m(est.pose, start) < 0.003
    est = loc.update(make_scan(room, moved, rng, stamp_ms=PERIOD_MS * 4))
    assert est.status == "relocalizing" and position_error_m(est.pose, moved) < 0.003
    assert est.reason is not None and est.reason.startswith("relocalized: the tracked fit matched ")
    assert est.reason.endswith(", this pose 100%")
    for k in range(5, 8):
        nxt = loc.update(make_scan(room, moved, rng, stamp_ms=PERIOD_MS * k))
        assert nxt.status == "tracking" and position_error_m(nxt.pose, moved) < 0.003


def test_a_fit_that_lost_part_of_its_match_is_never_checked_against_the_whole_room(
        hall: Room, monkeypatch: pytest.MonkeyPatch) -> None:
    """The check of a tracked fit whose match dropped searches around the pose and the hints
    only: a pallet hiding 30 % of the view must not let a look-alike anywhere in the hall
    replace a fit that still holds (and a whole-room search costs a relocalization's CPU on a
    frame that was tracked). With ``reloc_min_matched`` above the hidden frame's 69.8 % no
    search result near the pose qualifies, which is where a whole-room search would start.

    Bug it catches: the check run as a full relocalization (``hinted_only`` False), which goes
    on to search the whole room when nothing qualifies near the pose."""
    whole_room: list[int] = []
    real_area = RoomSearch.search_area

    def counting_area(self: RoomSearch, scan: Scan, fp: Any, fits: Any, area: Any, prior: Any) -> None:
        whole_room[-1] += area.region is None
        real_area(self, scan, fp, fits, area, prior)

    monkeypatch.setattr(RoomSearch, "search_area", counting_area)
    loc = Localizer(hall, field_res=0.05, reloc_min_matched=0.8)
    rng = np.random.default_rng(5)
    out = []
    for k, share in enumerate([0.0, 0.0, 0.3, 0.3]):
        whole_room.append(0)
        out.append(loc.update(occluded(make_scan(hall, HALL_TRUTH, rng, stamp_ms=PERIOD_MS * k), share)))
    assert whole_room == [1, 0, 0, 0]  # the first frame's global relocalization only
    assert [e.status for e in out] == ["initializing", "tracking", "tracking", "tracking"]
    assert max(position_error_m(e.pose, HALL_TRUTH) for e in out) < 0.003
