"""Scene geometry for the simulator: what a room document means to a ray.

A :class:`Scene` is a room compiled into the two primitive kinds the ray caster knows: wall
segments (every polygon edge and polyline piece) and circles (reflector posts). It also
answers the free-space questions trajectories need (inside the hall, outside obstacles,
distance to the nearest wall), all vectorised over many query points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roompose.core.room import Room
from roompose.core.types import FloatArray

#: Radius of a NAV-350 reflector post (m). The room document stores only the centre.
REFLECTOR_RADIUS = 0.04

#: Relative reflectivity of the primitive kinds: it drives the RSSI and, inside a beam
#: footprint that straddles an edge, how strongly each surface pulls the blended range.
REFLECTIVITY_WALL = 1.0
REFLECTIVITY_REFLECTOR = 12.0
REFLECTIVITY_PERSON = 0.6


@dataclass(frozen=True)
class Scene:
    """A room as ray-castable primitives.

    ``segments`` is (m, 4) of x0, y0, x1, y1; ``circles`` is (k, 3) of cx, cy, r for the static
    circles (reflectors, in ``room.reflectors()`` order). ``obstacles`` are the polygons after
    the outer boundary.
    """

    room: Room
    segments: FloatArray
    circles: FloatArray
    reflector_ids: tuple[str, ...]
    outer: FloatArray | None
    obstacles: tuple[FloatArray, ...]

    @staticmethod
    def from_room(room: Room, reflector_radius: float = REFLECTOR_RADIUS) -> Scene:
        refl = room.reflectors()
        circles = np.array(
            [[lm.x, lm.y, reflector_radius] for lm in refl], dtype=np.float64
        ).reshape(-1, 3)
        return Scene(
            room=room,
            segments=room.segments(),
            circles=circles,
            reflector_ids=tuple(lm.id for lm in refl),
            outer=room.outer,
            obstacles=tuple(room.polygons[1:]),
        )

    @property
    def n_segments(self) -> int:
        return int(self.segments.shape[0])

    def wall_distance(self, pts: FloatArray) -> FloatArray:
        """Distance from each point (n, 2) to the nearest wall segment or reflector surface."""
        d = segment_distance(pts, self.segments)
        if len(self.circles):
            dc = np.hypot(
                pts[:, None, 0] - self.circles[None, :, 0], pts[:, None, 1] - self.circles[None, :, 1]
            ) - self.circles[None, :, 2]
            d = np.minimum(d, np.abs(dc).min(axis=1))
        return d

    def is_free(self, pts: FloatArray, clearance: float = 0.0) -> np.ndarray:
        """True where a point is inside the outer polygon, outside every obstacle and at least
        ``clearance`` from every wall."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        ok = np.ones(len(pts), dtype=bool)
        if self.outer is not None:
            ok &= points_in_polygon(pts, self.outer)
        for poly in self.obstacles:
            ok &= ~points_in_polygon(pts, poly)
        if clearance > 0.0 and len(self.segments):
            ok &= self.wall_distance(pts) >= clearance
        return ok

    def sample_bounds(self) -> tuple[float, float, float, float]:
        if self.outer is not None:
            lo, hi = self.outer.min(axis=0), self.outer.max(axis=0)
            return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
        return self.room.bounds()


def points_in_polygon(pts: FloatArray, poly: FloatArray) -> np.ndarray:
    """Even-odd rule, vectorised over points (n, 2) and polygon edges."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0 = poly[None, :, 0], poly[None, :, 1]
    nxt = np.roll(poly, -1, axis=0)
    x1, y1 = nxt[None, :, 0], nxt[None, :, 1]
    straddle = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    crossings = straddle & (x < xc)
    return np.asarray((crossings.sum(axis=1) % 2) == 1)


def segment_distance(pts: FloatArray, segs: FloatArray) -> FloatArray:
    """Distance from each point (n, 2) to the nearest of the segments (m, 4)."""
    if len(segs) == 0:
        return np.full(len(pts), np.inf)
    a = segs[None, :, 0:2]
    e = segs[None, :, 2:4] - segs[None, :, 0:2]
    w = pts[:, None, :] - a
    ee = np.maximum((e * e).sum(axis=2), 1e-18)
    u = np.clip((w * e).sum(axis=2) / ee, 0.0, 1.0)
    d = w - u[..., None] * e
    return np.asarray(np.sqrt((d * d).sum(axis=2)).min(axis=1))


def segments_clear(p0: FloatArray, p1: FloatArray, scene: Scene, clearance: float) -> np.ndarray:
    """True for each straight move p0[i] → p1[i] that keeps ``clearance`` from every wall.

    Both ends free and no wall crossed means the whole move stays in the same free region, so
    the clearance is the segment-to-segment distance: no sampling along the move is needed.
    """
    p0 = np.asarray(p0, dtype=np.float64).reshape(-1, 2)
    p1 = np.asarray(p1, dtype=np.float64).reshape(-1, 2)
    ok = scene.is_free(p0, clearance) & scene.is_free(p1, clearance)
    ok &= ~_crosses_any(p0, p1, scene.segments)
    if len(scene.segments):
        segs = scene.segments
        moves = np.hstack([p0, p1])
        # Segment-segment distance of non-crossing segments: the least of the four
        # endpoint-to-other-segment distances.
        d = np.minimum(
            _point_seg_dist(p0[:, None, :], segs[None]), _point_seg_dist(p1[:, None, :], segs[None])
        )
        d = np.minimum(d, _point_seg_dist(segs[None, :, 0:2], moves[:, None, :]))
        d = np.minimum(d, _point_seg_dist(segs[None, :, 2:4], moves[:, None, :]))
        ok &= d.min(axis=1) >= clearance
    if len(scene.circles):
        moves = np.hstack([p0, p1])
        dc = _point_seg_dist(scene.circles[None, :, 0:2], moves[:, None, :]) - scene.circles[None, :, 2]
        ok &= dc.min(axis=1) >= clearance
    return np.asarray(ok)


def _point_seg_dist(p: FloatArray, s: FloatArray) -> FloatArray:
    """Broadcast distance from points p (..., 2) to segments s (..., 4)."""
    a = s[..., 0:2]
    e = s[..., 2:4] - a
    w = p - a
    ee = np.maximum((e * e).sum(axis=-1), 1e-18)
    u = np.clip((w * e).sum(axis=-1) / ee, 0.0, 1.0)
    d = w - u[..., None] * e
    return np.asarray(np.sqrt((d * d).sum(axis=-1)))


def _crosses_any(p0: FloatArray, p1: FloatArray, segs: FloatArray) -> np.ndarray:
    if len(segs) == 0:
        return np.zeros(len(p0), dtype=bool)
    d = (p1 - p0)[:, None, :]
    a, b = segs[None, :, 0:2], segs[None, :, 2:4]
    e = b - a

    def cross(u: FloatArray, v: FloatArray) -> FloatArray:
        return np.asarray(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])

    den = cross(d, e)
    w = a - p0[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(w, e) / den
        s = cross(w, d) / den
    hit = (np.abs(den) > 1e-12) & (t >= 0) & (t <= 1) & (s >= 0) & (s <= 1)
    return np.asarray(hit.any(axis=1))
