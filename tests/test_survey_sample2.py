"""The survey's phases (``core.survey``) on small hand-built inputs, each calling the phase's
function directly: the cases the survivors of the issue-18 mutation sample (seed 419625) showed
no test made — a diagonal wall, free space beyond the returns, a frame that sees one long wall,
the landmark ids, the labelled frames of a short survey, the progress counts."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from tests.helpers.localize import box_hall, make_scan

from roompose.core import corners as corner_mod
from roompose.core.align import paper as align
from roompose.core.align.paper import sample_segments
from roompose.core.geom import points_into, transform_points
from roompose.core.survey.aggregate import aggregate
from roompose.core.survey.frames import Frame, frame_direction, prepare
from roompose.core.survey.landmarks import Labelled, _detect_world, label_corners
from roompose.core.survey.pipeline import SurveyProgress, _room, survey
from roompose.core.survey.realign import realign
from roompose.core.survey.sequential import _align_frame, _search, align_sequential, unit_grid
from roompose.core.survey.standard import longest_run
from roompose.core.types import FloatArray

#: Six poses in the box hall (10 m x 7 m with a 1 m x 0.5 m box), seen 2 s apart.
HALL_POSES = np.array([[3.0, 2.0, 0.3], [4.0, 3.0, -0.2], [6.5, 2.5, 1.0], [2.5, 5.0, 2.0],
                       [8.0, 5.5, -1.5], [5.0, 1.5, 0.7]])


def _hall_frames(poses: FloatArray, seed: int, gap_ms: int = 2000) -> list[Frame]:
    rng = np.random.default_rng(seed)
    scans = [make_scan(box_hall(), p, rng, sigma=0.005, stamp_ms=gap_ms * k) for k, p in enumerate(poses)]
    frames, used = prepare(scans)
    assert used == list(range(len(poses)))
    return frames


def test_longest_run_is_the_widest_not_the_last() -> None:
    """The marker is the widest run of returns along a wall: a 20 cm run at the left of a
    15 cm one is it (before, in sorted order, the later run won). Catches a marker recess
    placed on a shorter stretch of returns to its right (a reflector post, a box edge)."""
    v = np.array([0.6, 0.0, 0.05, 0.1, 0.15, 0.2, 0.45, 0.5, 0.55])
    assert longest_run(v, 0.06) == (0.0, 0.2)
    assert longest_run(v + 3.0, 0.06) == (3.0, 3.2)


def test_room_landmark_ids_count_from_one() -> None:
    """docs/paper-method.md, phase 1.6: the corner landmarks are ``C1…`` in the order found,
    the marker ``M1``. Catches a surveyed room whose landmark ids start at ``C-1``/``C0``: a
    client that names corners as the docs do finds the wrong one or none."""
    x = np.linspace(0.0, 4.0, 50)
    pts = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.01)])
    lab = Labelled(np.array([[0.0, 0.0], [4.0, 0.0]]), np.zeros((0, corner_mod.N_FEATURES)),
                   np.zeros(0, dtype=np.int64))
    room = _room("r", pts, lab, (2.0, 0.0), None, {"source": "survey"})
    assert [(lm.id, lm.kind, lm.x, lm.y) for lm in room.landmarks] == [
        ("C1", "corner", 0.0, 0.0), ("C2", "corner", 4.0, 0.0), ("M1", "marker", 2.0, 0.0)]


def _wall_returns(rng: np.random.Generator, n_frames: int, per: int,
                  ) -> tuple[FloatArray, np.ndarray]:
    """Returns (n, 2) of the wall y = x from the origin to (2.12, 2.12) (3 m), 5 mm noise
    across it, ``per`` a frame, and their frame ids."""
    s = rng.uniform(0.0, 3.0, n_frames * per)
    d = rng.normal(0.0, 0.005, len(s))
    r = 1.0 / math.sqrt(2.0)
    xy = np.column_stack([(s - d) * r, (s + d) * r])
    return xy, np.repeat(np.arange(n_frames), per).astype(np.int64)


def test_aggregate_thins_a_diagonal_wall_across_it() -> None:
    """docs/paper-method.md, phase 1.4: the skeleton is thinned along the local *normal*. A 3 m
    wall at 45° seen in 50 frames keeps reference points all along it (no stretch over 5 cm
    without one), each within 1 cm of the wall. Catches a thinning that compares a diagonal
    wall's cells with their neighbours *along* the wall (the normal mirrored): most of the
    wall's cells are suppressed and the reference room has holes the localizer cannot use."""
    xy, fid = _wall_returns(np.random.default_rng(4), 50, 200)
    pts = aggregate(xy, fid, 50)
    r = 1.0 / math.sqrt(2.0)
    along = np.sort((pts[:, 0] + pts[:, 1]) * r)
    across = (pts[:, 1] - pts[:, 0]) * r
    assert float(np.abs(across).max()) < 0.01
    assert along[0] < 0.05 and along[-1] > 2.95
    assert float(np.diff(along).max()) < 0.05


