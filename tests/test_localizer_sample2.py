"""Localizer tests for survivors of the issue-18 mutation sample (seed 419625).

Each test pins one user-visible behaviour of the default localizer (or of the paper method,
``PaperLocalizer``) that a surviving mutant changed; the docstrings name the bug each catches.
Scenes are small and hand-built (the box hall and the L-shaped room of
``tests.helpers.localize``, a wall-only corridor) so the file stays cheap.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np
import pytest
from tests.helpers import paper as H
from tests.helpers.localize import PERIOD_MS, box_hall, lshape, make_scan

from roompose.core.localizer import Localizer
from roompose.core.methods import FrameLocalizer
from roompose.core.paper_localizer import PaperLocalizer
from roompose.core.room import Room, parse_room
from roompose.core.types import FloatArray
from roompose.sim import SensorModel, StaticTrajectory, builtin_room, simulate_frames


def test_initial_pose_defaults_are_the_documented_ones() -> None:
    """``set_initial_pose(x, y, theta)`` without sigmas means 0.25 m and 0.1 rad: the defaults
    of the ``FrameLocalizer`` protocol and of the API's ``POST /sensors/{id}/initial-pose``
    (the MQTT bridge calls it without sigmas). The position sigma sets the search around the
    pose (3σ) and the prior's weight.

    Bug it catches: another default (1.25 m) - an operator's pose given without sigmas is
    searched ±3.75 m instead of ±0.75 m, so a look-alike place metres away can win."""
    loc = Localizer(box_hall(), field_res=0.05)
    loc.set_initial_pose(3.0, 2.0, 0.3)
    ini = loc.state.initial
    assert ini is not None
    assert (ini.sigma_xy_m, ini.sigma_theta_rad) == (0.25, 0.1)
    proto = inspect.signature(FrameLocalizer.set_initial_pose).parameters
    assert (proto["sigma_xy"].default, proto["sigma_theta"].default) == (0.25, 0.1)


def test_the_paper_methods_truncation_option_is_taken() -> None:
    """``cap`` (the truncation of the alignment error, m) is one of ``PaperLocalizer``'s
    documented options: passed, it is used, not refused.

    Bug it catches: the option read under another key - ``PaperLocalizer(room, cap=0.08)``
    raised ``unknown PaperLocalizer options: cap`` (a room's method options from the API
    failed to build a localizer), and the 5 cm default could never be changed."""
    loc = PaperLocalizer(H.drawn_paper_room(), "sgd", cap=0.08)
    assert loc.cap == 0.08
    assert PaperLocalizer(H.drawn_paper_room(), "sgd").cap == 0.05


def test_without_a_corner_model_the_rule_test_is_no_fallback() -> None:
    """A room without a corner model gets its corners from the rule test alone, so
    ``extras["rule_fallback"]`` (the rule test had to help the MLP) is 0 on every frame: on a
    drawn hall's frame that tracks, and on a frame in the middle of a 40 m corridor whose ends
    are out of the sensor's 8 m reach (fewer than 3 corners, lost with that reason).

    Bug it catches: the fallback test as "no model *or* fewer than 3 corners" - a model-less
    room's cornerless frames reported as MLP fallbacks (a dashboard counting them blames a
    network the room does not have), and a room with a model merged the rule test's corners
    into the network's on every frame."""
    hall = H.drawn_paper_room()
    assert hall.corner_model is None
    est = PaperLocalizer(hall, "sgd").update(H.static_frames(1, seed=53)[0].scan)
    assert est.status == "tracking"
    assert est.extras["corners"] >= 3.0 and est.extras["rule_fallback"] == 0.0
    corridor = builtin_room("corridor")
    assert corridor.corner_model is None
    frames = simulate_frames(corridor, StaticTrajectory(np.array([[0.0, 0.0, 0.3]]), 1), 1, seed=3,
                             model=SensorModel(max_range=8.0))
    est = PaperLocalizer(corridor, "sgd").update(frames[0].scan)
    assert est.status == "lost" and est.reason is not None and "fewer than 3 corners" in est.reason
    assert est.extras["corners"] < 3.0 and est.extras["rule_fallback"] == 0.0


def _aisle() -> Room:
    """Two parallel 60 m walls 2.4 m apart and no end walls: a scan pins y and the heading,
    never x."""
    return parse_room({"format": "roompose.room/1", "name": "aisle",
                       "walls": [{"polyline": [[-30.0, -1.2], [30.0, -1.2]]},
                                 {"polyline": [[-30.0, 1.2], [30.0, 1.2]]}]})


