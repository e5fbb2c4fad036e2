"""The robust Gauss–Newton fit on its own: convergence, robustness, prior, matched ratio."""

from __future__ import annotations

import math

import numpy as np
from tests.helpers.localize import corridor, inside_poses, lshape, make_scan, people_segments

from roompose.core.align import gn
from roompose.core.fields import build_field
from roompose.core.scanpoints import scan_to_points
from roompose.core.uncertainty import crlb


def test_converges_from_a_rough_prior() -> None:
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(1)
    errs = []
    for pose in inside_poses(room, 10, rng):
        sp = scan_to_points(make_scan(room, pose, rng))
        init = pose + np.array([0.08, -0.06, math.radians(2.0)])
        res = gn.fit(field, sp.xy, init, ranges=sp.ranges)
        errs.append(np.hypot(*(res.pose[:2] - pose[:2])))
        assert res.matched_ratio > 0.95
        assert abs(math.remainder(res.pose[2] - pose[2], 2 * math.pi)) < math.radians(0.05)
    assert max(errs) < 0.003


def test_people_are_down_weighted_and_counted() -> None:
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(2)
    pose = np.array([4.0, 2.5, 0.3])
    crowd = people_segments(np.array([[5.0, 2.5], [3.0, 3.5], [4.5, 1.2], [3.3, 1.8]]))
    sp = scan_to_points(make_scan(room, pose, rng, extra_segments=crowd))
    res = gn.fit(field, sp.xy, pose + np.array([0.03, 0.03, 0.01]), ranges=sp.ranges)
    assert res.matched_ratio < 0.9  # the people are not on any wall ...
    assert np.hypot(*(res.pose[:2] - pose[:2])) < 0.003  # ... and do not pull the pose


def test_empirical_spread_matches_the_cramer_rao_bound() -> None:
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(3)
    pose = np.array([3.0, 3.0, 1.0])
    est, bounds, covs = [], [], []
    for _ in range(60):
        sp = scan_to_points(make_scan(room, pose, rng))
        res = gn.fit(field, sp.xy, pose, ranges=sp.ranges)
        est.append(res.pose - pose)
        bounds.append(np.diag(crlb(res.crlb_information)))
        covs.append(np.diag(res.covariance))
    spread = np.std(np.array(est), axis=0)
    bound = np.sqrt(np.mean(bounds, axis=0))
    own = np.sqrt(np.mean(covs, axis=0))
    assert np.all(spread < 1.5 * bound)
    assert np.all(spread > 0.6 * bound)
    assert np.all((own > 0.6 * spread) & (own < 1.6 * spread))


def test_prior_holds_the_unconstrained_direction() -> None:
    room = corridor()
    field = build_field(room, res=0.05)
    rng = np.random.default_rng(4)
    pose = np.array([0.0, 0.1, 0.05])
    scan = make_scan(room, pose, rng)
    keep = scan.ranges < 8.0  # the corridor's ends are out of reach
    sp = scan_to_points(scan)
    sel = keep[sp.index]
    init = pose + np.array([0.3, 0.02, 0.01])
    prior = (init.copy(), np.diag([1 / 0.2**2, 1 / 0.2**2, 1 / 0.1**2]))
    res = gn.fit(field, sp.xy[sel], init, ranges=sp.ranges[sel], prior=prior)
    assert abs(res.pose[0] - init[0]) < 0.01  # x stays at the prior
    assert abs(res.pose[1] - pose[1]) < 0.003  # y is measured


def test_a_small_scan_anneals_from_a_wide_start() -> None:
    """A 180-beam scan (no subsampling needed) fitted from a search candidate 3° and 15 cm
    off with a wide start scale. Bug it catches: a scan below the subsampling size started
    straight at the final 6 cm scale, where most of its points lie beyond the Tukey window;
    the first step was then tiny, counted as the solution, and the fit stayed in the start's
    basin (on a real 181-beam log: 64 of 108 points matched against 82 from the true pose)."""
    room = lshape()
    field = build_field(room, res=0.02)
    rng = np.random.default_rng(11)
    for pose in inside_poses(room, 6, rng):
        sp = scan_to_points(make_scan(room, pose, rng, beams=180, fov=math.pi))
        init = pose + np.array([0.12, -0.09, math.radians(3.0)])
        res = gn.fit(field, sp.xy, init, scale_start=0.3, ranges=sp.ranges)
        assert res.iterations > 1
        assert np.hypot(*(res.pose[:2] - pose[:2])) < 0.01, (pose, res.pose)
        assert abs(math.remainder(res.pose[2] - pose[2], 2 * math.pi)) < math.radians(0.2)
