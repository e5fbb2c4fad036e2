"""Phase 2, step 5: the corner-based first pose (the paper's geometric alignment).

The paper: the centre of the room is the mean of the corner vectors (true for any rectangle)
and the heading is the mean angle of the walls to the standard frame, with a landmark (the
marker) to tell the walls apart. Generalised here so it works on rooms it has not seen:

1. heading: the walls' mean direction modulo the room's symmetry (π/2 for rectilinear rooms,
   a doubled-angle ... 4φ circular mean of the fitted arm lines), giving 4 candidate headings;
   non-rectilinear rooms get their heading hypotheses from pairs of corners instead;
2. translation per heading: corners matched to the reference corners (exhaustive over the few
   pairs); the translation is then the paper's formula, mean(reference corners) −
   R·mean(frame corners) over the matched corners — for a rectangle seen whole that is exactly
   "centre = mean of the corner vectors";
3. the candidates are told apart by the marker when one was classified, and generically by
   their alignment score against the reference room (a callable), so a recess, a pillar or a
   reflector post breaks the rectangle's symmetry without being named.

Failure reasons are explicit: fewer than 3 corners, inconsistent walls, corners that match
nothing, no marker (symmetric candidates that nothing separates).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from roompose.core.geom import fit_se2, rotate_points, transform_points
from roompose.core.room import Room
from roompose.core.types import FloatArray, wrap_angle

#: Scores ``(P, 3)`` candidate poses → ``(P,)`` errors (lower is better).
Scorer = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class RoomGeometry:
    """What the geometric step needs from a reference room."""

    corners: FloatArray  # (m, 2)
    markers: FloatArray  # (q, 2)
    direction: float  # dominant wall direction (rad, modulo pi/2 when rectilinear)
    rectilinear: bool


def dominant_direction(angles: FloatArray, weights: FloatArray | None = None, order: int = 4) -> tuple[float, float]:
    """Circular mean of line angles modulo 2π/order and the share of lines agreeing with it
    to within 10° (1 = all walls consistent)."""
    a = np.asarray(angles, dtype=np.float64).ravel()
    w = np.ones_like(a) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    ok = np.isfinite(a) & np.isfinite(w)
    a, w = a[ok], w[ok]
    if len(a) == 0 or w.sum() <= 0:
        return 0.0, 0.0
    z = (w * np.exp(1j * order * a)).sum()
    mean = float(np.angle(z)) / order
    # Refine on the agreeing lines only, so a few diagonal walls do not tilt the mean.
    dev = np.abs(np.angle(np.exp(1j * order * (a - mean)))) / order
    agree = dev < math.radians(10.0)
    if agree.any():
        z2 = (w[agree] * np.exp(1j * order * (a[agree] - mean))).sum()
        mean += float(np.angle(z2)) / order
    share = float(w[agree].sum() / w.sum())
    return mean, share


def room_geometry(room: Room) -> RoomGeometry:
    """Reference corners (polygon vertices and corner landmarks), markers and wall direction."""
    parts: list[FloatArray] = [p for p in room.polygons]
    lm_c = [(lm.x, lm.y) for lm in room.landmarks if lm.kind == "corner"]
    if lm_c:
        parts.append(np.asarray(lm_c, dtype=np.float64))
    corners = np.vstack(parts) if parts else np.zeros((0, 2))
    if len(corners):
        corners = np.unique(np.round(corners, 4), axis=0)
    markers = np.asarray([(lm.x, lm.y) for lm in room.landmarks if lm.kind == "marker"],
                         dtype=np.float64).reshape(-1, 2)
    seg = room.segments()
    if len(seg):
        d = seg[:, 2:] - seg[:, :2]
        ang = np.arctan2(d[:, 1], d[:, 0])
        w = np.hypot(d[:, 0], d[:, 1])
    elif room.points is not None and len(room.points) > 10:
        from roompose.core.align.paper import build_field

        f = build_field(room.points[:, :2], res=0.05)
        ang = np.arctan2(f.normals[:, 1], f.normals[:, 0])
        w = np.ones(len(ang))
    else:
        ang, w = np.zeros(0), np.zeros(0)
    direction, share = dominant_direction(ang, w)
    return RoomGeometry(corners, markers, direction, share >= 0.8)


@dataclass(frozen=True)
class GeometricPose:
    """The first pose, or why there is none. ``candidates`` is (k, 5): x, y, θ, inliers, score."""

    pose: FloatArray | None
    reason: str | None
    corners: int
    matched: int
    ambiguous: bool
    marker_seen: bool
    score: float
    candidates: FloatArray


def _fail(reason: str, corners: int, cands: FloatArray | None = None) -> GeometricPose:
    c = np.zeros((0, 5)) if cands is None else cands
    return GeometricPose(None, reason, corners, 0, False, False, math.nan, c)


def _translations(
    rc: FloatArray, ref: FloatArray, tol: float, keep: int = 3
) -> list[tuple[FloatArray, int, float]]:
    """Translations aligning rotated frame corners ``rc`` (k, 2) with reference corners (m, 2).

    Every frame-corner/reference-corner pairing is a hypothesis, ranked by how many corners it
    matches (then by their misfit); for the best ``keep`` distinct ones the translation is the
    mean of the matched corner vectors. Several are kept because a room's own repetitions (two
    corners of a recess half a metre apart) can make a wrong pairing look as good as the right
    one; the alignment score decides.
    """
    k, m = len(rc), len(ref)
    if k == 0 or m == 0:
        return []
    t = (ref[None, :, :] - rc[:, None, :]).reshape(-1, 2)  # (k·m, 2)
    moved = rc[None, :, :] + t[:, None, :]  # (H, k, 2)
    d = np.hypot(moved[..., None, 0] - ref[None, None, :, 0], moved[..., None, 1] - ref[None, None, :, 1])
    dmin = d.min(axis=2)  # (H, k)
    inl = dmin < tol
    cnt = inl.sum(axis=1)
    cost = np.where(inl, dmin, tol).sum(axis=1)
    out: list[tuple[FloatArray, int, float]] = []
    for h in np.lexsort((cost, -cnt)):  # best first; stops after `keep` distinct ones
        if cnt[h] < 2 or len(out) >= keep:
            break
        use = np.flatnonzero(inl[h])
        j = d[h].argmin(axis=1)[use]
        # Each reference corner may be used once (the closer frame corner keeps it).
        order = np.argsort(dmin[h][use])
        seen: set[int] = set()
        sel = []
        for q in order:
            if int(j[q]) not in seen:
                seen.add(int(j[q]))
                sel.append(q)
        if len(sel) < 2:
            continue
        idx, jj = use[sel], j[sel]
        tr = ref[jj].mean(axis=0) - rc[idx].mean(axis=0)
        if any(float(np.hypot(*(tr - o[0]))) < 0.1 for o in out):
            continue
        res = float(np.hypot(*(rc[idx] + tr - ref[jj]).T).mean())
        out.append((tr, len(idx), res))
    return out


_Hypothesis = tuple[FloatArray, int, float]  # pose (3,), corners matched, mean residual (m)


def _rectilinear_hypotheses(c: FloatArray, ref: FloatArray, fdir: float, direction: float,
                            tol: float) -> list[_Hypothesis]:
    """Headings from the dominant wall direction (four turns), translations from corners."""
    hyps: list[_Hypothesis] = []
    base = direction - fdir
    for q in range(4):
        th = wrap_angle(base + q * math.pi / 2)
        rc = rotate_points(th, c)
        for tr, cnt, mis in _translations(rc, ref, tol):
            hyps.append((np.array([tr[0], tr[1], th]), cnt, mis))
    return hyps


def _pair_hypotheses(c: FloatArray, ref: FloatArray, tol: float) -> list[_Hypothesis]:
    """Heading hypotheses from pairs of corners with matching separations."""
    hyps: list[_Hypothesis] = []
    k = len(c)
    for i1 in range(k):
        for i2 in range(i1 + 1, k):
            dc = float(np.hypot(*(c[i2] - c[i1])))
            dr = np.hypot(ref[:, None, 0] - ref[None, :, 0], ref[:, None, 1] - ref[None, :, 1])
            for j1, j2 in np.argwhere(np.abs(dr - dc) < tol / 2):
                if j1 == j2:
                    continue
                p = fit_se2(c[[i1, i2]], ref[[j1, j2]])
                rc = rotate_points(float(p[2]), c)
                for tr, cnt, mis in _translations(rc, ref, tol, keep=1):
                    if cnt >= 3:
                        hyps.append((np.array([tr[0], tr[1], float(p[2])]), cnt, mis))
            if len(hyps) > 200:
                break
    return hyps


def _marker_hits(poses: FloatArray, mk: FloatArray, room_markers: FloatArray) -> NDArray[np.bool_]:
    """Per candidate pose (P, 3): a seen marker (m, 2, sensor frame) lands on a room marker."""
    hit = np.zeros(len(poses), dtype=bool)
    if len(mk) and len(room_markers):
        for q, p in enumerate(poses):
            w = transform_points(p, mk)
            d = np.hypot(w[:, None, 0] - room_markers[None, :, 0], w[:, None, 1] - room_markers[None, :, 1])
            hit[q] = bool((d < 0.4).any())
    return hit


def _choose(hyps: list[_Hypothesis], score: Scorer | None, mk: FloatArray, geometry: RoomGeometry,
            k: int) -> GeometricPose:
    """The best hypothesis by score (a consistently placed marker overrides a close one), and
    whether a distinct runner-up makes it ambiguous."""
    poses = np.array([h[0] for h in hyps])
    inl = np.array([h[1] for h in hyps], dtype=np.float64)
    res = np.array([h[2] for h in hyps])
    # Candidates matching clearly fewer corners than the best are dropped before scoring.
    keep = inl >= inl.max() - 1
    poses, inl, res = poses[keep], inl[keep], res[keep]
    sc = np.asarray(score(poses), dtype=np.float64) if score is not None else res
    marker_hit = _marker_hits(poses, mk, geometry.markers)
    order = np.lexsort((sc, -inl)) if score is None else np.argsort(sc)
    if marker_hit.any() and not marker_hit[order[0]]:
        # A marker seen and placed consistently by one candidate overrides a close score.
        alt = order[marker_hit[order]][0]
        if score is None or sc[alt] < 1.25 * sc[order[0]] + 0.002:
            order = np.concatenate([[alt], order[order != alt]])
    best = int(order[0])
    cands = np.column_stack([poses, inl, sc])
    ambiguous = False
    if len(order) > 1:
        second = int(order[1])
        dp = poses[second] - poses[best]
        far = math.hypot(dp[0], dp[1]) > 0.3 or abs(wrap_angle(float(dp[2]))) > 0.2
        close = sc[second] <= 1.05 * sc[best] + 1e-4
        ambiguous = bool(far and close and not marker_hit[best])
    if ambiguous and len(geometry.markers) and not marker_hit.any():
        return GeometricPose(None, "no marker: symmetric placements cannot be told apart", k,
                             int(inl[best]), True, False, float(sc[best]), cands)
    return GeometricPose(poses[best].copy(), None, k, int(inl[best]), ambiguous,
                         bool(marker_hit[best]), float(sc[best]), cands)


def geometric_pose(
    corners: FloatArray,
    arm_dirs: FloatArray,
    geometry: RoomGeometry,
    *,
    score: Scorer | None = None,
    markers: FloatArray | None = None,
    arm_weights: FloatArray | None = None,
    tol: float = 0.25,
    min_corners: int = 3,
    consistency: float = 0.6,
) -> GeometricPose:
    """The corner-based pose of a frame. ``corners`` (k, 2) and ``arm_dirs`` (k, 2) are in the
    sensor frame (refined corner positions and the directions of their two wall lines)."""
    c = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    k = len(c)
    if k < min_corners:
        return _fail(f"fewer than {min_corners} corners visible ({k} found)", k)
    ref = geometry.corners
    if len(ref) < 2:
        return _fail("the room has fewer than 2 reference corners", k)
    mk = np.zeros((0, 2)) if markers is None else np.asarray(markers, dtype=np.float64).reshape(-1, 2)
    if geometry.rectilinear:
        # Long arms are the walls; a recess's short arms are less sure of their direction.
        fdir, share = dominant_direction(np.asarray(arm_dirs), arm_weights)
        if share < consistency:
            return _fail(f"inconsistent walls: only {share:.0%} of the wall lines are "
                         "parallel or perpendicular", k)
        hyps = _rectilinear_hypotheses(c, ref, fdir, geometry.direction, tol)
    else:
        hyps = _pair_hypotheses(c, ref, tol)
    if not hyps:
        return _fail("the corners match no placement in the room", k)
    return _choose(hyps, score, mk, geometry, k)