def test_free_space_beyond_the_returns_is_ignored() -> None:
    """Free-space samples past the far side of everything the frames hit (a sensor 3 m above
    the only wall it saw, at y = 2) lie outside the aggregation grid and change nothing: the
    reference points are those without them. Catches a survey that counts such samples in
    cells they are not in — here an IndexError past the grid's end, elsewhere a real wall
    cell in the next grid row carved away."""
    rng = np.random.default_rng(4)
    x = rng.uniform(-2.0, 2.0, 50 * 200)
    world = np.column_stack([x, 2.0 + rng.normal(0.0, 0.005, len(x))])
    fid = np.repeat(np.arange(50), 200).astype(np.int64)
    sensor = np.array([0.0, 5.0])
    hits = np.column_stack([np.linspace(-1.9, 1.9, 40), np.full(40, 2.0)])
    beams = np.vstack([sensor + a * (hits - sensor) for a in np.linspace(0.0, 0.9, 30)])
    beams = beams[beams[:, 1] > 2.25]  # all above the grid (it ends 0.2 m past the returns)
    want = aggregate(world, fid, 50)
    assert len(want) > 150
    np.testing.assert_array_equal(aggregate(world, fid, 50, free=[beams] * 13), want)


def test_frame_direction_of_one_long_wall_along_x() -> None:
    """The first frame's dominant direction (which turns the survey into the standard
    orientation) of a frame that sees a 3 m wall exactly along x and 1 m of a wall at -1.2 rad
    (not perpendicular): the long wall decides, 0 rad. Catches a direction that ignores the
    point directions running along x (their length measured on y only): the survey would
    start 0.37 rad off and the reference room come out turned."""
    t = np.linspace(0.0, 3.0, 300)
    a = np.column_stack([-1.5 + t, np.full_like(t, 2.0)])
    u = np.linspace(0.01, 1.0, 100)
    b = a[-1] + np.column_stack([u * math.cos(-1.2), u * math.sin(-1.2)])
    direction, share = frame_direction(np.vstack([a, b]))
    assert direction == pytest.approx(0.0, abs=1e-3)
    assert 0.7 < share < 0.8  # the long wall's points, not the short one's


@pytest.mark.parametrize(("label_frames", "sampled"), [(60, [0, 1, 2, 3, 4, 5]), (3, [0, 2, 4])])
def test_label_corners_samples_label_frames_spread_over_the_survey(
        label_frames: int, sampled: list[int]) -> None:
    """docs/paper-method.md, phase 1.6: corners are found in ``label_frames`` frames spread
    over the survey (every n // label_frames-th; every frame of a survey shorter than that).
    Six frames of the box hall: with 60 asked for, all six are labelled, the five corners seen
    in at least three of them are the landmarks (within 1 cm); with 3, frames 0, 2 and 4 are,
    and the two corners all three see. The features are exactly the sampled frames'
    candidates'. Catches a survey labelling only every other frame of a short drive, or only
    its first frames (corners seen later never become landmarks)."""
    frames = _hall_frames(HALL_POSES, seed=7)
    tw = np.zeros((6, 3))
    ref, _ = sample_segments(box_hall().segments(), 0.01)
    lab = label_corners(frames, HALL_POSES, tw, ref, None, label_frames)
    cands, _ = _detect_world(frames, HALL_POSES, tw, sampled)
    np.testing.assert_array_equal(lab.features, np.vstack([c.features for c in cands]))
    want = {60: [[0.0, 0.0], [10.0, 0.0], [6.0, 4.0], [0.0, 7.0], [10.0, 7.0]],
            3: [[10.0, 0.0], [0.0, 7.0]]}[label_frames]
    assert lab.corners.shape == (len(want), 2)
    d = np.hypot(*(lab.corners[:, None, :] - np.array(want)[None]).transpose(2, 0, 1))
    assert (d.min(axis=0) < 0.01).all() and (d.min(axis=1) < 0.01).all(), lab.corners


