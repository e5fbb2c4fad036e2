"""PaperLocalizer: the whole phase 2 per frame, on surveyed and drawn rooms, and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2
from tests.helpers import paper as H

from roompose.core.methods import make_localizer
from roompose.core.paper_localizer import PaperLocalizer
from roompose.core.types import Scan
from roompose.sim import SensorModel, StaticTrajectory, builtin_room, simulate_frames

QUICK_BF = {"steps": (32, 32, 32), "span": (0.08, 0.08, math.radians(1.6))}


def _errors(loc: PaperLocalizer, frames: tuple) -> tuple[np.ndarray, list[str]]:
    errs, statuses = [], []
    for f in frames:
        loc.reset()
        est = loc.update(f.scan)
        statuses.append(est.status)
        if est.pose is not None:
            errs.append(np.abs(H.pose_error(est.pose.as_array(), f.truth_start.as_array())))
    return np.array(errs), statuses


@pytest.mark.parametrize(("method", "opts"), [
    ("bruteforce", QUICK_BF), ("montecarlo", {}), ("sgd", {}),
])
def test_surveyed_room_each_method(method: str, opts: dict) -> None:
    res, _ = H.surveyed()
    loc = PaperLocalizer(res.room, method, **opts)
    frames = H.static_frames(8, seed=51)
    errs, statuses = _errors(loc, frames)
    assert statuses.count("tracking") >= 7, statuses
    mean = errs.mean(axis=0)
    # The survey's own frame matches the truth to a few mm (see test_survey); the paper
    # reports 0.75-0.79 cm mean error.
    assert mean[0] < 0.006 and mean[1] < 0.006, mean
    assert mean[2] < math.radians(0.1), mean


def test_drawn_room_walls_only() -> None:
    loc = make_localizer(H.drawn_paper_room(), "sgd")
    assert isinstance(loc, PaperLocalizer)
    errs, statuses = _errors(loc, H.static_frames(8, seed=52))
    assert statuses.count("tracking") >= 7, statuses
    assert errs[:, :2].mean() < 0.003


def test_covariance_and_quality_are_reported() -> None:
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd")
    f = H.static_frames(1, seed=53)[0]
    est = loc.update(f.scan)
    assert est.status == "tracking" and est.covariance is not None
    assert (np.linalg.eigvalsh(est.covariance) > 0).all()
    assert 0.5 < est.quality <= 1.0 and est.matched_ratio > 0.9
    assert est.stamp_ms == f.scan.stamp_ms and est.method == "sgd"


@pytest.mark.parametrize(("method", "opts"), [("bruteforce", QUICK_BF), ("montecarlo", {})])
def test_covariance_is_consistent_with_the_true_error(method: str, opts: dict) -> None:
    """Planted bug (issue 18): the paper methods' covariance × 100 (every uncertainty 10× too
    wide) passed a 100× window on σ. Here the normalised estimation error squared over 40
    independent frames against the simulator's truth must fit χ²(3): × 3, × 100 or ÷ 100
    fail. Measured: mean NEES 2.66 (bruteforce) and 2.66 (Monte Carlo), σ_x ≈ 0.46 mm."""
    loc = PaperLocalizer(H.drawn_paper_room(), method, **opts)
    nees = []
    for f in H.static_frames(40, seed=61):
        loc.reset()
        est = loc.update(f.scan)
        assert est.status == "tracking" and est.pose is not None and est.covariance is not None
        d = H.pose_error(est.pose.as_array(), f.truth_start.as_array())
        nees.append(float(d @ np.linalg.solve(est.covariance, d)))
    lo, hi = chi2.ppf([0.005, 0.995], 3 * len(nees)) / len(nees)
    assert lo <= np.mean(nees) <= hi, (np.mean(nees), lo, hi)


def test_sgd_covariance_is_within_its_measured_optimiser_noise() -> None:
    """SGD shares the covariance of the other two, but its minibatch iterates stop a little off
    the optimum: measured mean NEES 6.8 over the same 40 frames (σ about 1.5× optimistic). The
    band [3.5, 14] holds that figure with margin and still fails × 3, ÷ 3, × 100 and ÷ 100."""
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd")
    nees = []
    for f in H.static_frames(40, seed=61):
        loc.reset()
        est = loc.update(f.scan)
        assert est.status == "tracking" and est.pose is not None and est.covariance is not None
        d = H.pose_error(est.pose.as_array(), f.truth_start.as_array())
        nees.append(float(d @ np.linalg.solve(est.covariance, d)))
    assert 3.5 <= np.mean(nees) <= 14.0, np.mean(nees)


def test_no_usable_frame_is_lost_with_a_reason() -> None:
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd")
    empty = Scan(ranges=np.full(1440, np.nan), angle_start=0.0, angle_step=2 * math.pi / 1440, stamp_ms=5)
    est = loc.update(empty)
    assert est.status == "lost" and est.pose is None
    assert est.reason is not None and "no usable frame" in est.reason
    # Garbage values never raise either.
    junk = Scan(ranges=np.array([np.inf, -1.0, 0.0, np.nan] * 360), angle_start=0.0,
                angle_step=2 * math.pi / 1440, stamp_ms=6)
    assert loc.update(junk).status == "lost"


def test_fewer_than_three_corners_visible() -> None:
    # In the middle of a 40 m corridor with an 8 m range the ends (and their corners) are out
    # of sight: the geometric step fails and says why; nothing is guessed.
    room = builtin_room("corridor")
    model = SensorModel(max_range=8.0)
    frames = simulate_frames(room, StaticTrajectory(np.array([[0.0, 0.0, 0.3]]), 1), 1, seed=3,
                             model=model)
    loc = PaperLocalizer(room, "sgd")
    est = loc.update(frames[0].scan)
    assert est.status == "lost" and est.pose is None
    assert est.reason is not None and "fewer than 3 corners" in est.reason


def test_frames_with_people_track_accurately_or_say_why() -> None:
    """With 4 people walking about most frames still track, to millimetres; the rest are lost
    with a reason and no pose. (The old version of this test passed with every frame lost.)"""
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd")
    tracked, lost = [], []
    for f in H.static_frames(8, seed=54, people=4):
        loc.reset()
        est = loc.update(f.scan)
        # The people are really in the scans: the foreground filter removed 70-209 points per
        # frame (measured).
        assert est.extras["people_points"] >= 50
        if est.status == "tracking":
            assert est.pose is not None
            err = H.pose_error(est.pose.as_array(), f.truth_start.as_array())
            tracked.append(math.hypot(err[0], err[1]))
        else:
            lost.append((est.status, est.pose, est.reason))
    # Measured: 5 of 8 tracking, errors 0.33-2.2 mm; 3 lost (no marker seen / 2 corners).
    assert len(tracked) >= 5, lost
    assert max(tracked) < 0.005, tracked
    for status, pose, reason in lost:
        assert status == "lost" and pose is None
        assert reason is not None and reason.startswith("no geometric pose: ")


def test_a_frame_full_of_people_is_lost_not_wrong() -> None:
    """25 people hide the room: the paper pipeline (measured) loses all 6 frames, and says why,
    rather than reporting a pose. Nothing raises."""
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd")
    for f in H.static_frames(6, seed=54, people=25):
        loc.reset()
        est = loc.update(f.scan)
        assert (est.status, est.pose, est.covariance) == ("lost", None, None)
        assert est.reason is not None and not est.reason.startswith("internal error")


def test_a_frame_the_pipeline_fails_on_is_lost_with_the_error_not_raised(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Bug caught (``update``'s guard): the frame's estimate built wrongly when the pipeline
    raises (no covariance slot: ``TypeError`` out of the guard itself), so one bad frame
    stopped the sensor's worker instead of reporting the frame ``lost`` with the error, its
    stamp and the method. The failure is planted: a real one would be a bug elsewhere."""
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd")
    frame = H.static_frames(1, seed=54)[0]

    def boom(scan: Scan) -> None:
        raise ValueError("planted")

    monkeypatch.setattr(loc, "_update", boom)
    est = loc.update(frame.scan)
    assert (est.status, est.pose, est.covariance, est.quality) == ("lost", None, None, 0.0)
    assert est.stamp_ms == int(frame.scan.stamp_ms) and est.method == "sgd"
    assert est.reason == "internal error: ValueError: planted"


