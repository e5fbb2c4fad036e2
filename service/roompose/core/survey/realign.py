"""Phase 2: iterative re-alignment to the reference of all frames.

Every frame is re-aligned to the reference built from all (well aligned) frames, each frame
de-skewed with the velocity its neighbours imply; frames that fit badly get a wider
brute-force search, and those that still do not fit are left out of the reference room.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from roompose.core.align import paper as align
from roompose.core.deskew import deskew
from roompose.core.geom import transform_points
from roompose.core.survey.frames import Frame, velocities
from roompose.core.survey.sequential import Report, unit_grid
from roompose.core.types import FloatArray


def _reference(frames: list[Frame], poses: FloatArray, tw: FloatArray, good: NDArray[np.bool_],
               res: float) -> tuple[align.ReferenceField, FloatArray]:
    """The reference field of all well-aligned frames and its points (m, 2)."""
    # Every other return of every frame builds the reference; all of them would only cost time.
    world = np.vstack([transform_points(poses[k], deskew(f.xy[f.steep][::2], f.times[f.steep][::2], tw[k], series=False))
                       for k, f in enumerate(frames) if good[k]])
    return align.build_field(world, res=res, margin=1.0), world


def _fit(fld: align.ReferenceField, pts: FloatArray, pose: FloatArray, unit: FloatArray,
         ) -> tuple[FloatArray, float, float]:
    """One frame's pose, RMS and inlier ratio; a poor fit gets a brute-force retry."""
    p, rms, ratio = align.gauss_newton(fld, pts, pose, iters=5, caps=(0.1, 0.05, 0.03))
    if ratio < 0.7:
        span = np.array([0.3, 0.3, math.radians(8.0)])
        coarse = pts[:: max(1, len(pts) // 96)]
        cand = pose[None, :] + unit * span[None, :]
        e = align.pose_errors(fld, coarse, cand, 0.1)
        p2, rms2, ratio2 = align.gauss_newton(fld, pts, cand[int(np.argmin(e))], iters=8,
                                              caps=(0.2, 0.1, 0.05, 0.03))
        if ratio2 > ratio:
            p, rms, ratio = p2, rms2, ratio2
    return p, rms, ratio


def realign(
    frames: list[Frame], poses: FloatArray, good: NDArray[np.bool_], max_points: int, res: float,
    report: Report,
) -> tuple[FloatArray, float, NDArray[np.bool_]]:
    """Re-align every frame (poses (n, 3)) to the reference of all well-aligned frames.
    Returns the poses, the RMS residual and the well-aligned mask (n,)."""
    tw = velocities(frames, poses)
    fld, world = _reference(frames, poses, tw, good, res)
    out = poses.copy()
    ok = np.zeros(len(frames), dtype=bool)
    sq = 0.0
    cnt = 0
    unit = unit_grid(9)
    for k, f in enumerate(frames):
        pts = align.subsample(deskew(f.xy, f.times, tw[k], series=False), max_points)
        p, rms, ratio = _fit(fld, pts, poses[k], unit)
        if ratio >= 0.3 and math.isfinite(rms):
            out[k] = p
        if ratio >= 0.7 and math.isfinite(rms):
            ok[k] = True
            sq += rms * rms * ratio * len(pts)
            cnt += int(ratio * len(pts))
        if (k + 1) % 100 == 0:
            report("realigning", k + 1, world)
    if ok.sum() < max(3, len(frames) // 4):
        ok[:] = True  # nothing fits well: keep them all rather than nothing
    return out, math.sqrt(sq / max(cnt, 1)), ok
