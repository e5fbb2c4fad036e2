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
    ok = (t > _EPS) & (u >= 0.0) & (u <= 1.0)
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
    fx = origins[:, 0:1] - c[..., 0]
    fy = origins[:, 1:2] - c[..., 1]
    b = fx * dirs[:, 0:1] + fy * dirs[:, 1:2]
    cc = fx * fx + fy * fy - c[..., 2] ** 2
    disc = b * b - cc
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(disc)
    t_near = -b - sq
    t = np.where(t_near > _EPS, t_near, -b + sq)
    t = np.where((disc >= 0.0) & (t > _EPS), t, np.inf)
    j = np.argmin(t, axis=1)
    rows = np.arange(n)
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