def test_frame_with_30_percent_on_the_walls_keeps_its_aligned_pose() -> None:
    """The sequential alignment keeps the prediction only for a frame with *fewer* than 30 %
    of its points on the reference (the bar ``realign`` uses too). A frame of 20 points, 6 on
    the box hall's walls and 14 in the open around the sensor (someone crowding it): exactly
    30 % fit, so the frame is found at its true pose (within 2 mm) rather than left at the
    prediction 9 cm / 1.1° away. Catches frames at the bar put where the vehicle was predicted
    to be, smearing the reference built from them."""
    truth = np.array([3.0, 2.0, 0.3])
    hall = _hall_frames(truth[None], seed=5)[0]
    fld = align.build_field(transform_points(truth, hall.xy), res=0.04, margin=2.0)
    on = hall.xy[np.linspace(0, len(hall.xy) - 1, 6, endpoint=False).astype(np.int64)]
    ang = np.linspace(0.0, 2.0 * math.pi, 14, endpoint=False)
    off = 0.5 * np.column_stack([np.cos(ang), np.sin(ang)])  # 1.5 m or more from every wall
    xy = np.vstack([on, off])
    f = Frame(xy, np.zeros(20), np.ones(20, dtype=bool), 125, False, np.ones(20, dtype=bool))
    last = truth + np.array([0.07, -0.05, 0.02])
    pose, _ = _align_frame(fld, f, last, np.zeros(3), 0.125, 360, unit_grid(7))
    assert align.gauss_newton(fld, xy, pose, iters=3, caps=(0.05,))[2] == 0.3
    assert float(np.abs(pose - truth).max()) < 0.002


def test_realign_reports_every_hundredth_frame() -> None:
    """``realign`` reports its progress after every 100th frame with the number of frames
    re-aligned so far: 100 frames (one frame of the box hall, 100 times) give exactly one
    report, at 100 of 100, and all 100 are well aligned. Catches a progress bar that reports
    101 frames of 100."""
    p = np.array([3.0, 2.0, 0.3])
    frames = _hall_frames(p[None], seed=7) * 100
    reports: list[tuple[str, int]] = []
    _out, _rms, ok = realign(frames, np.tile(p, (100, 1)), np.ones(100, dtype=bool), 360, 0.03,
                             lambda stage, k, _world: reports.append((stage, k)))
    assert reports == [("realigning", 100)]
    assert bool(ok.all())


def test_sequential_rebuilds_the_reference_every_rebuild_every_frames_early_on() -> None:
    """docs/paper-method.md, phase 1.2: early on the reference is rebuilt (and "aligning"
    reported) every ``rebuild_every`` frames, not more often. Seven frames 125 ms apart of a
    slow drive through the box hall, rebuilt every 3: after frames 4 and 7, and every pose
    within 5 mm / 0.2° of the truth. Catches a survey rebuilding its reference after every
    frame (a full field build per frame: the survey's cost grows with the square of its
    length)."""
    poses = np.array([[3.0 + 0.05 * k, 2.0 + 0.02 * k, 0.3 + 0.01 * k] for k in range(7)])
    frames = _hall_frames(poses, seed=3, gap_ms=125)
    reports: list[tuple[str, int]] = []
    est = align_sequential(frames, poses[0], lambda stage, k, _w: reports.append((stage, k)), 3, 360)
    assert reports == [("aligning", 4), ("aligning", 7)]
    err = np.abs(est - poses)
    assert float(err[:, :2].max()) < 0.005 and float(err[:, 2].max()) < math.radians(0.2)


