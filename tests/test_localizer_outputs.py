"""The default localizer's outputs, frame by frame, on the small box hall: what each estimate
reports (pose frame, stamp, method, covariance, status and reason) on the paths a frame can take
(relocalized, tracked, coasted, rejected and found again, after a gap), and the small
numerical pieces behind them. Every case runs a handful of frames of a hand-built hall."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.helpers.localize import (
    HALL_TRUTH,
    PERIOD_MS,
    blind,
    box_hall,
    make_scan,
    position_error_m,
    tracked_localizer,
)

from roompose.core.geom import compose, inverse
from roompose.core.localizer import Localizer, LocalizerOptions, _inv3_rows
from roompose.core.room import Room, parse_room
from roompose.core.track_state import Track
from roompose.core.types import Pose2D, PoseEstimate
from roompose.errors import ConfigError


@pytest.fixture(scope="module")
def hall() -> Room:
    return box_hall()


def test_options_given_both_ways_are_refused_with_the_reason(hall: Room) -> None:
    """A caller passing ``options=`` and flat names at once gets a ConfigError that says so
    (not a silent choice of one of them). Bug it catches: a garbled or wrong message, which
    leaves the operator guessing what is wrong with the configuration."""
    with pytest.raises(ConfigError) as err:
        Localizer(hall, options=LocalizerOptions(), field_res=0.05)
    assert str(err.value) == "pass the localizer options as LocalizerOptions or as names, not both"


def test_the_pose_is_the_vehicles_through_the_mount(hall: Room) -> None:
    """With the sensor mounted off the vehicle's origin (every component non-zero: 0.4 m
    forward, 0.2 m right, turned 0.5 rad), the reported pose is the vehicle's, T_room_sensor ⊕
    T_vehicle_sensor⁻¹, on the relocalized and on the tracked frame. Bug it catches: the
    mounting transform skipped, so a client steering by the pose drives the sensor's position
    (0.45 m and half a radian off) instead of the vehicle's."""
    mount = (0.4, -0.2, 0.5)
    loc = Localizer(hall, field_res=0.05, mount=mount)
    vehicle = compose(HALL_TRUTH, inverse(np.array(mount)))
    rng = np.random.default_rng(2)
    for k, status in enumerate(["initializing", "tracking"]):
        est = loc.update(make_scan(hall, HALL_TRUTH, rng, sigma=0.005, stamp_ms=PERIOD_MS * k))
        assert est.status == status and est.pose is not None
        assert position_error_m(est.pose, vehicle) < 0.003
        assert abs(math.remainder(est.pose.theta - float(vehicle[2]), 2 * math.pi)) < 0.002


def test_a_tracked_frame_names_its_method_and_stamp(hall: Room) -> None:
    """Every estimate says which localizer produced it (``method`` "default", which the service
    reports per frame and the benches group by) and the frame's stamp. Bug it catches: a wrong
    method name, so a client comparing methods files the default's frames under another."""
    loc, _ = tracked_localizer(hall, frames=2)
    est = loc.update(make_scan(hall, HALL_TRUTH, np.random.default_rng(3), stamp_ms=250))
    assert est.status == "tracking"
    assert est.method == "default"
    assert est.stamp_ms == 250


def test_a_coasted_frame_carries_its_stamp_and_the_predicted_covariance(hall: Room) -> None:
    """A blind frame right after a relocalization coasts on the constant-velocity prediction:
    its estimate has the frame's stamp, and its covariance is the last fit's grown by the
    acceleration model and by the unknown velocity of a fresh track, isotropic in x and y
    (``initial_speed_sigma``, here 0.5 m/s): C + diag(q_a + v²dt², q_a + v²dt², q_ω), with
    q_a = (½ a dt²)² + min_position_noise, q_ω = (½ α dt²)² + min_heading_noise. Bugs it
    catches: a coasted pose without its stamp (a client cannot tell how old it is), and the
    fresh track's velocity variance wrong along one axis (1 (m/s)² instead of v² along x), so
    the prediction claims a different spread than the options say."""
    v = 0.5
    loc, _ = tracked_localizer(hall, frames=1, initial_speed_sigma=v)
    tr = loc.state.track
    assert tr is not None and tr.vel_var is None  # a fresh track: the initial speed σ holds
    stamp = 125
    est = loc.update(blind(make_scan(hall, HALL_TRUTH, np.random.default_rng(4), stamp_ms=stamp)))
    assert est.status == "coasting" and est.reason == "too few valid returns (8)"
    assert est.stamp_ms == stamp
    p = loc.options.prediction
    dt = (stamp - tr.stamp_ms) / 1000.0
    qa = (0.5 * p.accel_sigma * dt * dt) ** 2 + p.min_position_noise_m2
    qw = (0.5 * p.alpha_sigma * dt * dt) ** 2 + p.min_heading_noise_rad2
    expected = tr.cov + np.diag([qa + v * v * dt * dt, qa + v * v * dt * dt, qw])
    assert est.covariance is not None
    np.testing.assert_allclose(est.covariance, expected, rtol=1e-12, atol=0.0)


