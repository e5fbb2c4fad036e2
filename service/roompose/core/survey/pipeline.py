"""The survey's five phases in order (see the package docstring), and its result."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from roompose.core import corners as corner_mod
from roompose.core.deskew import deskew
from roompose.core.geom import compose, transform_points
from roompose.core.room import Landmark, Room, parse_room, room_to_doc
from roompose.core.survey.aggregate import aggregate, free_space
from roompose.core.survey.frames import (
    MIN_POINTS,
    Frame,
    coverage,
    frame_direction,
    prepare,
    velocities,
)
from roompose.core.survey.landmarks import Labelled, label_corners, polygons
from roompose.core.survey.realign import realign
from roompose.core.survey.sequential import Report, align_sequential
from roompose.core.survey.stage import Stage
from roompose.core.survey.standard import Standard, standard_frame
from roompose.core.types import FloatArray, Pose2D, Scan
from roompose.errors import RoomValidationError, SurveyError


@dataclass(frozen=True, slots=True)
class SurveyProgress:
    """Reported through the ``progress`` callback."""

    stage: Stage
    frames_aligned: int
    frames_total: int
    coverage: float  # boundary seen so far relative to its bounding-box perimeter, 0..1


@dataclass
class SurveyResult:
    """The reference room and what the survey learned on the way (for tests and benchmarks)."""

    room: Room
    poses: FloatArray  # (n, 3) pose of every usable frame at its stamp, standard frame
    used: NDArray[np.int64]  # indices of the usable input scans
    rms: float  # RMS point-to-reference residual over all frames after the last pass
    marker_found: bool
    corners: FloatArray  # (c, 2) corner landmarks
    train_features: FloatArray = field(default_factory=lambda: np.zeros((0, corner_mod.N_FEATURES)))
    train_labels: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))


def _given_poses(poses: Sequence[Pose2D] | FloatArray, total: int, used: list[int]) -> FloatArray:
    """The caller's poses (one per input scan) of the usable frames, (n, 3)."""
    arr = np.asarray([[p.x, p.y, p.theta] for p in poses] if not isinstance(poses, np.ndarray) else poses,
                     dtype=np.float64).reshape(-1, 3)
    if len(arr) != total:
        raise SurveyError(f"{len(arr)} poses for {total} frames")
    out: FloatArray = arr[np.asarray(used)]
    return out


