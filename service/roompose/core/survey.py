"""Phase 1 of the paper: the offline survey that turns an exploratory data set into the
reference room (pure; no I/O).

1. *Initial alignment from the standard orientation*: the first usable frame is turned so its
   walls are axis-aligned; nothing else is known yet, so each following frame is found by a
   small brute-force search around the constant-velocity prediction, then polished.
2. *Iterative re-alignment to the growing reference*: the reference is rebuilt from the frames
   aligned so far every few frames; afterwards every frame is re-aligned to the reference of
   all frames (``passes``), each frame de-skewed with the velocity its neighbours imply.
3. *Statistical aggregation*: all returns in the room frame are thinned to a one-cell-wide
   boundary skeleton; per skeleton cell the robust centre (median offset along the local
   normal) and spread (1.4826·MAD) become the ``points`` [x, y, sigma]. Cells seen in too few
   frames (people walking by) are dropped.
4. *Standard orientation*: room centre at the origin, walls axis-aligned, the marker wall at
   the bottom. The marker is found as returns beyond an outer wall line (a recess).
5. *Corners and marker landmarks*: corners found in many frames at the same room position;
   they label every curvature peak of the data set, and the corner MLP is trained on it.
   When the corners close into simple polygons whose edges are all supported by the
   reference points, they become the ``walls``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from roompose.core import corners as corner_mod
from roompose.core.align import paper as align
from roompose.core.filters import RoomStats, filter_points
from roompose.core.geometric import dominant_direction
from roompose.core.room import Landmark, Room, parse_room, room_to_doc
from roompose.core.scanpoints import scan_to_points
from roompose.core.se2 import compose, inverse, rot
from roompose.core.types import FloatArray, Pose2D, Scan, wrap_angle
from roompose.errors import RoomValidationError, SurveyError

MIN_POINTS = 60
#: Free-space evidence is gathered from every FREE_STRIDE-th frame (it only has to outvote
#: transient returns, not measure anything).
FREE_STRIDE = 4


@dataclass(frozen=True, slots=True)
class SurveyProgress:
    """Reported through the ``progress`` callback."""

    stage: str  # aligning | realigning | aggregating | labelling | training | done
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


@dataclass
class _Frame:
    xy: FloatArray  # valid, filtered points (sensor frame)
    times: FloatArray  # seconds after stamp per point
    cmask: NDArray[np.bool_]  # points usable for corners
    stamp_ms: int
    circular: bool
    steep: NDArray[np.bool_]  # not grazing: the beam meets the surface at < 72° incidence


#: Returns meeting a wall at a grazing angle are biased by the beam footprint; the reference
#: room is aggregated without them.
MAX_INCIDENCE_COS = math.cos(math.radians(72.0))


def _steep(xy: FloatArray) -> NDArray[np.bool_]:
    """Per point: the beam is not grazing the local surface (tangent from ±2 neighbours)."""
    b = corner_mod.boundary(xy)
    i = np.arange(len(xy))
    j = np.maximum(i - 2, b.seg_start)
    k = np.minimum(i + 2, b.seg_end)
    t = xy[k] - xy[j]
    tl = np.hypot(t[:, 0], t[:, 1])
    r = np.hypot(xy[:, 0], xy[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        # |sin(beam, tangent)| = |cos(incidence)|
        c = np.abs(xy[:, 0] * t[:, 1] - xy[:, 1] * t[:, 0]) / (r * tl)
    return np.asarray((tl > 0) & (c >= MAX_INCIDENCE_COS))


def _v_matrix(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """sin(a)/a and (1 − cos a)/a, stable near 0: the SE(2) exponential's translation part."""
    small = np.abs(a) < 1e-6
    safe = np.where(small, 1.0, a)
    s = np.where(small, 1.0 - a * a / 6.0, np.sin(safe) / safe)
    c = np.where(small, a / 2.0, (1.0 - np.cos(safe)) / safe)
    return s, c


def deskew(xy: FloatArray, times: FloatArray, twist: FloatArray) -> FloatArray:
    """Move each point to the scan-start sensor frame given the sensor's constant body twist
    (vx, vy, ω) per second: a point measured t seconds in was seen from exp(t·twist)."""
    if not np.any(twist):
        return xy
    vx, vy, w = float(twist[0]), float(twist[1]), float(twist[2])
    a = w * times
    c, s = np.cos(a), np.sin(a)
    if abs(w) < 1e-9:
        tx, ty = vx * times, vy * times
    else:
        # The SE(2) exponential's translation: V(a)·v·t with V = [[sin a, −(1−cos a)],
        # [1−cos a, sin a]] / a, i.e. (sin a·v − (1−cos a)·v⊥) / ω.
        tx = (s * vx - (1.0 - c) * vy) / w
        ty = ((1.0 - c) * vx + s * vy) / w
    out = np.empty_like(xy)
    out[:, 0] = c * xy[:, 0] - s * xy[:, 1] + tx
    out[:, 1] = s * xy[:, 0] + c * xy[:, 1] + ty
    return out


