"""The offline survey (core.survey): reference room, standard orientation, landmarks, errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from tests.helpers import paper as H

from roompose.core.deskew import deskew
from roompose.core.room import parse_room, room_to_doc
from roompose.core.survey import aggregate, build_reference_room
from roompose.core.types import Scan
from roompose.errors import SurveyError


def test_reference_room_within_1cm_rms_of_the_true_walls() -> None:
    res, _ = H.surveyed()
    pts = res.room.points
    assert pts is not None and len(pts) > 1000
    rms, fit = H.rms_to_truth(pts[:, :2], H.paper_room())
    assert rms < 0.01, rms
    # The median spread per boundary cell is the sensor's noise (12 mm), not more.
    assert 0.005 < float(np.median(pts[:, 2])) < 0.02
    # Standard orientation: the survey's frame is the true one (centre at the origin, walls
    # axis-aligned, marker wall at the bottom) up to a few millimetres and a fraction of a degree.
    assert math.hypot(fit[0], fit[1]) < 0.02
    assert abs(fit[2]) < math.radians(0.3)


def test_marker_and_corner_landmarks() -> None:
    res, _ = H.surveyed()
    assert res.marker_found
    markers = [lm for lm in res.room.landmarks if lm.kind == "marker"]
    assert len(markers) == 1
    # The recess is 0.5 m wide on the bottom wall, centred at x = -1.0.
    assert abs(markers[0].x + 1.0) < 0.1 and abs(markers[0].y + 4.45) < 0.05
    corners = np.array([(lm.x, lm.y) for lm in res.room.landmarks if lm.kind == "corner"])
    room_corners = np.array([[-5.35, -4.45], [5.35, -4.45], [5.35, 4.45], [-5.35, 4.45]])
    d = np.hypot(corners[:, None, 0] - room_corners[None, :, 0],
                 corners[:, None, 1] - room_corners[None, :, 1]).min(axis=0)
    assert (d < 0.03).all(), d


def test_survey_poses_follow_the_drive() -> None:
    res, _ = H.surveyed()
    frames = H.survey_frames()
    truth = np.array([f.truth_start.as_array() for f in frames])[res.used]
    err = H.pose_error(res.poses, truth)
    assert float(np.median(np.hypot(err[:, 0], err[:, 1]))) < 0.01
    assert float(np.median(np.abs(err[:, 2]))) < math.radians(0.3)


def test_progress_reports_frames_and_coverage() -> None:
    _res, prog = H.surveyed()
    assert prog[-1].stage == "done"
    stages = [p.stage for p in prog]
    assert stages.index("aligning") < stages.index("realigning") < stages.index("aggregating")
    aligned = [p.frames_aligned for p in prog if p.stage == "aligning"]
    assert aligned == sorted(aligned) and aligned[-1] <= prog[-1].frames_total
    assert all(0.0 <= p.coverage <= 1.0 for p in prog)
    assert prog[-1].coverage > 0.8


def test_room_document_round_trips_and_validates() -> None:
    res, _ = H.surveyed()
    doc = json.loads(json.dumps(room_to_doc(res.room)))
    back = parse_room(doc)
    assert back.meta["source"] == "survey"
    assert back.corner_model is not None and back.corner_model["kind"] == "mlp"
    assert len(back.points) == len(res.room.points)


def _empty_scan(k: int) -> Scan:
    return Scan(ranges=np.full(1440, np.nan), angle_start=0.0, angle_step=2 * math.pi / 1440,
                stamp_ms=125 * k)


def test_no_usable_frames_is_a_clear_error() -> None:
    with pytest.raises(SurveyError, match="no usable frames"):
        build_reference_room([_empty_scan(k) for k in range(20)], "empty")
    with pytest.raises(SurveyError, match="no usable frames"):
        build_reference_room([], "nothing")


def test_too_few_frames_is_a_clear_error() -> None:
    frames = H.survey_frames()[:2]
    with pytest.raises(SurveyError, match="too few usable frames"):
        build_reference_room([f.scan for f in frames], "short")


def test_unusable_frames_are_skipped() -> None:
    frames = H.survey_frames()[:40]
    scans = [f.scan for f in frames]
    mixed = scans[:10] + [_empty_scan(k) for k in range(5)] + scans[10:]
    room = build_reference_room(mixed, "mixed", train=False)
    assert room.meta["frames"] == 40 and room.meta["frames_total"] == 45


def test_deskew_undoes_a_known_twist() -> None:
    # A static point set seen from a sensor turning at 1 rad/s and driving at 1 m/s.
    rng = np.random.default_rng(3)
    world = rng.uniform(-5, 5, size=(200, 2))
    times = np.linspace(0.0, 0.125, 200)
    twist = np.array([1.0, 0.0, 1.0])
    a = twist[2] * times
    # Sensor pose at time t: exp(t·twist); the point in that frame.
    px = np.sin(a) / np.where(a == 0, 1, a) * twist[0] * times
    py = (1 - np.cos(a)) / np.where(a == 0, 1, a) * twist[0] * times
    px[0] = py[0] = 0.0
    c, s = np.cos(a), np.sin(a)
    dx, dy = world[:, 0] - px, world[:, 1] - py
    seen = np.column_stack([c * dx + s * dy, -s * dx + c * dy])
    np.testing.assert_allclose(deskew(seen, times, twist), world, atol=1e-9)


def test_aggregate_robust_centre_and_sigma() -> None:
    # A wall at y = 2 seen in 50 frames with 1 cm noise plus a few wild returns.
    rng = np.random.default_rng(4)
    x = rng.uniform(-2, 2, 50 * 200)
    y = 2.0 + rng.normal(0, 0.01, len(x))
    fid = np.repeat(np.arange(50), 200)
    wild = rng.choice(len(x), 100, replace=False)
    y[wild] += rng.uniform(0.2, 1.0, 100)
    pts = aggregate(np.column_stack([x, y]), fid, 50)
    assert len(pts) > 100
    assert abs(float(np.median(pts[:, 1])) - 2.0) < 0.002
    assert 0.006 < float(np.median(pts[:, 2])) < 0.014
    assert float(np.abs(pts[:, 1] - 2.0).max()) < 0.02


def _outline(poly: list[list[float]], seed: int) -> np.ndarray:
    from roompose.core.align.paper import sample_segments

    p = np.array(poly, dtype=np.float64)
    segs = np.hstack([p, np.roll(p, -1, axis=0)])
    pts, _ = sample_segments(segs, 0.02)
    pts = pts + np.random.default_rng(seed).normal(0, 0.003, pts.shape)
    return np.column_stack([pts, np.full(len(pts), 0.01)])


@pytest.mark.parametrize("side", ["bottom", "right", "top", "left"])
def test_standard_frame_puts_the_marker_wall_at_the_bottom(side: str) -> None:
    from roompose.core import geom
    from roompose.core.survey.standard import standard_frame

    # A 6 m x 4 m room centred at (2, 1), a 0.4 m x 0.2 m recess in the middle of one wall.
    bottom = [[-3, -2], [-0.2, -2], [-0.2, -2.2], [0.2, -2.2], [0.2, -2], [3, -2], [3, 2], [-3, 2]]
    turn = {"bottom": 0.0, "right": math.pi / 2, "top": math.pi, "left": -math.pi / 2}[side]
    tilt = 0.05  # and not quite axis-aligned
    pose = np.array([2.0, 1.0, turn + tilt])
    pts = _outline(geom.transform_points(pose, np.array(bottom, dtype=float)).tolist(), seed=1)
    std = standard_frame(pts)
    assert std.marker is not None
    assert abs(std.marker[0]) < 0.05 and abs(std.marker[1] + 2.0) < 0.02
    back = geom.transform_points(std.transform, pts[:, :2])
    np.testing.assert_allclose(back.min(axis=0), [-3.0, -2.2], atol=0.02)
    np.testing.assert_allclose(back.max(axis=0), [3.0, 2.0], atol=0.02)


def test_standard_frame_without_marker_puts_the_long_side_along_x() -> None:
    from roompose.core.survey.standard import standard_frame

    pts = _outline([[-1, -4], [3, -4], [3, 6], [-1, 6]], seed=2)  # 4 m wide, 10 m deep
    std = standard_frame(pts)
    assert std.marker is None
    assert abs(abs(float(std.transform[2])) - math.pi / 2) < 1e-3


def test_people_walking_during_the_survey_do_not_become_walls() -> None:
    from roompose.sim import DriveTrajectory, simulate_frames

    room = H.paper_room()
    traj = DriveTrajectory.through_room(room, speed=1.0, yaw_rate=0.8, duration=41.0, seed=8)
    frames = simulate_frames(room, traj, 320, seed=9, people=4)
    res = build_reference_room([f.scan for f in frames], "busy", train=False)
    assert res.points is not None
    # Someone stands at the sensor for a while (blinded frames): the survey re-finds the
    # vehicle after the gap instead of losing the map.
    assert res.meta["frames"] < 320
    _, fit = H.rms_to_truth(res.points[:, :2], room)
    assert math.hypot(fit[0], fit[1]) < 0.02 and abs(fit[2]) < math.radians(0.3)
    from scipy.spatial import cKDTree

    from roompose.core import geom

    tp, _ = H.truth_reference(room)
    d, _ = cKDTree(tp).query(geom.transform_points(fit, res.points[:, :2]))
    # People walk the same paths again and again; free space seen through their positions
    # outvotes their returns. A person who stood still long enough may leave a few points:
    # over ten drive/people seeds the share of reference points more than 3 cm from a true
    # wall was 0.35-1.95 % (this seed 1.18 %), bit-identical with and without the OpenBLAS
    # core-type variables. The former 1 % bound sat inside that seed-to-seed spread, so any
    # change in a library's random stream or tie-breaking could cross it; 3 % is 1.5x the
    # worst seed measured and still fails if free-space carving stops working (a survey
    # without it keeps 5.6 % of such points on this seed).
    assert float(np.mean(d > 0.03)) < 0.03, np.sort(d)[-20:]
    assert float(np.median(d)) < 0.003


def test_progress_goes_through_the_documented_stages() -> None:
    """docs/paper-method.md: aligning → realigning → aggregating → labelling → training → done
    (each stage reported one or more times in a row)."""
    _res, prog = H.surveyed()
    stages = [p.stage for p in prog]
    runs = [s for i, s in enumerate(stages) if i == 0 or s != stages[i - 1]]
    assert runs == ["aligning", "realigning", "aggregating", "labelling", "training", "done"]


def test_meta_counts_the_frames_that_aligned_well() -> None:
    res, _ = H.surveyed()
    meta = res.room.meta
    assert 0 < meta["frames_aligned_well"] <= meta["frames"] <= meta["frames_total"]