def test_a_fit_that_jumps_is_rejected_and_the_frame_relocalized_with_the_reason(hall: Room) -> None:
    """With the jump bound at max(3 cm, 1σ of the prediction) (``max_jump_xy``,
    ``jump_sigmas``), a vehicle moved 10 cm between two frames (a bump) is not tracked: the fit
    leaves the prediction by more than the bound, and the same-frame search finds the new pose,
    reported ``relocalizing`` with the rejection's reason. Bug it catches: a wrong reason, so
    the operator cannot tell a jump from a bad match."""
    loc, _ = tracked_localizer(hall, frames=4, max_jump_xy=0.03, jump_sigmas=1.0)
    moved = HALL_TRUTH + np.array([0.07, 0.07, 0.0])
    est = loc.update(make_scan(hall, moved, np.random.default_rng(1), stamp_ms=500))
    assert est.status == "relocalizing"
    assert est.reason == "relocalized after a rejected fit: the fit jumped away from the prediction"
    assert position_error_m(est.pose, moved) < 0.003


def test_a_fit_against_the_odometry_is_relocalized_with_the_reason(hall: Room) -> None:
    """The wheels say the vehicle moved 0.15 m while the scan shows it where it was (a wheel
    slip): the tracking fit lands on the scan's pose, outside the odometry's χ² gate, and is
    rejected; the same-frame search finds that pose, and it is held to the same odometry gate
    (``_confirm_relocalized``), which it fails too, so it is reported ``relocalizing``, not
    ``tracking``, with the rejection's reason; ``odometry_disagree_frames`` counts that frame
    once, and the next frame, which agrees with the wheels again (they stay at 0.15 m), resets
    it. Bugs it catches: a wrong reason, the confirmation check crashing (a TypeError out of
    ``update``) when handed no prediction covariance, and one frame counted as two
    disagreements (the operator's "wheels and scans parting ways" figure doubled)."""
    still = Pose2D(0.0, 0.0, 0.0)
    loc, _ = tracked_localizer(hall, frames=3, odom=still)
    est = loc.update(make_scan(hall, HALL_TRUTH, np.random.default_rng(5), stamp_ms=375),
                     odom=Pose2D(0.15, 0.0, 0.0))
    assert est.status == "relocalizing"
    assert est.reason == "relocalized after a rejected fit: the fit disagrees with the odometry"
    assert position_error_m(est.pose, HALL_TRUTH) < 0.003
    # One frame the odometry contradicted, though two of its fits were held to it (found
    # under mutation testing: the count went up by two).
    assert est.extras["odometry_disagree_frames"] == 1.0
    nxt = loc.update(make_scan(hall, HALL_TRUTH, np.random.default_rng(7), stamp_ms=500),
                     odom=Pose2D(0.15, 0.0, 0.0))
    assert nxt.status == "tracking" and nxt.extras["odometry_disagree_frames"] == 0.0


def test_after_a_blind_frame_and_a_gap_the_pose_is_found_again_but_not_vouched_for(hall: Room) -> None:
    """A blind frame (coasted: the track becomes doubtful), then 2 s without frames: the gap
    search around the last pose finds the vehicle, and the frame is ``relocalizing`` with
    "found again after an unconfirmed frame" (the next frame confirms it), then ``tracking``.
    Bug it catches: that path crashing (a TypeError out of ``update``) or reported as
    ``tracking`` at once."""
    loc, _ = tracked_localizer(hall, frames=3)
    rng = np.random.default_rng(6)
    unfitted = loc.update(blind(make_scan(hall, HALL_TRUTH, rng, stamp_ms=375)))
    assert unfitted.status == "coasting"
    tr = loc.state.track
    assert tr is not None and tr.doubtful
    est = loc.update(make_scan(hall, HALL_TRUTH, rng, stamp_ms=2375))
    assert est.status == "relocalizing"
    assert est.reason == "found again after an unconfirmed frame"
    assert position_error_m(est.pose, HALL_TRUTH) < 0.003
    nxt = loc.update(make_scan(hall, HALL_TRUTH, rng, stamp_ms=2500))
    assert nxt.status == "tracking"


