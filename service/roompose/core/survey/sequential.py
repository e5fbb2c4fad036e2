"""Phase 1: initial alignment from the standard orientation.

The first usable frame is turned so its walls are axis-aligned; nothing else is known yet, so
each following frame is found by a small brute-force search around the constant-velocity
prediction, then polished, against a reference rebuilt from the frames aligned so far.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from roompose.core.align import paper as align
from roompose.core.deskew import deskew
from roompose.core.geom import compose, transform_points, twist_between
from roompose.core.survey.frames import Frame
from roompose.core.survey.stage import Stage
from roompose.core.types import FloatArray, wrap_angle

Report = Callable[[Stage, int, FloatArray], None]


def unit_grid(k: int) -> FloatArray:
    """The k³ unit grid over [-1, 1]³ as (k³, 3) offsets."""
    g = np.linspace(-1.0, 1.0, k)
    gx, gy, gt = np.meshgrid(g, g, g, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])


def _seed_twist(frames: list[Frame], pose0: FloatArray, max_points: int) -> FloatArray:
    """The first frame's own body twist (3,).

    The first frame is the seed of the whole reference, so it must not be bent by the motion
    during its own revolution: its velocity comes from aligning the second frame to it,
    de-skewing both with it, and repeating until it settles.
    """
    tw0 = np.zeros(3)
    if len(frames) < 2:
        return tw0
    dt1 = max((frames[1].stamp_ms - frames[0].stamp_ms) / 1000.0, 1e-3)
    p1 = pose0.copy()
    for _ in range(4):
        ref = transform_points(pose0, align.subsample(deskew(frames[0].xy, frames[0].times, tw0, series=False), max_points))
        f0 = align.build_field(ref, res=0.04, margin=2.0)
        pts1 = align.subsample(deskew(frames[1].xy, frames[1].times, tw0, series=False), max_points)
        p1, _, ratio = align.gauss_newton(f0, pts1, p1, iters=10, caps=(0.3, 0.15, 0.08, 0.05))
        if ratio < 0.3 or dt1 > 1.0:
            return np.zeros(3)
        tw0 = twist_between(pose0, p1, dt1)
    return tw0


def _predicted_twist(frames: list[Frame], poses: FloatArray, k: int, tw0: FloatArray) -> FloatArray:
    """Frame k's body twist (3,) predicted from the frames before it."""
    # Velocity from the last few frames: a two-frame difference is too noisy, and a wrong
    # velocity bends the de-skewed scan, which biases the next pose (a feedback loop).
    a = max(k - 5, 0)
    dta = (frames[k - 1].stamp_ms - frames[a].stamp_ms) / 1000.0
    return twist_between(poses[a], poses[k - 1], dta) if k >= 2 and 0 < dta <= 2.0 else tw0


def _search(fld: align.ReferenceField, pts: FloatArray, last: FloatArray, pred: FloatArray,
            dt: float, unit: FloatArray) -> FloatArray:
    """Nothing is known about the new frame but the prediction: brute force around it."""
    coarse = pts[:: max(1, len(pts) // 64)]
    if dt > 0.5:
        # After a gap (frames blinded by someone standing at the sensor, dropped frames)
        # the vehicle may be anywhere near: a wide coarse search first.
        reach = min(3.0, 0.3 + 1.5 * dt)
        cand = last[None, :] + unit_grid(13) * np.array([reach, reach, math.radians(45.0)])
        e = align.pose_errors(fld, coarse, cand, 0.3)
        pred = cand[int(np.argmin(e))]
    span = np.array([0.2, 0.2, math.radians(6.0)])
    cand = pred[None, :] + unit * span[None, :]
    e = align.pose_errors(fld, coarse, cand, 0.15)
    start: FloatArray = cand[int(np.argmin(e))]
    return start


def _align_frame(
    fld: align.ReferenceField, f: Frame, last: FloatArray, tw: FloatArray, dt: float,
    max_points: int, unit: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Frame f's pose (3,) and its de-skewed points (n, 2), given the previous pose ``last``."""
    pred = compose(last, tw * dt)
    full = deskew(f.xy, f.times, tw, series=False)
    pts = align.subsample(full, max_points)
    start = _search(fld, pts, last, pred, dt, unit)
    pose, _, ratio = align.gauss_newton(fld, pts, start, iters=6, caps=(0.2, 0.1, 0.05))
    # The aligned pose says how the sensor moved since the last frame: refine the velocity
    # with it (half-way, to stay stable), re-de-skew and polish.
    for _ in range(2):
        if ratio < 0.3 or dt > 1.0:
            break
        tw = 0.5 * (tw + twist_between(last, pose, dt))
        full = deskew(f.xy, f.times, tw, series=False)
        pts = align.subsample(full, max_points)
        pose, _, ratio = align.gauss_newton(fld, pts, pose, iters=3, caps=(0.05,))
    if ratio < 0.3:
        pose = pred  # keep the prediction; the re-alignment passes get another go
    return pose, full


def align_sequential(
    frames: list[Frame], pose0: FloatArray, report: Report,
    rebuild_every: int, max_points: int, seed: int = 0,
) -> FloatArray:
    """Poses (n, 3) of all frames, each aligned to the reference of the frames before it."""
    rng = np.random.default_rng(seed)
    n = len(frames)
    poses = np.zeros((n, 3))
    poses[0] = pose0
    tw0 = _seed_twist(frames, pose0, max_points)
    # The reference keeps every return: thinned frames make noisy normals.
    world: list[FloatArray] = [transform_points(pose0, deskew(frames[0].xy, frames[0].times, tw0, series=False))]
    fld = align.build_field(world[0], res=0.04, margin=2.0)
    since = 0
    last = 0
    unit = unit_grid(7)
    for k in range(1, n):
        f = frames[k]
        dt = max((f.stamp_ms - frames[k - 1].stamp_ms) / 1000.0, 1e-3)
        tw = _predicted_twist(frames, poses, k, tw0)
        if dt > 1.0:
            tw = np.zeros(3)  # frames far apart in time (a dropped stretch): no prediction
        poses[k], full = _align_frame(fld, f, poses[k - 1], tw, dt, max_points, unit)
        world.append(transform_points(poses[k], full))
        since += 1
        moved = poses[k] - poses[last]
        far = math.hypot(moved[0], moved[1]) > 1.0 or abs(wrap_angle(float(moved[2]))) > 0.35
        # Early on every few frames; later only once the vehicle has moved on (new parts of
        # the room come into view) or after a while.
        if (k < 4 * rebuild_every and since >= rebuild_every) or (since >= rebuild_every and far) or since >= 3 * rebuild_every:
            since = 0
            last = k
            allw = np.vstack(world)
            # The reference grows with every frame; a bounded random share of it is plenty for
            # a 4 cm grid and keeps the rebuilds cheap.
            if len(allw) > 150_000:
                allw = allw[rng.choice(len(allw), 150_000, replace=False)]
            fld = align.build_field(allw, res=0.04, margin=2.0)
            report("aligning", k + 1, allw)
    return poses