def test_along_an_aisle_the_initial_pose_carries_its_own_sigma() -> None:
    """In an aisle the scan says nothing along it, so the relocalized pose's x is the
    operator's initial pose and its x variance is exactly the prior's, σ² (0.25 m² for
    σ = 0.5 m; the sandwich estimate's small-sample factor n/(n − 3) adds 0.2 %); y and the
    heading come from the scan, to a fraction of a millimetre.

    Bug it catches: the prior's information along x built as σ⁻³ instead of σ⁻² - the aisle
    pose claimed a 0.35 m standard deviation for a 0.5 m guess (half the variance), so the
    client trusts an operator's rough pose more than the operator did."""
    room = _aisle()
    loc = Localizer(room, field_res=0.05)
    truth = np.array([2.0, 0.3, 0.2])
    loc.set_initial_pose(2.1, 0.3, 0.2, sigma_xy=0.5, sigma_theta=0.05)
    est = loc.update(make_scan(room, truth, np.random.default_rng(3)))
    assert (est.status, est.reason) == ("initializing", "global relocalization")
    assert est.pose is not None and est.covariance is not None
    assert est.pose.x == pytest.approx(2.1, abs=1e-6)
    assert abs(est.pose.y - 0.3) < 1e-3 and abs(est.pose.theta - 0.2) < 1e-3
    assert est.covariance[0, 0] == pytest.approx(0.5**2, rel=0.01)
    assert est.covariance[1, 1] < 1e-6


def _err(est: Any, truth: FloatArray) -> tuple[float, float]:
    assert est.pose is not None
    return (math.hypot(est.pose.x - float(truth[0]), est.pose.y - float(truth[1])),
            abs(math.remainder(est.pose.theta - float(truth[2]), 2 * math.pi)))


def test_a_turn_that_ends_between_two_scans_is_tracked() -> None:
    """The vehicle turns on the spot at 1 rad/s for five scans, then stands: the prediction
    runs 7° ahead of the first still scan, so that frame is a surprise, and the joint fit also
    starts from the motion without the turn (the last pose advanced by the twist's
    translation only). The frame is ``tracking`` to the millimetre against the ray-cast truth
    (measured: 1.9 mm, 0.03°), and so is the one after.

    Bug it catches: the turn-free hypothesis advanced over no time (``dt`` lost) - the
    localizer raised ``TypeError`` out of ``update`` on the first scan after every turn,
    taking the sensor's worker down."""
    room = lshape()
    rng = np.random.default_rng(7)
    loc = Localizer(room, field_res=0.05)
    pose = np.array([3.0, 2.5, 0.0])
    loc.set_initial_pose(3.0, 2.5, 0.0, 0.02, 0.01)
    turn = np.array([0.0, 0.0, 1.0])
    for k in range(5):
        est = loc.update(make_scan(room, pose, rng, twist=turn, stamp_ms=PERIOD_MS * k))
        if k > 0:
            assert est.status == "tracking"
        pose = pose + turn * (PERIOD_MS / 1000.0)
    for k in (5, 6):
        est = loc.update(make_scan(room, pose, rng, stamp_ms=PERIOD_MS * k))
        assert est.status == "tracking"
        dxy, dth = _err(est, pose)
        assert dxy < 0.005 and dth < math.radians(0.1)


def test_a_loose_prediction_fits_at_most_seed_candidates_seeds(monkeypatch: pytest.MonkeyPatch) -> None:
    """A prediction looser than ``seed_std_m`` also fits the seeding search's best
    candidates, ``seed_candidates`` of them (3): per frame the prediction's own fit and three
    seeds are scored. In the aisle every candidate along it scores alike, so the search always
    has more than three to give; the frames after an operator's 0.5 m pose are seeded.

    Bug it catches: the search's own default (6) used instead of the option - twice the seed
    fits on every frame of a loose track (after an initial pose, with odometry over metres,
    a young track), and an operator lowering ``seed_candidates`` to save CPU changed nothing."""
    scored: list[int] = []
    real = Localizer._seed_score

    def counting(f: Any, pred: FloatArray, pcov: FloatArray) -> float:
        scored[-1] += 1
        return real(f, pred, pcov)

    monkeypatch.setattr(Localizer, "_seed_score", staticmethod(counting))
    room = _aisle()
    loc = Localizer(room, field_res=0.05)
    assert loc.options.tracking.seed_candidates == 3
    loc.set_initial_pose(2.1, 0.3, 0.2, sigma_xy=0.5, sigma_theta=0.05)
    rng = np.random.default_rng(3)
    for k in range(3):
        scored.append(0)
        loc.update(make_scan(room, np.array([2.0, 0.3, 0.2]), rng, stamp_ms=PERIOD_MS * k))
    # The first frame is relocalized (no prediction to seed); the next two are seeded.
    assert scored == [0, 4, 4]