def test_survey_done_reports_every_frame_aligned() -> None:
    """The last progress report is ``done`` with every usable frame counted as aligned and the
    room's coverage (docs/paper-method.md: ``SurveyProgress(stage, frames_aligned,
    frames_total, coverage)``). Six frames of the box hall with their poses given (no
    alignment, no re-alignment passes, no classifier). Catches a finished survey reported
    with no frame count (a progress bar stuck short of 100 %)."""
    scans = [make_scan(box_hall(), p, np.random.default_rng(k), sigma=0.005, stamp_ms=2000 * k)
             for k, p in enumerate(HALL_POSES)]
    prog: list[SurveyProgress] = []
    res = survey(scans, "hall", progress=prog.append, poses=HALL_POSES, passes=0, train=False)
    assert res.room.meta["frames"] == 6
    assert prog[-1] == SurveyProgress("done", 6, 6, float(res.room.meta["coverage"]))
    assert [p.stage for p in prog[-3:]] == ["aggregating", "labelling", "done"]


def test_search_after_a_gap_reaches_only_as_far_as_the_vehicle_could_drive() -> None:
    """After a gap of dt > 0.5 s the wide search reaches 0.3 m + 1.5 m/s · dt (at most 3 m):
    after 0.6 s, 1.2 m. A corridor (walls at y = 0 and 2 m) with look-alike posts every
    1.65 m (a row of racks); the vehicle is 15 cm from its last pose: it is found there
    (within 3 cm, the fine search's grid), not at the look-alike place 1.8 m away, which lies on
    a candidate of a wider search while the true place does not. Catches a gap search that
    jumps a bay in a repetitive hall, putting the frame (and the reference built from it) one
    bay off."""
    x = np.arange(-15.0, 15.0, 0.01)
    s = np.arange(-0.1, 0.1, 0.01)
    parts = [np.column_stack([x, np.zeros_like(x)]), np.column_stack([x, np.full_like(x, 2.0)])]
    for c in np.arange(-9, 10) * 1.65:  # 20 cm square posts centred at (c, 0.5)
        for e in (-0.1, 0.1):
            parts.append(np.column_stack([c + s, np.full_like(s, 0.5 + e)]))
            parts.append(np.column_stack([np.full_like(s, c + e), 0.5 + s]))
    ref = np.vstack(parts)
    fld = align.build_field(ref, res=0.04, margin=2.0)
    truth = np.array([0.15, 1.0, 0.0])
    seen = ref[np.hypot(ref[:, 0] - truth[0], ref[:, 1] - truth[1]) < 5.0]
    pts = align.subsample(points_into(truth, seen), 360)
    last = np.array([0.0, 1.0, 0.0])
    found = _search(fld, pts, last, last, 0.6, unit_grid(7))
    assert math.hypot(*(found[:2] - truth[:2])) < 0.03
    assert abs(found[2]) < math.radians(1.0)


@pytest.mark.parametrize(("n_points", "scored"), [(360, 72), (128, 64), (127, 127), (60, 60)])
def test_search_scores_its_candidates_on_about_64_points(
        monkeypatch: pytest.MonkeyPatch, n_points: int, scored: int) -> None:
    """The brute-force search scores its 343 candidate poses (and after a gap its 2197 wide
    ones) on every (n // 64)-th point of the frame: 72 of the 360 points a survey frame is
    thinned to, 64 of a partly blinded frame's 128, all of 127 or fewer (down to the 60 a
    usable frame has). Catches a search scoring twice the points — twice the time of its
    brute force — on frames of 128 points."""
    truth = np.array([3.0, 2.0, 0.3])
    hall = _hall_frames(truth[None], seed=5)[0]
    fld = align.build_field(transform_points(truth, hall.xy), res=0.04, margin=2.0)
    pts = align.subsample(hall.xy, n_points)
    sizes: list[int] = []
    real = align.pose_errors

    def spy(field: align.ReferenceField, p: FloatArray, *args: Any, **kwargs: Any) -> Any:
        sizes.append(len(p))
        return real(field, p, *args, **kwargs)

    monkeypatch.setattr(align, "pose_errors", spy)
    _search(fld, pts, truth, truth, 1.0, unit_grid(7))
    assert sizes == [scored, scored]  # the wide search after the 1 s gap, then the small one
