"""The localizer's status rules (core.track_state), one rule per test, and its options."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from roompose.core.localizer_options import IntegrityRules, LocalizerOptions
from roompose.core.track_state import (
    Ambiguous,
    Blind,
    Coasted,
    Fitted,
    NoRoom,
    NotFound,
    OdometryChecked,
    Rejected,
    Relocalized,
    Track,
    TrackState,
    may_coast,
    status_without_pose,
    transition,
)
from roompose.errors import ConfigError

RULES = IntegrityRules()


def _track(x: float = 1.0, confirmed: bool = True, doubtful: bool = False) -> Track:
    return Track(np.array([x, 2.0, 0.3]), np.eye(3) * 1e-6, 1000, confirmed=confirmed,
                 matched_share=0.9, doubtful=doubtful)


def _fit(weakest_std_m: float = 0.001, matched: float = 0.9, **kw: object) -> Fitted:
    return Fitted(np.array([1.01, 2.0, 0.3]), np.eye(3) * 1e-6, 1125, np.zeros(3), matched,
                  weakest_std_m, **kw)  # type: ignore[arg-type]


def _tracking_state(**kw: object) -> TrackState:
    return TrackState(track=_track(), localized_once=True, **kw)  # type: ignore[arg-type]


def test_a_validated_fit_that_pins_the_position_is_tracking() -> None:
    out = transition(_tracking_state(unconfirmed_frames=1, failed_searches=2), _fit(), RULES)
    assert out.status == "tracking" and out.reason is None
    assert out.state.unconfirmed_frames == 0 and out.state.failed_searches == 0
    assert out.state.track is not None and out.state.track.confirmed
    np.testing.assert_array_equal(out.state.track.T_room_sensor, [1.01, 2.0, 0.3])
    np.testing.assert_array_equal(out.state.last_known, [1.01, 2.0, 0.3])


def test_a_fit_whose_weakest_axis_exceeds_the_bound_is_coasting() -> None:
    # Just above and just at max_tracking_std_m (0.1 m): the bound is inclusive.
    out = transition(_tracking_state(unconfirmed_frames=1), _fit(weakest_std_m=0.1001), RULES)
    assert out.status == "coasting" and out.reason and "0.10 m" in out.reason
    assert out.state.unconfirmed_frames == 1  # not a confirmed frame: the count goes on
    assert transition(_tracking_state(), _fit(weakest_std_m=0.1), RULES).status == "tracking"
    loose = IntegrityRules(max_tracking_std_m=0.5)
    assert transition(_tracking_state(), _fit(weakest_std_m=0.2), loose).status == "tracking"


def test_a_rejected_or_blind_frame_never_reports_tracking_and_counts() -> None:
    st = _tracking_state()
    for ev in (Rejected("the fit jumped away from the prediction"), Blind("too few valid returns (3)")):
        out = transition(st, ev, RULES)
        assert out.status is None and out.reason == ev.reason
        assert out.state.unconfirmed_frames == 1 and out.state.track is st.track


def test_a_relocalized_pose_is_relocalizing_and_starts_an_unconfirmed_track() -> None:
    fresh = transition(TrackState(unconfirmed_frames=3, failed_searches=3), Relocalized(_track(confirmed=False)),
                       RULES)
    assert fresh.status == "initializing"  # no pose ever found before
    assert fresh.state.localized_once and fresh.state.failed_searches == 0
    assert fresh.state.unconfirmed_frames == 0 and fresh.state.initial is None
    again = transition(fresh.state, Relocalized(_track(5.0, confirmed=False)), RULES)
    assert again.status == "relocalizing"
    assert again.state.track is not None and not again.state.track.confirmed


def test_a_relocalized_pose_needs_the_next_fitted_frame_to_match_enough() -> None:
    young = transition(TrackState(), Relocalized(_track(confirmed=False)), RULES).state
    weak = transition(young, _fit(matched=0.54, young=True), RULES)
    assert weak.status == "coasting" and weak.reason and "54%" in weak.reason
    assert weak.state.track is not None and not weak.state.track.confirmed
    strong = transition(young, _fit(matched=0.56, young=True), RULES)
    assert strong.status == "tracking" and strong.state.track is not None and strong.state.track.confirmed
    # A matched share that would do for an old track is not enough for a young one.
    assert transition(_tracking_state(), _fit(matched=0.54), RULES).status == "tracking"


def test_a_relocalized_pose_followed_by_a_coasted_frame_is_not_confirmed() -> None:
    young = transition(TrackState(), Relocalized(_track(confirmed=False)), RULES).state
    out = transition(young, _fit(matched=0.95, young=True, unconfirmed=True), RULES)
    assert out.status == "coasting" and out.reason and "not fitted" in out.reason
    assert out.state.track is not None and not out.state.track.confirmed


def test_coasting_is_allowed_for_bad_frames_without_odometry() -> None:
    assert may_coast(_tracking_state(unconfirmed_frames=1), RULES, False, math.inf)
    assert not may_coast(_tracking_state(unconfirmed_frames=2), RULES, False, 0.0)
    assert not may_coast(TrackState(), RULES, True, 0.0)  # nothing to coast on


def test_odometry_carries_longer_while_the_prediction_stays_tight() -> None:
    assert may_coast(_tracking_state(unconfirmed_frames=7), RULES, True, 0.3)
    assert not may_coast(_tracking_state(unconfirmed_frames=7), RULES, True, 0.31)
    assert not may_coast(_tracking_state(unconfirmed_frames=8), RULES, True, 0.0)


def test_a_coasted_frame_reports_coasting_and_carries_the_prediction() -> None:
    st = _tracking_state(unconfirmed_frames=1)
    carried = dataclasses.replace(_track(1.2), doubtful=True)
    out = transition(st, Coasted(carried), RULES)
    assert out.status == "coasting" and out.state.track is carried
    assert out.state.unconfirmed_frames == 1
    after_gap = transition(st, Coasted(None), RULES)
    assert after_gap.status == "coasting" and after_gap.state.track is st.track


def test_lost_after_lost_after_failed_searches() -> None:
    st = _tracking_state()
    seen = []
    for _ in range(RULES.lost_after):
        out = transition(st, NotFound(), RULES)
        st = out.state
        seen.append(out.status)
    assert seen == ["relocalizing"] * (RULES.lost_after - 1) + ["lost"]
    assert st.track is None
    assert status_without_pose(TrackState(), RULES) == "initializing"
    assert status_without_pose(TrackState(failed_searches=4), RULES) == "lost"
    out = transition(TrackState(), NoRoom(), RULES)
    assert out.status == "lost" and out.state.failed_searches == 1


def test_an_ambiguous_search_starts_no_track() -> None:
    out = transition(TrackState(), Ambiguous(), RULES)
    assert out.status == "initializing" and out.state == TrackState()


def test_an_ambiguous_search_after_failed_frames_drops_the_stale_track_when_asked() -> None:
    # Without odometry the localizer asks: the stale prediction must not seed the next frame's
    # "tracking" fit (the racks hold-out kidnap); its pose stays a hint.
    last = np.array([1.0, 2.0, 0.3])
    state = _tracking_state(unconfirmed_frames=3, last_known=last)
    kept = transition(state, Ambiguous(), RULES)
    assert kept.state.track is state.track and kept.status == "relocalizing"
    dropped = transition(state, Ambiguous(drop_track=True), RULES)
    assert dropped.state.track is None and dropped.status == "relocalizing"
    assert dropped.state.last_known is last


def test_a_rival_pose_makes_the_frame_coasting_with_the_spread_in_the_covariance() -> None:
    rival = np.array([1.01, 3.5, 0.3])
    out = transition(_tracking_state(), _fit(rival=rival), RULES)
    assert out.status == "coasting" and out.reason and "1.50 m" in out.reason
    tr = out.state.track
    assert tr is not None and tr.doubtful and len(tr.rivals) == 1
    assert tr.cov[1, 1] == pytest.approx(1e-6 + 1.5**2)


def test_found_again_after_doubt_is_relocalizing_until_the_next_frame() -> None:
    out = transition(_tracking_state(unconfirmed_frames=1), _fit(young=True, after_doubt=True), RULES)
    assert out.status == "relocalizing" and out.reason
    assert out.state.track is not None and not out.state.track.confirmed
    assert out.state.unconfirmed_frames == 0


def test_odometry_disagreements_count_until_it_agrees() -> None:
    st = TrackState()
    for _ in range(3):
        st = transition(st, OdometryChecked(False), RULES).state
    assert st.odometry_disagreements == 3
    assert transition(st, OdometryChecked(True), RULES).state.odometry_disagreements == 0


def test_odometry_contradicted_for_long_is_distrusted_until_it_agrees_as_long() -> None:
    n = RULES.odometry_distrust_frames
    st = TrackState()
    for k in range(n):
        assert not st.odometry_distrusted, k
        st = transition(st, OdometryChecked(False), RULES).state
    assert st.odometry_distrusted and st.odometry_disagreements == n
    st = transition(st, OdometryChecked(True), RULES).state
    assert st.odometry_distrusted and st.odometry_agreements == 1
    st = transition(st, OdometryChecked(False), RULES).state  # one disagreement: count again
    for k in range(n):
        assert st.odometry_distrusted, k
        st = transition(st, OdometryChecked(True), RULES).state
    assert not st.odometry_distrusted and st.odometry_disagreements == 0
    # a slip shorter than the rule leaves the odometry trusted
    for _ in range(n - 1):
        st = transition(st, OdometryChecked(False), RULES).state
    assert not transition(st, OdometryChecked(True), RULES).state.odometry_distrusted


def test_options_from_flat_names_and_group_blocks() -> None:
    names = LocalizerOptions.flat_names()
    fields = [f.name for g in dataclasses.fields(LocalizerOptions)
              for f in dataclasses.fields(getattr(LocalizerOptions(), g.name))]
    assert len(fields) == len(set(fields)) == len(names)  # a flat name says its group
    o = LocalizerOptions.from_mapping({"integrity": {"bad_frames": 3}, "mount": [0.1, 0.0, 0.2]},
                                      min_matched=0.5, motion_noise={"alpha1": 0.02})
    assert o.integrity.bad_frames == 3 and o.validation.min_matched == 0.5
    assert o.sensor.mount == (0.1, 0.0, 0.2) and o.prediction.motion_noise.alpha1 == 0.02
    assert LocalizerOptions.from_mapping() == LocalizerOptions()
    with pytest.raises(ConfigError):
        LocalizerOptions.from_mapping(min_mached=0.5)
    with pytest.raises(ConfigError):
        LocalizerOptions.from_mapping({"integrity": {"min_matched": 0.5}})  # wrong group


def test_the_localizer_takes_flat_option_names() -> None:
    from tests.helpers.localize import lshape

    from roompose.core.localizer import Localizer

    loc = Localizer(lshape(), field_res=0.05, bad_frames=3, mount=(0.2, 0.0, 0.0))
    assert loc.options.grid.field_res == 0.05 and loc.options.integrity.bad_frames == 3
    assert loc.options.sensor.mount == (0.2, 0.0, 0.0)
    with pytest.raises(ConfigError):
        Localizer(lshape(), field_ress=0.05)


def test_transitions_keep_and_set_every_field_they_own() -> None:
    """Bugs caught (mutants ``make mutate`` left in ``core/track_state``): a search that found
    nothing without ``drop_track`` dropping the track anyway; a relocalization not clearing the
    operator's initial pose or not recording ``last_known``; a fit dropping the initial pose or
    the odometry disagreement count, marking a plain fit doubtful or its rivals ``None``, or not
    setting ``localized_once`` for a first fit from an initial pose; a track's default twist not
    three zeros."""
    from roompose.core.track_state import InitialPose

    st = _tracking_state(failed_searches=1)
    kept = transition(st, NotFound(drop_track=False), RULES)
    assert kept.state.track is st.track and kept.state.failed_searches == 2
    init = InitialPose(np.array([1.0, 2.0, 0.3]), 0.5, 0.2)
    tr = _track(4.0, confirmed=False)
    reloc = transition(TrackState(initial=init), Relocalized(tr), RULES).state
    assert reloc.initial is None
    assert reloc.last_known is not None and reloc.last_known is not tr.T_room_sensor
    np.testing.assert_array_equal(reloc.last_known, tr.T_room_sensor)
    # A first fit from an initial pose (no search yet): the initial pose and the disagreement
    # count stay, the frame counts as localized, nothing is doubtful.
    first = TrackState(track=_track(), initial=init, odometry_disagreements=2)
    out = transition(first, _fit(), RULES)
    assert out.status == "tracking"
    assert out.state.initial is init and out.state.odometry_disagreements == 2
    assert out.state.localized_once is True
    assert out.state.track is not None
    assert out.state.track.doubtful is False and out.state.track.rivals == ()
    # A young, unconfirmed fit before any pose was found does not count as localized.
    young = transition(TrackState(track=_track(confirmed=False)), _fit(young=True, unconfirmed=True), RULES)
    assert young.state.localized_once is False
    t = Track(np.zeros(3), np.eye(3), 0)
    assert t.twist_sensor.shape == (3,) and not t.twist_sensor.any()


def test_status_reasons_are_exact() -> None:
    """Bugs caught: the reasons' texts changed (they reach the pose message and the operator's
    page), a young fit matching exactly ``reloc_min_matched`` not confirmed (the bound is
    inclusive), the rival's distance taken along y alone, its heading difference not wrapped
    (3.1 vs −3.1 rad is 0.083 rad apart, not 6.2)."""
    young = transition(TrackState(), Relocalized(_track(confirmed=False)), RULES).state
    weak = transition(young, _fit(matched=0.54, young=True), RULES)
    assert weak.reason == "the relocalized pose is not confirmed: the scan matches 54%"
    unfit = transition(young, _fit(matched=0.95, young=True, unconfirmed=True), RULES)
    assert unfit.reason == "the relocalized pose is not confirmed: the last frame was not fitted"
    at_bar = transition(young, _fit(matched=RULES.reloc_min_matched, young=True), RULES)
    assert at_bar.status == "tracking" and at_bar.reason is None
    again = transition(_tracking_state(unconfirmed_frames=1), _fit(young=True, after_doubt=True), RULES)
    assert again.reason == "found again after an unconfirmed frame"
    here = np.array([1.01, 2.0, 3.1])
    rival = np.array([1.91, 3.2, -3.1])  # 0.9 m along x, 1.2 m along y: 1.50 m
    fit = Fitted(here, np.eye(3) * 1e-6, 1125, np.zeros(3), 0.9, 0.001, rival=rival)
    out = transition(_tracking_state(), fit, RULES)
    assert out.reason == "another pose 1.50 m away explains the scan as well"
    tr = out.state.track
    assert tr is not None
    dth = 2 * math.pi - 6.2
    np.testing.assert_allclose(tr.cov[2, 2], 1e-6 + dth**2, rtol=1e-9)
    np.testing.assert_allclose(tr.cov[0, 2], 0.9 * dth, rtol=1e-9)
