"""The survey's alignment phases (``core.survey``: the sequential search, the re-alignment and
the corner detection of the labelling phase) on a few hand-built scans of a small hall, not on
the full simulated survey: each test calls the phase's function directly and checks it against
the hall's true poses and corners."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from tests.helpers.localize import box_hall, make_scan

from roompose.core.align import paper as align
from roompose.core.geom import transform_points
from roompose.core.room import parse_room
from roompose.core.survey.frames import Frame, prepare
from roompose.core.survey.landmarks import _detect_world
from roompose.core.survey.realign import _fit, realign
from roompose.core.survey.sequential import _search, unit_grid
from roompose.core.types import FloatArray


def _frames(poses: FloatArray, seed: int, sigma: float = 0.005, gap_ms: int = 2000) -> list[Frame]:
    """Survey frames of the box hall (10 m x 7 m with a box) seen from ``poses``; the stamps
    ``gap_ms`` apart (2 s: too far apart for a velocity, so the frames are not de-skewed)."""
    rng = np.random.default_rng(seed)
    scans = [make_scan(box_hall(), p, rng, sigma=sigma, stamp_ms=gap_ms * k) for k, p in enumerate(poses)]
    frames, used = prepare(scans)
    assert used == list(range(len(poses)))
    return frames


def _dist_to_walls(p: FloatArray) -> FloatArray:
    """Distance (n,) of points (n, 2) to the nearest true segment of the box hall."""
    seg = box_hall().segments()
    a, ab = seg[:, :2], seg[:, 2:] - seg[:, :2]
    t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(-1) / (ab * ab).sum(1)[None], 0.0, 1.0)
    q = a[None] + t[..., None] * ab[None]
    return np.asarray(np.hypot(p[:, None, 0] - q[..., 0], p[:, None, 1] - q[..., 1]).min(axis=1))


def test_search_after_a_gap_refinds_the_vehicle_far_from_the_prediction() -> None:
    """docs/paper-method.md, phase 1: after a gap of more than 0.5 s (someone standing at the
    sensor, dropped frames) a wide coarse search re-finds the vehicle first. A frame 1 s after
    the last one, taken 65 cm and 5.7° away from the last pose (the prediction), is found within
    3 cm / 0.5°; at exactly 0.5 s there is no gap, and the small search stays within its
    ±20 cm / ±6° of the prediction. Catches a survey that loses the map after a short
    blinding: the frame would be aligned to the wrong place and smear the reference."""
    truth = np.array([3.0, 2.0, 0.3])
    ref_pose = np.array([4.0, 3.0, -0.2])
    frame, ref = _frames(np.array([truth, ref_pose]), seed=5)
    fld = align.build_field(transform_points(ref_pose, ref.xy), res=0.04, margin=2.0)
    pts = align.subsample(frame.xy, 360)
    last = truth - np.array([0.55, -0.35, 0.1])
    unit = unit_grid(7)
    found = _search(fld, pts, last, last, 1.0, unit)
    assert math.hypot(*(found[:2] - truth[:2])) < 0.03
    assert abs(found[2] - truth[2]) < math.radians(0.5)
    near = _search(fld, pts, last, last, 0.5, unit)
    assert np.all(np.abs(near - last) <= np.array([0.2, 0.2, math.radians(6.0)]) + 1e-12)
    assert math.hypot(*(near[:2] - truth[:2])) > 0.3


def test_realign_marks_the_frames_that_fit_and_reports_their_residual() -> None:
    """Five frames at their true poses and one 1.3 m / 23° off (and left out of the reference,
    as a second pass does with a frame that did not fit): the five are well aligned, the stray
    one is not and keeps its pose (no fit moves it: fewer than 30 % of its points fit); the
    RMS residual is that of the five frames' returns to the true walls (5 mm range noise, up to
    3 cm), within 25 %. Catches a survey that counts no frame as well aligned (every frame,
    strays too, would then go into the reference room) and reports a residual of 0."""
    truth = np.array([[3.0, 2.0, 0.3], [4.0, 3.0, -0.2], [6.5, 2.5, 1.0], [2.5, 5.0, 2.0],
                      [8.0, 5.5, -1.5], [5.0, 1.5, 0.7]])
    frames = _frames(truth, seed=7)
    start = truth.copy()
    start[5] += [1.0, -0.8, 0.4]
    good = np.array([True] * 5 + [False])
    out, rms, ok = realign(frames, start, good, 360, 0.02, lambda *_: None)
    assert ok.tolist() == [True] * 5 + [False]
    np.testing.assert_array_equal(out[5], start[5])
    err = out[:5] - truth[:5]
    assert float(np.hypot(err[:, 0], err[:, 1]).max()) < 0.005
    assert float(np.abs(err[:, 2]).max()) < math.radians(0.1)
    d = np.concatenate([_dist_to_walls(transform_points(out[k], align.subsample(frames[k].xy, 360)))
                        for k in range(5)])
    d = d[d < 0.03]
    assert rms == pytest.approx(math.sqrt(float(np.mean(d * d))), rel=0.25)


def test_fit_at_the_well_aligned_bar_gets_no_brute_force_retry(monkeypatch: pytest.MonkeyPatch) -> None:
    """docs/paper-method.md, phase 3: frames that fit badly (< 70 % of points within 3 cm) get
    the wider brute-force search. Ten points, seven on the walls and three far from any: exactly
    70 % fit, which is not bad (the bar ``realign`` counts as well aligned), so the fit is
    Gauss–Newton alone; with six on the walls (60 %) the brute force runs. Catches the 729
    candidate poses per frame spent on every frame at the bar."""
    truth = np.array([3.0, 2.0, 0.3])
    other = np.array([7.0, 5.0, 1.0])
    frames = _frames(np.array([truth, other]), seed=11, sigma=0.003)
    world = np.vstack([transform_points(truth, frames[0].xy), transform_points(other, frames[1].xy)])
    fld = align.build_field(world, res=0.02, margin=1.0)
    xy = frames[0].xy
    on_walls = xy[np.linspace(0, len(xy) - 1, 7, endpoint=False).astype(np.int64)]
    # Within 60 cm of the sensor, which is 2 m from the nearest wall.
    off = np.array([[0.5, 0.0], [0.0, 0.5], [-0.4, -0.3], [0.3, -0.3]])
    calls: list[int] = []
    real = align.pose_errors

    def spy(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(align, "pose_errors", spy)
    for n_on, want_calls in ((7, 0), (6, 1)):
        calls.clear()
        p, _rms, ratio = _fit(fld, np.vstack([on_walls[:n_on], off[: 10 - n_on]]), truth, unit_grid(9))
        assert ratio == n_on / 10
        assert len(calls) == want_calls, n_on
        assert math.hypot(*(p[:2] - truth[:2])) < 0.01


def test_detect_world_finds_the_corner_at_the_scans_seam() -> None:
    """A full revolution whose first beam points at a room corner: the corner's arms are the
    end and the start of the point list, and the frame is circular, so the labelling phase
    detects it as it does the other three (within 1 cm of the true corners). Catches corner
    landmarks (and their labels for the corner classifier) lost wherever a frame's seam lies."""
    room = parse_room({"format": "roompose.room/1", "name": "r",
                       "walls": [[[0, 0], [8, 0], [8, 5], [0, 5]]]})
    sensor = np.array([3.0, 2.0])
    # make_scan's beam 0 looks along heading - π: turn the sensor so it looks at (8, 5).
    pose = np.array([sensor[0], sensor[1], math.atan2(5.0 - 2.0, 8.0 - 3.0) + math.pi])
    frames, _ = prepare([make_scan(room, pose, np.random.default_rng(1), sigma=0.003)])
    assert frames[0].circular
    _cands, worlds = _detect_world(frames, pose[None], np.zeros((1, 3)), [0])
    true_corners = np.array([[0.0, 0.0], [8.0, 0.0], [8.0, 5.0], [0.0, 5.0]])
    w = worlds[0]
    d = np.hypot(w[:, None, 0] - true_corners[None, :, 0], w[:, None, 1] - true_corners[None, :, 1])
    assert len(w) == 4
    assert (d.min(axis=0) < 0.01).all(), d.min(axis=0)