def test_inv3_rows_is_the_inverse_of_a_general_matrix() -> None:
    """The adjugate inverse used by the pose/twist consistency step (I + K/dt is not
    symmetric) against numpy's, on a matrix with every entry distinct and non-zero, and its
    singular fallback (the pseudo-inverse). Bug it catches: a sign or index slip in one
    cofactor, which bends the consistent pose of every moving frame."""
    rows = [[2.0, -0.7, 0.3], [0.4, 1.5, -0.9], [-1.1, 0.6, 3.2]]
    out = _inv3_rows(rows)
    np.testing.assert_allclose(out, np.linalg.inv(np.array(rows)), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(out @ np.array(rows), np.eye(3), atol=1e-14)
    singular = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.5, -1.0, 2.0]]
    np.testing.assert_allclose(_inv3_rows(singular), np.linalg.pinv(np.array(singular)), atol=1e-14)


def test_the_velocity_variance_keeps_the_prior_along_what_the_scan_did_not_see(hall: Room) -> None:
    """``_update_vel_var`` in a corridor at 45°: the fit pinned the position across the
    corridor (u⊥) and left it to the prior along it (u). Along u the velocity variance stays
    the prior's (v²) plus the acceleration term; across it is the finite difference of two
    pinned poses: with s = the posterior's and p = the prior's variance across, the kept share
    k = s/p, and the variance k²v² + (1−k)²(s + c)/dt² + (a dt)², c the last pose's variance
    across. All in the corridor's frame, rotated by 45° (so the 2x2 matrices have off-diagonal
    terms). Bug it catches: a sign slip in one off-diagonal of the gain, which mixes the
    corridor's unobserved along-direction into the across variance (the prediction then
    claims to know the lateral velocity far worse, or better, than the scans showed)."""
    loc = Localizer(hall, field_res=0.05)
    v = loc.options.prediction.initial_speed_sigma
    dt = 0.125
    acc = (loc.options.prediction.accel_sigma * dt) ** 2
    c45 = math.sqrt(0.5)
    rot = np.array([[c45, -c45, 0.0], [c45, c45, 0.0], [0.0, 0.0, 1.0]])  # columns: u, u⊥, θ

    def room_frame(along: float, across: float, heading: float) -> np.ndarray:
        out: np.ndarray = rot @ np.diag([along, across, heading]) @ rot.T
        return out

    p_along, p_across, s_across, c_across = 0.04, 0.02, 1e-6, 2e-6
    pcov = room_frame(p_along, p_across, 1e-4)
    post = room_frame(p_along, s_across, 1e-6)  # along u the posterior is the prior
    tr = Track(np.array([3.0, 2.0, 0.785]), room_frame(0.03, c_across, 1e-6), 1000)
    out = loc._update_vel_var(tr, pcov, post, dt)
    k = s_across / p_across
    expected = rot[:2, :2] @ np.diag([
        v * v + acc, k * k * v * v + (1 - k) ** 2 * (s_across + c_across) / dt**2 + acc,
    ]) @ rot[:2, :2].T
    np.testing.assert_allclose(out, expected, rtol=1e-9, atol=0.0)


def _twins(frames: list[int]) -> tuple[Localizer, list[tuple[np.ndarray, PoseEstimate]]]:
    """A bare 10 m x 7 m hall centred on the origin (symmetric under a half turn about its
    centre: the sensor at (x, y, θ) sees what it sees at (−x, −y, θ+π)), started from an
    initial pose that breaks the tie, then scans with the given stamps; each frame's (twin
    spread, estimate)."""
    room = parse_room({"format": "roompose.room/1", "name": "rect",
                       "walls": [[[-5, -3.5], [5, -3.5], [5, 3.5], [-5, 3.5]]]})
    truth = np.array([2.0, 1.0, 0.3])
    loc = Localizer(room, field_res=0.05)
    loc.set_initial_pose(float(truth[0]), float(truth[1]), float(truth[2]), 0.05, 0.02)
    rng = np.random.default_rng(1)
    out = []
    for stamp in frames:
        est = loc.update(make_scan(room, truth, rng, stamp_ms=stamp))
        tr = loc.state.track
        assert tr is not None and est.pose is not None
        spread = np.zeros(3) if not tr.rivals else tr.rivals[0] - est.pose.as_array()
        spread[2] = math.remainder(float(spread[2]), 2 * math.pi)
        out.append((spread, est))
    return loc, out


