"""Vectorised ray casting: all beams at once against wall segments and circles.

Rays are given by origins (n, 2) and unit directions (n, 2), so every beam of a moving scan can
start from the pose at its own time. Circles may be static (k, 3) or move per ray (n, k, 3),
which is how people walking during a 125 ms revolution are cast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roompose.core.types import FloatArray

#: Hits closer than this to the ray origin are ignored (self-intersection guard).
_EPS = 1e-9
#: |d x e| below this (unit ray direction, segment vector in metres) is a ray parallel to the
#: segment: no hit. Without it a grazing ray divides by ~1e-17 and the overflowed t, u can pass
#: the range checks, which gave hits on collinear segments at arbitrary distances.
_PARALLEL = 1e-12


@dataclass(frozen=True, slots=True)
class RayHits:
    """Nearest hit of each ray.

    ``dist`` is inf where nothing was hit. ``prim`` indexes the primitives: ``0..m-1`` the
    segments, ``m..m+k-1`` the circles in the order given, -1 = no hit. ``cos_inc`` is the
    cosine of the angle between the ray and the surface normal (1 = head-on).
    """

    dist: FloatArray
    prim: np.ndarray
    cos_inc: FloatArray


def cast_segments(origins: FloatArray, dirs: FloatArray, segs: FloatArray) -> RayHits:
    """Nearest intersection of each ray with the segments (m, 4).

    Solves o + t d = a + u e for every ray/segment pair. The 2-D cross products separate into
    per-ray and per-segment factors, so the (n, m) terms are three small matrix products.
    """
    n = len(origins)
    if len(segs) == 0:
        return RayHits(np.full(n, np.inf), np.full(n, -1, dtype=np.int64), np.zeros(n))
    a = segs[:, 0:2]
    e = segs[:, 2:4] - a
    e_perp = np.stack([e[:, 1], -e[:, 0]])  # (2, m): p @ e_perp = p x e
    den = dirs @ e_perp  # d x e
    num_t = (a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0])[None, :] - origins @ e_perp  # (a - o) x e
    d_perp = np.column_stack([dirs[:, 1], -dirs[:, 0]])  # (n, 2): d_perp . p = p x d
    k = origins[:, 0] * dirs[:, 1] - origins[:, 1] * dirs[:, 0]
    num_u = d_perp @ a.T - k[:, None]  # (a - o) x d
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / den
        t = num_t * inv
        u = num_u * inv
    ok = (t > _EPS) & (u >= 0.0) & (u <= 1.0) & (np.abs(den) >= _PARALLEL)
    t = np.where(ok, t, np.inf)
    j = np.argmin(t, axis=1)
    rows = np.arange(n)
    dist = t[rows, j]
    hit = np.isfinite(dist)
    ex_j, ey_j = e[j, 0], e[j, 1]
    seg_len = np.maximum(np.hypot(ex_j, ey_j), 1e-18)
    # |sin(ray, segment)| is the cosine of the incidence angle on the segment's normal.
    cos_inc = np.abs(dirs[:, 0] * ey_j - dirs[:, 1] * ex_j) / seg_len
    return RayHits(dist, np.where(hit, j, -1).astype(np.int64), np.where(hit, cos_inc, 0.0))


def cast_circles(origins: FloatArray, dirs: FloatArray, circles: FloatArray) -> RayHits:
    """Nearest intersection of each ray with circles, (k, 3) static or (n, k, 3) per ray.

    A ray starting inside a circle hits its far side (a person standing on the sensor blinds
    it rather than being invisible).
    """
    n = len(origins)
    if circles.size == 0:
        return RayHits(np.full(n, np.inf), np.full(n, -1, dtype=np.int64), np.zeros(n))
    c = circles if circles.ndim == 3 else circles[None, :, :]
    if circles.ndim == 2:
        # f = o - c: f.d and |f|^2 split into per-ray and per-circle terms (matrix products).
        od = (origins * dirs).sum(axis=1)
        b = od[:, None] - dirs @ circles[:, 0:2].T
        cc = ((origins * origins).sum(axis=1)[:, None] - 2.0 * (origins @ circles[:, 0:2].T)
              + ((circles[:, 0:2] ** 2).sum(axis=1) - circles[:, 2] ** 2)[None, :])
    else:
        fx = origins[:, 0:1] - c[..., 0]
        fy = origins[:, 1:2] - c[..., 1]
        b = fx * dirs[:, 0:1] + fy * dirs[:, 1:2]
        cc = fx * fx + fy * fy - c[..., 2] ** 2
    disc = b * b - cc
    rows = np.arange(n)
    # Most rays miss every circle: solve the quadratic only where they do not.
    ri, ci = np.nonzero(disc >= 0.0)
    t = np.full(disc.shape, np.inf)
    if len(ri):
        bb = b[ri, ci]
        sq = np.sqrt(disc[ri, ci])
        t_near = -bb - sq
        tt = np.where(t_near > _EPS, t_near, -bb + sq)
        t[ri, ci] = np.where(tt > _EPS, tt, np.inf)
    j = np.argmin(t, axis=1)
    dist = t[rows, j]
    hit = np.isfinite(dist)
    cj = c[rows, j] if c.shape[0] == n else c[0, j]
    px = origins[:, 0] + np.where(hit, dist, 0.0) * dirs[:, 0] - cj[:, 0]
    py = origins[:, 1] + np.where(hit, dist, 0.0) * dirs[:, 1] - cj[:, 1]
    cos_inc = np.abs(px * dirs[:, 0] + py * dirs[:, 1]) / np.maximum(cj[:, 2], 1e-18)
    return RayHits(dist, np.where(hit, j, -1).astype(np.int64), np.where(hit, np.minimum(cos_inc, 1.0), 0.0))


def cast(origins: FloatArray, dirs: FloatArray, segs: FloatArray, circles: FloatArray) -> RayHits:
    """Nearest hit against segments and circles together (circle ids offset by len(segs))."""
    hs = cast_segments(origins, dirs, segs)
    hc = cast_circles(origins, dirs, circles)
    take_c = hc.dist < hs.dist
    m = len(segs)
    return RayHits(
        dist=np.where(take_c, hc.dist, hs.dist),
        prim=np.where(take_c, hc.prim + m, hs.prim),
        cos_inc=np.where(take_c, hc.cos_inc, hs.cos_inc),
    )


#: Above this many segments the angular broad phase beats testing every ray/segment pair.
SPARSE_MIN_SEGMENTS = 32


# Flat numeric kernel, over 60 lines on purpose: the simulator's hot path, one batch per scan.
def cast_segments_sparse(origins: FloatArray, dirs: FloatArray, segs: FloatArray) -> RayHits:
    """Same answer as :func:`cast_segments`, but only for ray/segment pairs that can meet.

    All rays of one scan start within a few decimetres of each other (the vehicle moves little
    in 125 ms), so each segment subtends an angular interval as seen from their centre, widened
    by the spread of the origins. Rays are sorted by direction angle; each segment is tested
    only against the rays inside its interval. A warehouse row is then tested against the few
    hundred beams that point at it instead of all of them.

    A flat numeric kernel (the simulator's hot path), kept in one piece for speed.
    """
    n, m = len(origins), len(segs)
    if m == 0 or n == 0:
        return cast_segments(origins, dirs, segs)
    c = origins.mean(axis=0)
    rho = float(np.sqrt(((origins - c) ** 2).sum(axis=1)).max()) + 1e-9
    ang = np.remainder(np.arctan2(dirs[:, 1], dirs[:, 0]), 2.0 * np.pi)
    order = np.argsort(ang, kind="stable")
    ang_sorted = ang[order]
    a, b = segs[:, 0:2] - c, segs[:, 2:4] - c
    b0 = np.arctan2(a[:, 1], a[:, 0])
    b1 = np.arctan2(b[:, 1], b[:, 0])
    delta = np.remainder(b1 - b0 + np.pi, 2.0 * np.pi) - np.pi
    start = np.where(delta >= 0, b0, b1)
    span = np.abs(delta)
    # Distance from the centre to each segment: origins within rho see it up to asin(rho/d)
    # further round; segments that (nearly) touch the origins are tested against every ray.
    e = b - a
    u = np.clip(-(a * e).sum(axis=1) / np.maximum((e * e).sum(axis=1), 1e-18), 0.0, 1.0)
    dseg = np.hypot(a[:, 0] + u * e[:, 0], a[:, 1] + u * e[:, 1])
    close = dseg <= 2.0 * rho
    margin = np.arcsin(np.minimum(1.0, rho / np.maximum(dseg, 1e-12))) + 1e-6
    start = np.remainder(start - margin, 2.0 * np.pi)
    span = np.where(close, 2.0 * np.pi, span + 2.0 * margin)
    full = span >= 2.0 * np.pi
    end = start + span
    # Intervals crossing 2*pi are split in two.
    lo1 = np.where(full, 0, np.searchsorted(ang_sorted, start, side="left"))
    hi1 = np.where(full, n, np.searchsorted(ang_sorted, np.minimum(end, 2.0 * np.pi), side="right"))
    wrap = ~full & (end > 2.0 * np.pi)
    lo2 = np.zeros(m, dtype=np.int64)
    hi2 = np.where(wrap, np.searchsorted(ang_sorted, end - 2.0 * np.pi, side="right"), 0)
    seg_ids = np.concatenate([np.arange(m), np.arange(m)])
    lo = np.concatenate([lo1, lo2])
    cnt = np.maximum(np.concatenate([hi1, hi2]) - lo, 0)
    total = int(cnt.sum())
    if total == 0:
        return RayHits(np.full(n, np.inf), np.full(n, -1, dtype=np.int64), np.zeros(n))
    pj = np.repeat(seg_ids, cnt)
    pos = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(total)
    pr = order[pos]
    # Elementwise ray/segment intersection for the candidate pairs.
    ox, oy = origins[pr, 0], origins[pr, 1]
    dx, dy = dirs[pr, 0], dirs[pr, 1]
    ax, ay = segs[pj, 0], segs[pj, 1]
    ex, ey = segs[pj, 2] - ax, segs[pj, 3] - ay
    wx, wy = ax - ox, ay - oy
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / den
        uu = (wx * dy - wy * dx) / den
    ok = (t > _EPS) & (uu >= 0.0) & (uu <= 1.0) & (np.abs(den) >= _PARALLEL)
    pr, pj, t = pr[ok], pj[ok], t[ok]
    dist = np.full(n, np.inf)
    np.minimum.at(dist, pr, t)
    prim = np.full(n, -1, dtype=np.int64)
    win = t == dist[pr]
    # Ties (a ray through a shared vertex): the lower segment index, as the dense caster picks.
    prim[pr[win][::-1]] = pj[win][::-1]
    hit = prim >= 0
    j = np.where(hit, prim, 0)
    exj, eyj = segs[j, 2] - segs[j, 0], segs[j, 3] - segs[j, 1]
    cos_inc = np.abs(dirs[:, 0] * eyj - dirs[:, 1] * exj) / np.maximum(np.hypot(exj, eyj), 1e-18)
    return RayHits(dist, prim, np.where(hit, cos_inc, 0.0))


def cast_segments_auto(origins: FloatArray, dirs: FloatArray, segs: FloatArray) -> RayHits:
    """Dense for small rooms, the angular broad phase for big ones."""
    if len(segs) >= SPARSE_MIN_SEGMENTS:
        return cast_segments_sparse(origins, dirs, segs)
    return cast_segments(origins, dirs, segs)
