"""Shared, cached data for the paper-method tests (fixed seeds).

The expensive pieces — a simulated exploratory drive and the survey built from it — are made
once per test session and shared by the survey, corner and localizer tests.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from roompose.core.room import Room, parse_room
from roompose.core.survey import SurveyProgress, SurveyResult, survey
from roompose.core.types import FloatArray
from roompose.sim import (
    DriveTrajectory,
    SimFrame,
    StaticTrajectory,
    builtin_room,
    random_static_poses,
    simulate_frames,
)

SURVEY_FRAMES = 480


@cache
def paper_room() -> Room:
    return builtin_room("paper")


@cache
def survey_frames() -> tuple[SimFrame, ...]:
    room = paper_room()
    traj = DriveTrajectory.through_room(room, speed=1.0, yaw_rate=0.8,
                                        duration=SURVEY_FRAMES * 0.125 + 1.0, seed=1)
    return tuple(simulate_frames(room, traj, SURVEY_FRAMES, seed=2))


@cache
def surveyed() -> tuple[SurveyResult, tuple[SurveyProgress, ...]]:
    prog: list[SurveyProgress] = []
    res = survey([f.scan for f in survey_frames()], "paper-survey", progress=prog.append)
    return res, tuple(prog)


@cache
def static_frames(n: int, seed: int, people: int = 0, per_pose: int = 1, scene: str = "paper") -> tuple[SimFrame, ...]:
    room = builtin_room(scene)
    poses = random_static_poses(room, n, 1.0, seed=seed)
    return tuple(simulate_frames(room, StaticTrajectory(poses, per_pose), n * per_pose,
                                 seed=seed + 100, people=people))


def truth_reference(room: Room, reflector_radius: float = 0.04) -> tuple[FloatArray, FloatArray]:
    """Dense samples (5 mm) of the true walls and reflector posts with their normals, sampled
    here rather than by the aligners' own sampler."""
    wps, wns = [], []
    for x0, y0, x1, y1 in room.segments():
        length = math.hypot(x1 - x0, y1 - y0)
        t = np.linspace(0.0, 1.0, max(2, math.ceil(length / 0.005) + 1))
        wps.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
        wns.append(np.tile([-(y1 - y0) / length, (x1 - x0) / length], (len(t), 1)))
    wp, wn = np.vstack(wps), np.vstack(wns)
    ang = np.linspace(0.0, 2.0 * math.pi, 64, endpoint=False)
    parts_p, parts_n = [wp], [wn]
    for lm in room.reflectors():
        d = np.column_stack([np.cos(ang), np.sin(ang)])
        parts_p.append(np.array([lm.x, lm.y]) + reflector_radius * d)
        parts_n.append(d)
    return np.vstack(parts_p), np.vstack(parts_n)


def rms_to_truth(points: FloatArray, room: Room) -> tuple[float, FloatArray]:
    """RMS distance of reference points to the true room after a rigid (SE(2)) fit.

    The fit is a textbook trimmed ICP (nearest true sample by k-d tree, closed-form Kabsch/SVD
    step, inlier gate shrinking from 30 cm to 5 cm), independent of the project's own
    aligners, so the survey is not graded by the code it is built with. Returns (rms, fit)
    with ``fit`` = (x, y, theta) mapping survey coordinates onto the true room.
    """
    from scipy.spatial import cKDTree

    tp, _ = truth_reference(room)
    tree = cKDTree(tp)
    pts = np.asarray(points, dtype=np.float64)
    rot, trans = np.eye(2), np.zeros(2)
    for gate in np.geomspace(0.3, 0.05, 30):
        cur = pts @ rot.T + trans
        d, idx = tree.query(cur)
        use = d < gate
        if use.sum() < 3:
            break
        a, b = cur[use], tp[idx[use]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
        r = vt.T @ np.diag([1.0, np.sign(np.linalg.det(vt.T @ u.T))]) @ u.T
        rot, trans = r @ rot, r @ (trans - ca) + cb
    d, _ = tree.query(pts @ rot.T + trans)
    fit = np.array([trans[0], trans[1], math.atan2(rot[1, 0], rot[0, 0])])
    return float(np.sqrt(np.mean(d * d))), fit


def pose_error(est: FloatArray, truth: FloatArray) -> FloatArray:
    d = np.asarray(est, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    d[..., 2] = np.remainder(d[..., 2] + math.pi, 2 * math.pi) - math.pi
    return d


def drawn_paper_room() -> Room:
    """The paper's hall as a drawn room (walls and the marker landmark only)."""
    doc = {
        "format": "roompose.room/1",
        "name": "paper-drawn",
        "walls": [paper_room().outer.tolist()],
        "landmarks": [{"id": "M1", "kind": "marker", "x": -1.0, "y": -4.45}],
    }
    return parse_room(doc)
