"""Localizer tests for survivors of the third issue-18 mutation sample of ``core`` (seed 460557).

Each test pins one user-visible behaviour of the default localizer, or of the room search it
uses, that a surviving mutant changed; the docstrings name the bug each catches. Scenes are
small and hand-built (the box hall of ``tests.helpers.localize``) so the file stays cheap.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from tests.helpers.localize import (
    HALL_TRUTH,
    PERIOD_MS,
    blind,
    box_hall,
    make_scan,
    occluded,
    position_error_m,
    tracked_localizer,
)

from roompose.core import room_search
from roompose.core.align import gn
from roompose.core.localizer import Localizer
from roompose.core.prefilter import prefilter
from roompose.core.room import Room, parse_room
from roompose.core.room_search import SearchArea, box_around
from roompose.core.types import Pose2D


@pytest.fixture(scope="module")
def hall() -> Room:
    return box_hall()


def test_blind_frames_with_odometry_coast_along_the_wheels(hall: Room) -> None:
    """With wheel odometry, frames with too few returns (someone standing at the sensor) coast
    on the odometry's prediction: the wheels say the vehicle drove 0.1 m forward per frame, so
    each blind frame's pose is the last fitted pose advanced that far along its heading (θ =
    0.3 rad), with the reason and the frame's stamp. Odometry also carries blind frames past
    ``bad_frames`` (2) while the predicted spread stays below ``max_coast_std_m``: the third
    one still coasts, where without wheels it would be searched for.

    Bug it catches: whether a blind frame may coast judged without its stamp - with odometry
    every blind frame raised ``TypeError`` out of ``update`` (the sensor's worker went down
    whenever someone stood in front of the lidar)."""
    loc, _ = tracked_localizer(hall, frames=3, odom=Pose2D(0.0, 0.0, 0.0))
    rng = np.random.default_rng(4)
    x0, y0, th = (float(v) for v in HALL_TRUTH)
    for k in (1, 2, 3):
        stamp = 250 + PERIOD_MS * k
        d = 0.1 * k
        est = loc.update(blind(make_scan(hall, HALL_TRUTH, rng, stamp_ms=stamp)), odom=Pose2D(d, 0.0, 0.0))
        assert (est.status, est.reason, est.stamp_ms) == ("coasting", "too few valid returns (8)", stamp)
        assert est.extras["odometry"] == 1.0
        # The pose is the odometry's: the fitted pose (within the fit's 3 mm) moved d forward.
        assert position_error_m(est.pose, (x0 + d * math.cos(th), y0 + d * math.sin(th))) < 0.003
    assert loc.state.unconfirmed_frames == 3


def test_a_frame_hidden_for_too_long_is_searched_for_in_the_whole_room(hall: Room) -> None:
    """Two frames in a row with 80 % of the view on an unmapped pallet stack next to the sensor:
    each tracking fit matches too little and is rejected, and the search near the prediction
    finds no pose matching ``reloc_min_matched``. The first frame coasts with the rejection's
    reason; the second reaches ``bad_frames`` (2), so the whole room is searched - nothing in
    it explains the scan, the frame is ``relocalizing`` without a pose, with the search's
    reason, and the track is given up (one failed search counted).

    Bug it catches: the whole-room search after a rejected fit handed no points - every vehicle
    whose view stayed blocked for ``bad_frames`` frames raised out of ``update`` (the sensor's
    worker went down instead of reporting the search)."""
    loc, rng = tracked_localizer(hall, frames=2)
    first = loc.update(occluded(make_scan(hall, HALL_TRUTH, rng, stamp_ms=250), 0.8))
    assert first.status == "coasting"
    assert first.reason == "frame rejected: only 20% of the points lie on the room"
    second = loc.update(occluded(make_scan(hall, HALL_TRUTH, rng, stamp_ms=375), 0.8))
    assert (second.status, second.reason, second.pose) == (
        "relocalizing", "no pose in the room explains the scan", None)
    assert loc.state.track is None and loc.state.failed_searches == 1


def test_a_hidden_scan_after_a_gap_coasts_with_the_gap_searchs_reason(hall: Room) -> None:
    """After 2 s without frames (a dropped link) the motion since the last pose is unknown, so
    the area the vehicle can have reached is searched; the scan that arrives is 80 % hidden by
    a pallet stack, so no pose within reach matches enough. The frame coasts on the last pose
    (the vehicle stood still) and its reason says the gap search found nothing.

    Bug it catches: another reason for that rejection (a garbled or shouted message), so an
    operator's log filter for gap frames the room could not explain misses them."""
    loc, rng = tracked_localizer(hall, frames=2)
    est = loc.update(occluded(make_scan(hall, HALL_TRUTH, rng, stamp_ms=2125), 0.8))
    assert est.status == "coasting" and est.stamp_ms == 2125
    assert est.reason == "frame rejected: no pose within reach explains the scan"
    assert position_error_m(est.pose, HALL_TRUTH) < 0.003