def _to_world(pose: FloatArray, xy: FloatArray) -> FloatArray:
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    return np.column_stack([c * xy[:, 0] - s * xy[:, 1] + pose[0], s * xy[:, 0] + c * xy[:, 1] + pose[1]])


def _twist(a: FloatArray, b: FloatArray, dt: float) -> FloatArray:
    """Constant body twist that moves pose a to pose b in dt seconds (SE(2) logarithm)."""
    if dt <= 0:
        return np.zeros(3)
    d = compose(inverse(a), b)
    th = wrap_angle(float(d[2]))
    sv, cv = _v_matrix(np.array([th]))
    sa, ca = float(sv[0]), float(cv[0])
    det = sa * sa + ca * ca
    vx = (sa * d[0] + ca * d[1]) / det
    vy = (-ca * d[0] + sa * d[1]) / det
    return np.array([vx, vy, th]) / dt


def _frame_direction(xy: FloatArray) -> tuple[float, float]:
    """Dominant wall direction of one frame (mod π/2) from its local point directions."""
    b = corner_mod.boundary(xy)
    n = len(xy)
    i = np.arange(n)
    j = np.clip(i - 3, b.seg_start, None)
    k = np.clip(i + 3, None, b.seg_end)
    d = b.smooth[k] - b.smooth[j]
    length = np.hypot(d[:, 0], d[:, 1])
    ok = length > 0.02
    ang = np.arctan2(d[ok, 1], d[ok, 0])
    return dominant_direction(ang, np.ones(len(ang)))


def _prepare(scans: Sequence[Scan]) -> tuple[list[_Frame], list[int]]:
    stats = RoomStats(max_range=math.inf)
    frames: list[_Frame] = []
    used: list[int] = []
    for q, scan in enumerate(scans):
        try:
            sp = scan_to_points(scan)
        except Exception:
            continue
        circular = scan.n * abs(scan.angle_step) >= 2 * math.pi - 1.5 * abs(scan.angle_step)
        f = filter_points(sp, stats, circular=circular)
        if int(f.keep.sum()) < MIN_POINTS:
            continue
        xy = sp.xy[f.keep]
        frames.append(_Frame(xy, sp.times[f.keep], f.corner_mask[f.keep],
                             int(scan.stamp_ms), circular, _steep(xy)))
        used.append(q)
    return frames, used


def _coverage(world: FloatArray) -> float:
    """Boundary seen so far (10 cm cells) relative to the perimeter of its bounding box."""
    if len(world) < 10:
        return 0.0
    if len(world) > 20_000:  # progress only: an even subsample is plenty
        world = world[np.linspace(0, len(world) - 1, 20_000).astype(np.int64)]
    lo, hi = world.min(axis=0), world.max(axis=0)
    per = 2.0 * float((hi - lo).sum())
    ij = np.floor((world - lo) / 0.1).astype(np.int64)
    cells = np.unique(ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1])
    return float(min(1.0, len(cells) * 0.1 / max(per, 1e-6)))


