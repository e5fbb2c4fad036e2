"""The paper's optimisers (core.align.paper): brute force, Monte Carlo, SGD; field and profiles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.helpers import paper as H

from roompose.core.align import paper as A
from roompose.core.scanpoints import scan_to_points

# The paper's 64³ grid over ±16 cm / ±3.2° has the same step as this 32³ grid over half the
# span; the smaller one keeps the test quick.
BF = {"steps": (32, 32, 32), "span": (0.08, 0.08, math.radians(1.6))}
START = np.array([0.03, -0.025, math.radians(0.8)])  # a typical geometric-pose error


@pytest.fixture(scope="module")
def field() -> A.ReferenceField:
    pts, nrm = A.sample_segments(H.paper_room().segments(), 0.01)
    return A.build_field(pts, nrm)


def _run(field: A.ReferenceField, method: str, n: int, seed: int) -> tuple[np.ndarray, list[A.AlignResult]]:
    errs, results = [], []
    for f in H.static_frames(n, seed=seed):
        truth = f.truth_start.as_array()
        pts = scan_to_points(f.scan).xy
        if method == "bruteforce":
            r = A.bruteforce(field, pts, truth + START, **BF)  # type: ignore[arg-type]
        elif method == "montecarlo":
            r = A.montecarlo(field, pts, truth + START, seed=seed)
        else:
            r = A.sgd(field, pts, truth + START, seed=seed)
        errs.append(np.abs(H.pose_error(r.pose, truth)))
        results.append(r)
    return np.array(errs), results


@pytest.mark.parametrize(("method", "limit_xy", "limit_theta"), [
    ("bruteforce", 0.002, math.radians(0.03)),
    ("montecarlo", 0.006, math.radians(0.08)),
    ("sgd", 0.002, math.radians(0.03)),
])
def test_mean_error_over_static_poses(field: A.ReferenceField, method: str, limit_xy: float,
                                      limit_theta: float) -> None:
    errs, results = _run(field, method, 10, seed=41)
    mean = errs.mean(axis=0)
    assert mean[0] < limit_xy and mean[1] < limit_xy, mean
    assert mean[2] < limit_theta, mean
    for r in results:
        assert r.inlier_ratio > 0.9
        assert r.error < 0.02  # ~ the 12 mm range noise
        w = np.linalg.eigvalsh(r.covariance)
        assert (w > 0).all()
        # The reported uncertainty is millimetres, like the paper's profiles.
        assert 1e-4 < math.sqrt(r.covariance[0, 0]) < 0.01


def test_profiles_have_their_minimum_at_the_pose(field: A.ReferenceField) -> None:
    _, results = _run(field, "bruteforce", 3, seed=42)
    for r in results:
        for name in ("x", "y", "theta"):
            offs, err = r.profiles[name]
            assert len(offs) == len(err) == 21
            k = int(np.argmin(err))
            assert abs(k - 10) <= 1, (name, err)
            # A bowl: the ends are clearly worse than the middle.
            assert err[0] > err[10] and err[-1] > err[10]
        assert r.surface is not None and r.surface.shape == BF["steps"]
        assert r.evaluations >= 32**3


def test_bruteforce_flags_an_optimum_on_the_grid_edge(field: A.ReferenceField) -> None:
    f = H.static_frames(1, seed=43)[0]
    truth = f.truth_start.as_array()
    pts = scan_to_points(f.scan).xy
    r = A.bruteforce(field, pts, truth + np.array([0.3, 0.0, 0.0]), steps=(8, 8, 8),
                     span=(0.1, 0.1, 0.01))
    assert r.at_edge


def test_field_residual_is_the_point_to_line_distance(field: A.ReferenceField) -> None:
    rng = np.random.default_rng(7)
    # Points near the left wall x = -5.35, away from corners and the marker.
    p = np.column_stack([-5.35 + rng.uniform(-0.1, 0.1, 200), rng.uniform(-3.5, 3.5, 200)])
    np.testing.assert_allclose(field.lookup(p), np.abs(p[:, 0] + 5.35), atol=2e-5)
    # Far from every wall the residual is (about) the distance, so it saturates the cap.
    assert (field.lookup(np.array([[0.0, 0.0]])) > 3.0).all()


def test_truncation_ignores_returns_that_are_not_the_room(field: A.ReferenceField) -> None:
    f = H.static_frames(1, seed=44)[0]
    truth = f.truth_start.as_array()
    pts = scan_to_points(f.scan).xy
    # A third of the points replaced by clutter half a metre in front of the sensor.
    rng = np.random.default_rng(8)
    clutter = pts.copy()
    k = rng.choice(len(pts), len(pts) // 3, replace=False)
    clutter[k] *= 0.5 / np.hypot(clutter[k, 0], clutter[k, 1])[:, None]
    r = A.sgd(field, clutter, truth + START)
    assert np.hypot(*H.pose_error(r.pose, truth)[:2]) < 0.005
    assert 0.55 < r.inlier_ratio < 0.75