def test_a_twin_within_reach_goes_into_the_covariance_and_the_frame_coasts() -> None:
    """A source without a clock (the second frame has the first one's stamp) leaves only the
    scan to go by: the search over the room finds the half-turn twin (−2, −1, 0.3−π) as good,
    so the frame is ``coasting`` with that reason, the nearer pose is kept, and the reported
    covariance holds the spread between the two (it is the fit's own, below 1e-5, plus
    spread·spreadᵀ: 16 m² in x, 4 m² in y). The next frame, 125 ms later, is fitted from
    that loose prediction, whose seeded search finds the twin again: coasting again, the
    covariance again spread·spreadᵀ plus a positive-definite own part (the fit's, with that
    loose prior). Bugs they catch: the reported covariance without the spread (a
    client trusting a millimetre ellipse on a pose that may be 4.5 m off), and the tracking
    path's rival check crashing out of ``update``."""
    _, frames = _twins([0, 0, 125])
    assert frames[0][1].status == "initializing"
    for spread, est in frames[1:]:
        assert est.status == "coasting"
        assert est.reason == "another pose 4.47 m away explains the scan as well"
        assert position_error_m(est.pose, np.array([2.0, 1.0])) < 0.003
        # A half turn: the heading's spread is ±π, either sign the same twin.
        np.testing.assert_allclose([spread[0], spread[1], abs(spread[2])], [-4.0, -2.0, math.pi], atol=0.005)
        assert est.covariance is not None
        own = est.covariance - np.outer(spread, spread)
        assert np.all(np.linalg.eigvalsh(own) > 0.0)  # the fit's own covariance on top
    # The gap frame's fit has no prior: its own covariance is the scan's, microscopic.
    own = frames[1][1].covariance - np.outer(frames[1][0], frames[1][0])
    assert np.all(np.abs(own) < 1e-5)


def test_a_nearly_singular_prediction_is_still_fitted() -> None:
    """The frame right after the twins' frame, 1 ms later: its prediction's covariance is the
    spread's rank-one 30 m² plus microscopic process noise (1 ms of it), singular to the 3x3
    solver's tolerance, so the fit's prior takes the regularised inverse. The frame is fitted
    and reported: ``coasting``, the position along the twins' axis left as uncertain as it
    is. Bug it catches: the regularised inverse called without its floor, a TypeError out of
    ``update`` on such a frame."""
    _, frames = _twins([0, 0, 1])
    est = frames[2][1]
    assert est.status == "coasting"
    assert est.reason == "the scan leaves the position uncertain to 4.43 m along its weakest axis"
    assert position_error_m(est.pose, np.array([2.0, 1.0])) < 0.003


def test_a_tracked_fit_that_lost_half_its_match_gives_way_to_a_better_pose_nearby() -> None:
    """A 3.5 m x 2.5 m room (a box in one corner) seen from its middle, then from 1 m further
    along x: the tracking fit stays in the prediction's basin (the long walls still match, the
    end walls do not: 48 % of the points, enough to pass validation, under 0.75 × the last
    frame's 99 %). That drop makes the frame searched around the prediction, which finds the
    new pose matching 99 %: it replaces the fit, reported ``relocalizing`` with both shares,
    and the next frame tracks from it. Bug it catches: the better pose refused (its search
    result read as ambiguous the wrong way round), so the frame is reported ``tracking`` 1 m
    off."""
    room = parse_room({"format": "roompose.room/1", "name": "narrow",
                       "walls": [[[0, 0], [3.5, 0], [3.5, 2.5], [0, 2.5]],
                                 [[0.0, 0.0], [0.5, 0.0], [0.5, 0.4], [0, 0.4]]]})
    start = np.array([1.75, 1.25, 0.0])
    moved = start + np.array([1.0, 0.0, 0.0])
    loc = Localizer(room, field_res=0.05)
    rng = np.random.default_rng(1)
    for k in range(4):
        est = loc.update(make_scan(room, start, rng, stamp_ms=PERIOD_MS * k))
    assert est.status == "tracking" and position_error_m(est.pose, start) < 0.003
    est = loc.update(make_scan(room, moved, rng, stamp_ms=500))
    assert est.status == "relocalizing"
    assert est.reason == "relocalized: the tracked fit matched 48%, this pose 99%"
    assert position_error_m(est.pose, moved) < 0.003
    nxt = loc.update(make_scan(room, moved, rng, stamp_ms=625))
    assert nxt.status == "tracking" and position_error_m(nxt.pose, moved) < 0.003