def _aggregate(frames: list[Frame], est: FloatArray, good: NDArray[np.bool_], report: Report,
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Phase 3 on every steep return of every well-aligned frame: the reference points (m, 3),
    the frames' twists (n, 3) and all those returns (k, 2) in the survey frame."""
    n = len(frames)
    tw = velocities(frames, est)
    worlds = [transform_points(est[k], deskew(f.xy[f.steep], f.times[f.steep], tw[k], series=False)) if good[k]
              else np.zeros((0, 2)) for k, f in enumerate(frames)]
    world = np.vstack(worlds)
    fid = np.repeat(np.arange(n), [len(w) for w in worlds]).astype(np.int64)
    report("aggregating", n, world)
    pts = aggregate(world, fid, int(good.sum()), free=free_space(frames, est, tw, good))
    if len(pts) < 10:
        raise SurveyError("the frames do not agree on a boundary (fewer than 10 reference points)")
    return pts, tw, world


def _room(name: str, pts: FloatArray, lab: Labelled, marker: tuple[float, float] | None,
          model_doc: dict[str, Any] | None, meta: dict[str, Any]) -> Room:
    """The validated reference room; walls that do not validate are left out."""
    polys = polygons(lab.corners, pts[:, :2]) if len(lab.corners) >= 3 else []
    landmarks = [Landmark(f"C{i + 1}", "corner", float(x), float(y)) for i, (x, y) in enumerate(lab.corners)]
    if marker is not None:
        landmarks.append(Landmark("M1", "marker", marker[0], marker[1]))
    room = Room(name=name, polygons=tuple(polys), landmarks=tuple(landmarks), points=pts,
                corner_model=model_doc, meta=meta)
    try:
        return parse_room(room_to_doc(room))
    except RoomValidationError:
        # Walls that do not validate (e.g. a self-intersecting corner chain) are left out;
        # the points alone are a complete reference room.
        return parse_room(room_to_doc(Room(name=name, landmarks=tuple(landmarks), points=pts,
                                           corner_model=model_doc, meta=meta)))


def _usable_frames(scans: Sequence[Scan], *, need_three: bool) -> tuple[list[Frame], list[int]]:
    """The usable frames and their scan indices; a survey without given poses needs
    three to align."""
    total = len(scans)
    frames, used = prepare(scans)
    if not frames:
        raise SurveyError(f"no usable frames: none of the {total} frames has {MIN_POINTS} valid returns")
    if len(frames) < 3 and need_three:
        raise SurveyError(f"too few usable frames ({len(frames)} of {total}); a survey needs at least 3")
    return frames, used


def _into_standard_frame(pts: FloatArray, est: FloatArray) -> tuple[Standard, FloatArray, FloatArray]:
    """Phase 4: the standard frame, with the reference points (m, 3) and the poses (n, 3) moved
    into it; the points thinned to 200 000 evenly along the list."""
    std = standard_frame(pts)
    pts = np.column_stack([transform_points(std.transform, pts[:, :2]), pts[:, 2]])
    est = np.array([compose(std.transform, p) for p in est])
    if len(pts) > 200_000:
        pts = pts[np.linspace(0, len(pts) - 1, 200_000).astype(np.int64)]
    return std, pts, est


def survey(
    scans: Sequence[Scan],
    name: str,
    *,
    progress: Callable[[SurveyProgress], None] | None = None,
    poses: Sequence[Pose2D] | FloatArray | None = None,
    passes: int = 2,
    max_points: int = 360,
    rebuild_every: int = 20,
    label_frames: int = 60,
    train: bool = True,
    seed: int = 0,
) -> SurveyResult:
    """Build the reference room from survey scans; see :func:`build_reference_room`."""
    total = len(scans)
    frames, used = _usable_frames(scans, need_three=poses is None)
    n = len(frames)

    def report(stage: Stage, k: int, world: FloatArray) -> None:
        if progress is not None:
            progress(SurveyProgress(stage, k, n, coverage(world)))

    # Phases 1 and 2: poses of every frame.
    if poses is not None:
        est = _given_poses(poses, total, used)
    else:
        fdir, _ = frame_direction(frames[0].xy)
        est = align_sequential(frames, np.array([0.0, 0.0, -fdir]), report, rebuild_every, max_points, seed)
    rms = math.nan
    good = np.ones(n, dtype=bool)
    for p in range(max(passes, 0)):
        est, rms, good = realign(frames, est, good, max_points, 0.02 if p == passes - 1 else 0.03, report)
    # Phases 3 and 4: the reference points in the standard frame.
    pts, tw, world = _aggregate(frames, est, good, report)
    std, pts, est = _into_standard_frame(pts, est)
    # Phase 5: landmarks, the corner classifier and the walls.
    lab = label_corners(frames, est, tw, pts[:, :2], std.marker, label_frames)
    report("labelling", n, world)
    model_doc = None
    if train and len(np.unique(lab.labels)) >= 2:
        report("training", n, world)
        model_doc = corner_mod.train_classifier(lab.features, lab.labels, seed=seed).to_arrays()
    meta = {
        "source": "survey",
        "frames": n,
        "frames_total": total,
        "frames_aligned_well": int(good.sum()),
        "rms_residual_m": round(rms, 5) if math.isfinite(rms) else None,
        "marker_found": std.marker is not None,
        "corners": len(lab.corners),
        "coverage": round(coverage(pts[:, :2]), 3),
    }
    room = _room(name, pts, lab, std.marker, model_doc, meta)
    if progress is not None:
        progress(SurveyProgress("done", n, n, float(meta["coverage"])))  # type: ignore[arg-type]
    return SurveyResult(room, est, np.asarray(used, dtype=np.int64), rms, std.marker is not None,
                        lab.corners, lab.features, lab.labels)


def build_reference_room(
    scans: Sequence[Scan],
    name: str,
    *,
    progress: Callable[[SurveyProgress], None] | None = None,
    poses: Sequence[Pose2D] | FloatArray | None = None,
    passes: int = 2,
    train: bool = True,
    seed: int = 0,
) -> Room:
    """The paper's phase 1: a ``roompose.room/1`` reference room in the standard orientation
    from exploratory scans (in time order). ``poses`` (one per scan, e.g. a log's corrected
    poses) skip the frame-to-frame alignment. Raises :class:`SurveyError` for unusable input."""
    return survey(scans, name, progress=progress, poses=poses, passes=passes, train=train, seed=seed).room