def _align_sequential(
    frames: list[_Frame], pose0: FloatArray, report: Callable[[str, int, FloatArray], None],
    rebuild_every: int, max_points: int, seed: int = 0,
) -> FloatArray:
    rng = np.random.default_rng(seed)
    n = len(frames)
    poses = np.zeros((n, 3))
    poses[0] = pose0
    # The first frame is the seed of the whole reference, so it must not be bent by the motion
    # during its own revolution: its velocity comes from aligning the second frame to it,
    # de-skewing both with it, and repeating until it settles.
    tw0 = np.zeros(3)
    if n >= 2:
        dt1 = max((frames[1].stamp_ms - frames[0].stamp_ms) / 1000.0, 1e-3)
        p1 = pose0.copy()
        for _ in range(4):
            ref = _to_world(pose0, align.subsample(deskew(frames[0].xy, frames[0].times, tw0), max_points))
            f0 = align.build_field(ref, res=0.04, margin=2.0)
            pts1 = align.subsample(deskew(frames[1].xy, frames[1].times, tw0), max_points)
            p1, _, ratio = align.gauss_newton(f0, pts1, p1, iters=10, caps=(0.3, 0.15, 0.08, 0.05))
            if ratio < 0.3 or dt1 > 1.0:
                tw0 = np.zeros(3)
                break
            tw0 = _twist(pose0, p1, dt1)
    # The reference keeps every return: thinned frames make noisy normals.
    first = deskew(frames[0].xy, frames[0].times, tw0)
    world: list[FloatArray] = [_to_world(pose0, first)]
    fld = align.build_field(world[0], res=0.04, margin=2.0)
    since = 0
    last = 0
    g = np.linspace(-1.0, 1.0, 7)
    gx, gy, gt = np.meshgrid(g, g, g, indexing="ij")
    unit = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
    for k in range(1, n):
        f = frames[k]
        dt = max((f.stamp_ms - frames[k - 1].stamp_ms) / 1000.0, 1e-3)
        # Velocity from the last few frames: a two-frame difference is too noisy, and a wrong
        # velocity bends the de-skewed scan, which biases the next pose (a feedback loop).
        a = max(k - 5, 0)
        dta = (frames[k - 1].stamp_ms - frames[a].stamp_ms) / 1000.0
        tw = _twist(poses[a], poses[k - 1], dta) if k >= 2 and 0 < dta <= 2.0 else tw0
        if dt > 1.0:
            tw = np.zeros(3)  # frames far apart in time (a dropped stretch): no prediction
        pred = compose(poses[k - 1], tw * dt)
        full = deskew(f.xy, f.times, tw)
        pts = align.subsample(full, max_points)
        # Nothing is known about the new frame but the prediction: brute force around it.
        coarse = pts[:: max(1, len(pts) // 64)]
        if dt > 0.5:
            # After a gap (frames blinded by someone standing at the sensor, dropped frames)
            # the vehicle may be anywhere near: a wide coarse search first.
            g13 = np.linspace(-1.0, 1.0, 13)
            wx_, wy_, wt_ = np.meshgrid(g13, g13, g13, indexing="ij")
            wide = np.column_stack([wx_.ravel(), wy_.ravel(), wt_.ravel()])
            reach = min(3.0, 0.3 + 1.5 * dt)
            cand = poses[k - 1][None, :] + wide * np.array([reach, reach, math.radians(45.0)])
            e = align.pose_errors(fld, coarse, cand, 0.3)
            pred = cand[int(np.argmin(e))]
        span = np.array([0.2, 0.2, math.radians(6.0)])
        cand = pred[None, :] + unit * span[None, :]
        e = align.pose_errors(fld, coarse, cand, 0.15)
        start = cand[int(np.argmin(e))]
        pose, _, ratio = align.gauss_newton(fld, pts, start, iters=6, caps=(0.2, 0.1, 0.05))
        # The aligned pose says how the sensor moved since the last frame: refine the velocity
        # with it (half-way, to stay stable), re-de-skew and polish.
        for _ in range(2):
            if ratio < 0.3 or dt > 1.0:
                break
            tw = 0.5 * (tw + _twist(poses[k - 1], pose, dt))
            full = deskew(f.xy, f.times, tw)
            pts = align.subsample(full, max_points)
            pose, _, ratio = align.gauss_newton(fld, pts, pose, iters=3, caps=(0.05,))
        if ratio < 0.3:
            pose = pred  # keep the prediction; the re-alignment passes get another go
        poses[k] = pose
        world.append(_to_world(pose, full))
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


def _velocities(frames: list[_Frame], poses: FloatArray) -> FloatArray:
    """Body twist of every frame from its neighbours' poses (central differences)."""
    n = len(frames)
    tw = np.zeros((n, 3))
    if n < 2:
        return tw
    t = np.array([f.stamp_ms for f in frames], dtype=np.float64) / 1000.0
    for k in range(n):
        a, b = max(k - 1, 0), min(k + 1, n - 1)
        dt = t[b] - t[a]
        if 0 < dt <= 1.0:
            tw[k] = _twist(poses[a], poses[b], dt)
    return tw


def _realign(
    frames: list[_Frame], poses: FloatArray, good: NDArray[np.bool_], max_points: int, res: float,
    report: Callable[[str, int, FloatArray], None],
) -> tuple[FloatArray, float, NDArray[np.bool_]]:
    """Re-align every frame to the reference of all (well aligned) frames. Frames that fit
    badly get a wider brute-force search; those that still do not fit are left out of the
    reference room. Returns poses, the RMS residual and the well-aligned mask."""
    tw = _velocities(frames, poses)
    # Every other return of every frame builds the reference; all of them would only cost time.
    world = np.vstack([_to_world(poses[k], deskew(f.xy[f.steep][::2], f.times[f.steep][::2], tw[k]))
                       for k, f in enumerate(frames) if good[k]])
    fld = align.build_field(world, res=res, margin=1.0)
    out = poses.copy()
    ok = np.zeros(len(frames), dtype=bool)
    sq = 0.0
    cnt = 0
    g = np.linspace(-1.0, 1.0, 9)
    gx, gy, gt = np.meshgrid(g, g, g, indexing="ij")
    unit = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
    span = np.array([0.3, 0.3, math.radians(8.0)])
    for k, f in enumerate(frames):
        pts = align.subsample(deskew(f.xy, f.times, tw[k]), max_points)
        p, rms, ratio = align.gauss_newton(fld, pts, poses[k], iters=5, caps=(0.1, 0.05, 0.03))
        if ratio < 0.7:
            coarse = pts[:: max(1, len(pts) // 96)]
            cand = poses[k][None, :] + unit * span[None, :]
            e = align.pose_errors(fld, coarse, cand, 0.1)
            p2, rms2, ratio2 = align.gauss_newton(fld, pts, cand[int(np.argmin(e))], iters=8,
                                                  caps=(0.2, 0.1, 0.05, 0.03))
            if ratio2 > ratio:
                p, rms, ratio = p2, rms2, ratio2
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


# --------------------------------------------------------------------------------------------
# Aggregation


def aggregate(
    world: FloatArray, frame_id: NDArray[np.int64], n_frames: int, *, res: float = 0.02,
    min_frames: int | None = None, band: float = 0.05, nms: float = 0.12,
    free: Sequence[FloatArray] | None = None,
) -> FloatArray:
    """Robust boundary points [x, y, sigma] from all returns in the room frame.

    The returns are binned; the bins are thinned to a one-cell-wide skeleton along the local
    normal (non-maximum suppression, as in an edge detector); every return is assigned to its
    nearest skeleton cell and offset along that cell's normal; the median offset and the
    1.4826·MAD of the offsets are the cell's robust centre and sigma.

    ``free`` (one array per frame): points the frame's beams passed through on their way to
    a return. A cell seen *through* more than twice as often as it was hit is not part of the
    room — a person walking the same way again and again, a door that stood open.
    """
    if min_frames is None:
        min_frames = max(5, int(0.03 * n_frames))
    lo = world.min(axis=0) - 0.2
    hi = world.max(axis=0) + 0.2
    w = math.ceil(float(hi[0] - lo[0]) / res) + 1
    h = math.ceil(float(hi[1] - lo[1]) / res) + 1
    ix = ((world[:, 0] - lo[0]) / res).astype(np.int64)
    iy = ((world[:, 1] - lo[1]) / res).astype(np.int64)
    flat = iy * w + ix
    cnt = np.bincount(flat, minlength=h * w).reshape(h, w).astype(np.float64)
    sm = ndimage.gaussian_filter(cnt, 1.0)
    nrm = align.estimate_normals(world, res, (float(lo[0]), float(lo[1])), (h, w), window=2)
    # Per-cell normal (from any point of the cell; they share their neighbourhood moments).
    cnx_f = np.zeros(h * w)
    cny_f = np.zeros(h * w)
    cnx_f[flat] = nrm[:, 0]
    cny_f[flat] = nrm[:, 1]
    cnx = cnx_f.reshape(h, w)
    cny = cny_f.reshape(h, w)
    # Non-maximum suppression of the smoothed count along the normal, over ±nms metres: the
    # wall is the strongest ridge across it. A fainter parallel ridge a few centimetres off —
    # far returns of frames bent by a sudden turn during their revolution — is not a wall.
    floor = max(2.0, 0.5 * min_frames)
    skel = cnt >= floor
    yy, xx = np.mgrid[0:h, 0:w]
    for step in range(1, max(1, round(nms / res)) + 1):
        oy = np.rint(cny * step).astype(np.int64)
        ox = np.rint(cnx * step).astype(np.int64)
        for sgn in (1, -1):
            ny_s = np.clip(yy + sgn * oy, 0, h - 1)
            nx_s = np.clip(xx + sgn * ox, 0, w - 1)
            skel &= sm >= sm[ny_s, nx_s]
    if not skel.any():
        return np.zeros((0, 3))
    dist, (ny_, nx_) = ndimage.distance_transform_edt(~skel, return_indices=True)
    near = (ny_ * w + nx_).ravel()[flat]
    ncx = cnx.ravel()[near]
    ncy = cny.ravel()[near]
    cx = lo[0] + (near % w + 0.5) * res
    cy = lo[1] + (near // w + 0.5) * res
    off = ncx * (world[:, 0] - cx) + ncy * (world[:, 1] - cy)
    ok = (np.abs(off) <= band) & (dist.ravel()[flat] * res <= 2.0 * res)
    g, o, fr = near[ok], off[ok], frame_id[ok]
    if len(g) == 0:
        return np.zeros((0, 3))
    order = np.lexsort((o, g))
    g, o, fr = g[order], o[order], fr[order]
    uniq, start, count = np.unique(g, return_index=True, return_counts=True)
    med = 0.5 * (o[start + (count - 1) // 2] + o[start + count // 2])
    dev = np.abs(o - np.repeat(med, count))
    gi = np.repeat(np.arange(len(uniq)), count)
    order2 = np.lexsort((dev, gi))
    dev = dev[order2]
    mad = 0.5 * (dev[start + (count - 1) // 2] + dev[start + count // 2])
    # Distinct frames per cell: people walking by leave few.
    pair = np.unique(gi.astype(np.int64) * (n_frames + 1) + fr)
    frames_per = np.bincount(pair // (n_frames + 1), minlength=len(uniq))
    keep = frames_per >= min_frames
    if free is not None:
        seen_through = np.zeros(h * w)
        for fp in free:  # one bincount per frame: distinct frames per cell
            inside = (fp[:, 0] >= lo[0]) & (fp[:, 1] >= lo[1])
            fx = ((fp[inside, 0] - lo[0]) / res).astype(np.int64)
            fy = ((fp[inside, 1] - lo[1]) / res).astype(np.int64)
            ok_ = (fx < w) & (fy < h)
            seen_through[np.unique(fy[ok_] * w + fx[ok_])] += 1
        # The beams were thinned (every 4th beam of every FREE_STRIDE-th frame): a cell's
        # neighbourhood stands for it, and the count is scaled back by the frame stride.
        through = FREE_STRIDE * ndimage.maximum_filter(seen_through.reshape(h, w), size=3).ravel()
        keep &= through[uniq] <= 2 * frames_per
    u = uniq[keep]
    px = lo[0] + (u % w + 0.5) * res + med[keep] * cnx.ravel()[u]
    py = lo[1] + (u // w + 0.5) * res + med[keep] * cny.ravel()[u]
    sig = np.maximum(1.4826 * mad[keep], 1e-4)
    return np.column_stack([px, py, sig])


def _free_space(frames: list[_Frame], poses: FloatArray, tw: FloatArray, good: NDArray[np.bool_],
                step: float = 0.1, margin: float = 0.3) -> list[FloatArray]:
    """Points along the beams of every ``FREE_STRIDE``-th frame (every 4th steep beam, every
    ``step`` m, up to ``margin`` before the return): space the sensor saw through."""
    out: list[FloatArray] = []
    for k in range(0, len(frames), FREE_STRIDE):
        if not good[k]:
            continue
        f = frames[k]
        xy = deskew(f.xy[f.steep][::4], f.times[f.steep][::4], tw[k])
        r = np.hypot(xy[:, 0], xy[:, 1])
        if len(r) == 0:
            continue
        s = np.arange(step, float(r.max()), step)
        frac = s[None, :] / np.maximum(r[:, None], 1e-9)
        m = s[None, :] < (r[:, None] - margin)
        local = (xy[:, None, :] * frac[:, :, None])[m]
        out.append(_to_world(poses[k], local))
    return out


# --------------------------------------------------------------------------------------------
# Standard orientation and marker


def _extremes(vals: FloatArray, res: float = 0.02, share: float = 0.1) -> tuple[float, float] | None:
    """Outermost wall positions along one axis: the extreme histogram bins holding at least
    ``share`` of the strongest bin (a recess floor or a post does not count as a wall; an
    outer wall seen only from afar still does)."""
    if len(vals) < 10:
        return None
    lo = float(vals.min())
    bins = np.floor((vals - lo) / res).astype(np.int64)
    cnt = np.bincount(bins)
    strong = np.flatnonzero(cnt >= share * cnt.max())
    a, b = lo + (strong[0] + 0.5) * res, lo + (strong[-1] + 0.5) * res
    # Refine each on its own points.
    ma = vals[np.abs(vals - a) < 0.03]
    mb = vals[np.abs(vals - b) < 0.03]
    return float(np.median(ma)), float(np.median(mb))


@dataclass(frozen=True)
class _Standard:
    transform: FloatArray  # SE(2) applied to everything: standard = T ⊕ survey frame
    marker: tuple[float, float] | None  # in the standard frame


def _standard_frame(points: FloatArray) -> _Standard:
    """Room centre to the origin, walls exactly axis-aligned (the first frame only made them
    roughly so), the marker wall at the bottom."""
    f = align.build_field(points[:, :2], res=0.03, margin=0.5)
    ang = np.arctan2(f.normals[:, 1], f.normals[:, 0])
    tilt, _ = dominant_direction(ang)
    snap = np.array([0.0, 0.0, -tilt])
    xy = _to_world(snap, points[:, :2])
    nrm = f.normals @ rot(-tilt).T
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    vert = np.abs(nrm[:, 0]) > 0.9  # normal along x: a wall running along y
    horiz = np.abs(nrm[:, 1]) > 0.9
    ex = _extremes(xy[vert, 0])
    ey = _extremes(xy[horiz, 1])
    if ex is None or ey is None:
        c = 0.5 * (lo + hi)
        return _Standard(compose(np.array([-c[0], -c[1], 0.0]), snap), None)
    x0, x1 = ex
    y0, y1 = ey
    c = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    # The marker is a structure on one outer wall: a recess (returns 3–60 cm *beyond* the wall
    # line — nothing else puts returns there) or a box (returns 3–60 cm inside it, away from
    # the corners). Runs of such returns along the wall of 0.15–1.5 m qualify; reflector posts
    # are too small, a recess wins over a box.
    best: tuple[float, str, float, float] | None = None  # (score, side, along, wall coordinate)
    for side, along_axis, wall_c, outward, lo_a, hi_a in (
        ("bottom", 0, y0, -1.0, x0, x1), ("top", 0, y1, 1.0, x0, x1),
        ("left", 1, x0, -1.0, y0, y1), ("right", 1, x1, 1.0, y0, y1),
    ):
        perp = (xy[:, 1 - along_axis] - wall_c) * outward  # > 0 beyond the wall
        along = xy[:, along_axis]
        for kind, sel, bonus in (
            ("recess", (perp > 0.03) & (perp < 0.6) & (along > lo_a + 0.05) & (along < hi_a - 0.05), 2.0),
            ("box", (perp < -0.03) & (perp > -0.6) & (along > lo_a + 0.65) & (along < hi_a - 0.65), 1.0),
        ):
            run = _longest_run(along[sel])
            if run is None:
                continue
            length = run[1] - run[0]
            if 0.15 <= length <= 1.5:
                score = bonus * length
                if best is None or score > best[0]:
                    best = (score, side, 0.5 * (run[0] + run[1]), wall_c)
            del kind
    if best is None:
        # No marker: the walls cannot be told apart, so by convention the longer extent runs
        # along x (the paper's hall is wider than deep).
        th0 = math.pi / 2 if (y1 - y0) > (x1 - x0) else 0.0
        t0 = -(rot(th0) @ c)
        return _Standard(compose(np.array([t0[0], t0[1], th0]), snap), None)
    _, side, mid, wall_c = best
    # Rotation that brings the marker's side to the bottom.
    th = {"bottom": 0.0, "right": -math.pi / 2, "top": math.pi, "left": math.pi / 2}[side]
    mx, my = (mid, wall_c) if side in ("bottom", "top") else (wall_c, mid)
    r = rot(th)
    t = -(r @ c)
    mk = r @ np.array([mx, my]) + t
    return _Standard(compose(np.array([t[0], t[1], th]), snap), (float(mk[0]), float(mk[1])))


def _longest_run(v: FloatArray, gap: float = 0.06) -> tuple[float, float] | None:
    """Longest stretch of sorted values without a gap larger than ``gap`` (m)."""
    if len(v) < 4:
        return None
    v = np.sort(v)
    cut = np.flatnonzero(np.diff(v) > gap)
    starts = np.concatenate([[0], cut + 1])
    ends = np.concatenate([cut, [len(v) - 1]])
    k = int(np.argmax(v[ends] - v[starts]))
    if ends[k] - starts[k] < 3:
        return None
    return float(v[starts[k]]), float(v[ends[k]])


def _apply(tr: FloatArray, xy: FloatArray) -> FloatArray:
    return _to_world(tr, xy)


# --------------------------------------------------------------------------------------------
# Corners, labels and walls


def _cluster(pts: FloatArray, frame_of: NDArray[np.int64], radius: float, min_frames: int) -> FloatArray:
    if len(pts) == 0:
        return np.zeros((0, 2))
    tree = cKDTree(pts)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    n = len(pts)
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else coo_matrix((n, n))
    ncomp, lab = connected_components(adj, directed=False)
    out = []
    for c in range(ncomp):  # loop over clusters (tens), not points
        m = lab == c
        if len(np.unique(frame_of[m])) >= min_frames:
            p = pts[m]
            med = np.median(p, axis=0)
            if float(np.median(np.hypot(*(p - med).T))) < 0.03:
                out.append(med)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def _polygons(corners: FloatArray, ref: FloatArray) -> list[FloatArray]:
    """Simple polygons through the corners whose every edge runs along reference points."""
    k = len(corners)
    if k < 3 or len(ref) == 0:
        return []
    tree = cKDTree(ref)
    edges = np.zeros((k, k), dtype=bool)
    for i in range(k):
        for j in range(i + 1, k):
            a, b = corners[i], corners[j]
            length = float(np.hypot(*(b - a)))
            if length < 0.1:
                continue
            t = np.linspace(0.04 / length, 1 - 0.04 / length, max(int(length / 0.02), 3))
            s = a[None, :] + t[:, None] * (b - a)[None, :]
            d, _ = tree.query(s, distance_upper_bound=0.05)
            edges[i, j] = edges[j, i] = bool((d < 0.04).mean() >= 0.9)
    # An edge that passes another corner is the union of two shorter edges: drop it.
    for i in range(k):
        for j in range(i + 1, k):
            if not edges[i, j]:
                continue
            a, b = corners[i], corners[j]
            ab = b - a
            L2 = float(ab @ ab)
            t = ((corners - a) @ ab) / L2
            perp = np.abs((corners[:, 0] - a[0]) * ab[1] - (corners[:, 1] - a[1]) * ab[0]) / math.sqrt(L2)
            inner = (t > 0.02) & (t < 0.98) & (perp < 0.05)
            inner[[i, j]] = False
            if inner.any():
                edges[i, j] = edges[j, i] = False
    deg = edges.sum(axis=1)
    ncomp, lab = connected_components(coo_matrix(edges), directed=False)
    polys: list[FloatArray] = []
    for c in range(ncomp):
        members = np.flatnonzero(lab == c)
        if len(members) < 3 or not (deg[members] == 2).all():
            continue
        cyc = [int(members[0])]
        prev = -1
        while True:
            cur = cyc[-1]
            nb = [int(q) for q in np.flatnonzero(edges[cur]) if q != prev]
            nxt = nb[0] if cyc[0] not in nb or len(cyc) < 3 else cyc[0]
            if nxt == cyc[0]:
                break
            prev = cur
            cyc.append(nxt)
            if len(cyc) > len(members):
                break
        if len(cyc) == len(members):
            polys.append(corners[cyc])
    # Outer first: the largest area.
    def area(p: FloatArray) -> float:
        x, y = p[:, 0], p[:, 1]
        return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))

    polys.sort(key=area, reverse=True)
    return polys


def _detect_world(frames: list[_Frame], poses: FloatArray, tw: FloatArray, which: Sequence[int]) -> tuple[list[corner_mod.Candidates], list[FloatArray]]:
    cands, worlds = [], []
    for k in which:
        f = frames[k]
        xy = deskew(f.xy, f.times, tw[k])[f.cmask]
        c = corner_mod.detect(xy, circular=f.circular)
        pos = np.where(np.isnan(c.refined), c.peak, c.refined)
        cands.append(c)
        worlds.append(_to_world(poses[k], pos) if c.n else np.zeros((0, 2)))
    return cands, worlds


# --------------------------------------------------------------------------------------------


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
    frames, used = _prepare(scans)
    if not frames:
        raise SurveyError(f"no usable frames: none of the {total} frames has {MIN_POINTS} valid returns")
    if len(frames) < 3 and poses is None:
        raise SurveyError(f"too few usable frames ({len(frames)} of {total}); a survey needs at least 3")
    n = len(frames)

    def report(stage: str, k: int, world: FloatArray) -> None:
        if progress is not None:
            progress(SurveyProgress(stage, k, n, _coverage(world)))

    if poses is not None:
        arr = np.asarray([[p.x, p.y, p.theta] for p in poses] if not isinstance(poses, np.ndarray) else poses,
                         dtype=np.float64).reshape(-1, 3)
        if len(arr) != total:
            raise SurveyError(f"{len(arr)} poses for {total} frames")
        est = arr[np.asarray(used)]
    else:
        fdir, _ = _frame_direction(frames[0].xy)
        est = _align_sequential(frames, np.array([0.0, 0.0, -fdir]), report, rebuild_every, max_points, seed)
    rms = math.nan
    good = np.ones(n, dtype=bool)
    for p in range(max(passes, 0)):
        est, rms, good = _realign(frames, est, good, max_points, 0.02 if p == passes - 1 else 0.03,
                                  report)

    # Aggregate every return of every frame.
    tw = _velocities(frames, est)
    worlds = [_to_world(est[k], deskew(f.xy[f.steep], f.times[f.steep], tw[k])) if good[k]
              else np.zeros((0, 2)) for k, f in enumerate(frames)]
    world = np.vstack(worlds)
    fid = np.repeat(np.arange(n), [len(w) for w in worlds]).astype(np.int64)
    report("aggregating", n, world)
    pts = aggregate(world, fid, int(good.sum()), free=_free_space(frames, est, tw, good))
    if len(pts) < 10:
        raise SurveyError("the frames do not agree on a boundary (fewer than 10 reference points)")

    std = _standard_frame(pts)
    tr = std.transform
    pts = np.column_stack([_apply(tr, pts[:, :2]), pts[:, 2]])
    est = np.array([compose(tr, p) for p in est])
    if len(pts) > 200_000:
        pts = pts[np.linspace(0, len(pts) - 1, 200_000).astype(np.int64)]

    # Corners seen consistently across frames label the data set.
    stride = max(1, n // max(label_frames, 1))
    which = list(range(0, n, stride))
    cands, cworld = _detect_world(frames, est, tw, which)
    rule_pts = [w[corner_mod.rule_labels(c) == corner_mod.CORNER] for c, w in zip(cands, cworld, strict=True)]
    cf = np.repeat(np.arange(len(which)), [len(r) for r in rule_pts]).astype(np.int64)
    allc = np.vstack(rule_pts) if rule_pts else np.zeros((0, 2))
    corners = _cluster(allc, cf, 0.05, max(3, int(0.05 * len(which))))
    if len(corners):
        # A corner lies on the boundary: clusters off the reference points are artefacts.
        dref, _ = cKDTree(pts[:, :2]).query(corners)
        corners = corners[dref < 0.04]
    report("labelling", n, world)

    marker = std.marker
    is_marker_corner = np.zeros(len(corners), dtype=bool)
    if marker is not None and len(corners):
        is_marker_corner = np.hypot(corners[:, 0] - marker[0], corners[:, 1] - marker[1]) < 0.6

    feats = np.vstack([c.features for c in cands]) if cands else np.zeros((0, corner_mod.N_FEATURES))
    labels = np.zeros(len(feats), dtype=np.int64)
    if len(corners) and len(feats):
        wpos = np.vstack(cworld)
        d = np.hypot(wpos[:, None, 0] - corners[None, :, 0], wpos[:, None, 1] - corners[None, :, 1])
        j = d.argmin(axis=1)
        hit = d[np.arange(len(d)), j] < 0.06
        labels = np.where(hit, np.where(is_marker_corner[j], corner_mod.MARKER, corner_mod.CORNER), corner_mod.NONE)
    model_doc = None
    if train and len(np.unique(labels)) >= 2:
        report("training", n, world)
        model = corner_mod.train_classifier(feats, labels, seed=seed)
        model_doc = model.to_arrays()

    polys = _polygons(corners, pts[:, :2]) if len(corners) >= 3 else []
    landmarks = [Landmark(f"C{i + 1}", "corner", float(x), float(y)) for i, (x, y) in enumerate(corners)]
    if marker is not None:
        landmarks.append(Landmark("M1", "marker", marker[0], marker[1]))
    meta = {
        "source": "survey",
        "frames": n,
        "frames_total": total,
        "frames_aligned_well": int(good.sum()),
        "rms_residual_m": round(rms, 5) if math.isfinite(rms) else None,
        "marker_found": marker is not None,
        "corners": len(corners),
        "coverage": round(_coverage(pts[:, :2]), 3),
    }
    room = Room(name=name, polygons=tuple(polys), landmarks=tuple(landmarks), points=pts,
                corner_model=model_doc, meta=meta)
    try:
        room = parse_room(room_to_doc(room))
    except RoomValidationError:
        # Walls that do not validate (e.g. a self-intersecting corner chain) are left out;
        # the points alone are a complete reference room.
        room = parse_room(room_to_doc(Room(name=name, landmarks=tuple(landmarks), points=pts,
                                           corner_model=model_doc, meta=meta)))
    if progress is not None:
        progress(SurveyProgress("done", n, n, float(meta["coverage"])))  # type: ignore[arg-type]
    return SurveyResult(room, est, np.asarray(used, dtype=np.int64), rms, marker is not None, corners,
                        feats, labels)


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