def test_a_relocalized_fit_the_odometry_vouches_for_is_tracking(
        hall: Room, monkeypatch: pytest.MonkeyPatch) -> None:
    """With odometry, a frame whose tracking fit is rejected (here: its covariance came out
    non-finite, as a degenerate fit's does; forced on that one frame) is searched for near the
    wheels' prediction on the same frame. The pose found agrees with the odometry (the vehicle
    and its wheels stood still) and passes the tracking validation, so it is a tracking fit
    found from a better start: reported ``tracking``, with no reason, at the frame's stamp, and
    the track carries that stamp (the next frame is predicted from it and tracks). The fit is
    spoilt by hand because in a plain scene the tracking fit and the search end on the same
    pose, so both pass or both fail the same validation (a wheel slip: both disagree with the
    odometry, ``test_localizer_outputs``); the path needs a tracking fit that failed for a
    reason of its own start.

    Bugs it catches: the confirmation skipped whenever there is a track (the only case it is
    asked about) - such frames reported ``relocalizing`` and restarted as a young track; and
    the confirmed fit taken without the frame's stamp - the estimate had no stamp (a client
    cannot tell how old it is) and the next frame's prediction failed."""
    still = Pose2D(0.0, 0.0, 0.0)
    loc, rng = tracked_localizer(hall, frames=3, odom=still)
    real = Localizer._fit_from_prediction
    spoil = [True]

    def degenerate_once(self: Localizer, *args: Any) -> tuple[gn.FitResult, bool, Any]:
        res, searched, rival = real(self, *args)
        if spoil[0]:
            spoil[0] = False
            res.covariance = np.full((3, 3), np.inf)
        return res, searched, rival

    monkeypatch.setattr(Localizer, "_fit_from_prediction", degenerate_once)
    est = loc.update(make_scan(hall, HALL_TRUTH, rng, stamp_ms=375), odom=still)
    assert spoil == [False]  # the tracking fit was made, and spoilt
    assert (est.status, est.reason, est.stamp_ms) == ("tracking", None, 375)
    assert position_error_m(est.pose, HALL_TRUTH) < 0.003
    track = loc.state.track
    assert track is not None and track.stamp_ms == 375 and track.confirmed
    nxt = loc.update(make_scan(hall, HALL_TRUTH, rng, stamp_ms=500), odom=still)
    assert (nxt.status, nxt.stamp_ms) == ("tracking", 500)


def test_a_small_region_of_a_big_room_in_site_coordinates_gets_the_small_budget(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """In a big room (60 m x 40 m, over ``big_room_m2``) the whole-room search gets the big
    budget (``big_search_blocks``), but a small region (the ±2 m box a tracked fit's check
    searches, 16 m²) gets ``search_blocks``. The room is drawn in site coordinates far from the
    origin (x 100-160 m, y 400-440 m), so a region's width and height differ from its corner
    coordinates by hundreds of metres.

    Bug it catches: the region's area taken with the wrong side (its top edge less its left
    edge as the width) - at a site laid out away from the origin every small region counted as
    big (294 m x 4 m here), and each check of a tracked frame cost ten times the blocks."""
    big = parse_room({"format": "roompose.room/1", "name": "site",
                      "walls": [[[100, 400], [160, 400], [160, 440], [100, 440]],
                                [[120, 410], [121, 410], [121, 410.5], [120, 410.5]]]})
    loc = Localizer(big, field_res=0.2)
    g = loc.options.grid
    assert g.big_search_blocks != g.search_blocks
    blocks: list[int] = []

    def spy(*args: Any, max_blocks: int, **kwargs: Any) -> list[Any]:
        blocks.append(max_blocks)
        return []

    monkeypatch.setattr(room_search.correlative, "search", spy)
    pose = np.array([130.0, 420.0, 0.3])
    fp = prefilter(make_scan(big, pose, np.random.default_rng(2), beams=360))
    assert loc.room_search.quick_fits(fp, SearchArea(box_around(pose, 2.0), 0.3, 0.2), None) == []
    assert loc.room_search.quick_fits(fp, SearchArea(), None) == []
    assert blocks == [g.search_blocks, g.big_search_blocks]