def test_prior_carries_the_track_through_a_cornerless_frame() -> None:
    room = builtin_room("corridor")
    model = SensorModel(max_range=8.0)
    truth = np.array([[1.0, 0.2, 0.3]])
    frames = simulate_frames(room, StaticTrajectory(truth, 1), 1, seed=4, model=model)
    loc = PaperLocalizer(room, "sgd")
    loc.set_initial_pose(1.03, 0.18, 0.31)
    est = loc.update(frames[0].scan)
    assert est.pose is not None
    # Across the corridor the pose is well determined; along it the walls say nothing, so the
    # prior's x survives — what matters is that no exception escaped and y/theta are right.
    assert abs(est.pose.y - 0.2) < 0.01 and abs(est.pose.theta - 0.3) < 0.01


def test_mounted_sensor_reports_the_vehicle_pose() -> None:
    from roompose.core import geom

    mount = np.array([0.8, -0.3, 0.5])  # sensor 0.8 m ahead, 0.3 m right, turned 0.5 rad
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd", mount=tuple(mount))
    f = H.static_frames(1, seed=55)[0]
    est = loc.update(f.scan)
    assert est.pose is not None and est.covariance is not None
    vehicle = geom.compose(f.truth_start.as_array(), geom.inverse(mount))
    err = H.pose_error(est.pose.as_array(), vehicle)
    assert math.hypot(err[0], err[1]) < 0.005 and abs(err[2]) < 0.002
    # The lever arm makes the vehicle's position less certain than the sensor's.
    plain = PaperLocalizer(H.drawn_paper_room(), "sgd").update(f.scan)
    assert plain.covariance is not None
    assert np.trace(est.covariance[:2, :2]) > np.trace(plain.covariance[:2, :2])
