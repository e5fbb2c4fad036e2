"""Precomputed room fields: what every frame's fit and global search look up.

A room is turned once into *features* — each an oriented line ``n·p = d`` with a model sigma —
and a grid over the room that stores, per cell, the index of the nearest feature. The grid only
*picks* the feature; the residual of a point is then the exact point-to-line distance to that
feature, so accuracy does not depend on the grid resolution.

- Drawn walls (polygons, polylines): one feature per segment (its supporting line).
- Survey points ``[x, y, sigma]``: one feature per point, its normal estimated from the local
  neighbourhood (PCA), i.e. point-to-plane to the nearest survey point.

The same Euclidean distance transform gives a distance field, from which the global search
builds its coarse score grids (``correlative``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from roompose.core.geom import rotate_points, scatter_normals, transform_points
from roompose.core.room import Room
from roompose.core.types import FloatArray

#: Cells per field are capped so a 150 m x 80 m warehouse stays well inside the memory budget
#: (the resolution coarsens for big rooms; the residuals stay exact either way).
MAX_CELLS = 3_000_000


@dataclass(frozen=True)
class RoomField:
    """Features and the nearest-feature grid of one room.

    ``features`` is (m, 4) float64: nx, ny, d, sigma (line ``nx·x + ny·y = d``; sigma is the
    feature's own position uncertainty, 0 for drawn walls). Features from ``n_lines`` on are
    reflector posts (circles): their rows hold cx, cy, radius, sigma and the fit computes
    their exact point-to-circle residual. ``nearest`` is (h, w) int32 with the
    feature index nearest to each cell centre; ``dist`` is (h, w) float32, the distance from the
    cell centre to the nearest wall sample (metres).
    """

    features: FloatArray
    nearest: NDArray[np.int32]
    dist: NDArray[np.float32]
    origin: tuple[float, float]
    res: float
    from_points: bool
    anchors: FloatArray  # (m, 2) a point on each feature (segment midpoint / survey point)
    segments: FloatArray  # (k, 4) drawn segments (may be empty)
    n_lines: int = -1  # features[n_lines:] are circles; -1 = all lines

    @property
    def n_circles(self) -> int:
        return 0 if self.n_lines < 0 else int(self.features.shape[0]) - self.n_lines

    @cached_property
    def shape(self) -> tuple[int, int]:
        return (int(self.nearest.shape[0]), int(self.nearest.shape[1]))

    @cached_property
    def nearest_flat(self) -> NDArray[np.int32]:
        flat: NDArray[np.int32] = self.nearest.reshape(-1)
        return flat

    @cached_property
    def features_t(self) -> FloatArray:
        """(3, m) nx, ny, d rows: contiguous rows make the per-frame lookups cheap."""
        return np.ascontiguousarray(self.features[:, 0:3].T)

    @cached_property
    def features_g(self) -> FloatArray:
        """(4, m) rows nx, ny, 0, -d: the fit takes them straight into its Jacobian block."""
        g = np.zeros((4, int(self.features.shape[0])))
        g[0:2] = self.features[:, 0:2].T
        g[3] = -self.features[:, 2]
        return g

    @property
    def empty(self) -> bool:
        return bool(self.features.shape[0] == 0)

    def cell_of(self, xy: FloatArray) -> NDArray[np.intp]:
        """Flat cell index of room-frame points (n, 2), clipped to the grid."""
        h, w = self.shape
        ix = ((xy[:, 0] - self.origin[0]) * (1.0 / self.res)).astype(np.intp)
        iy = ((xy[:, 1] - self.origin[1]) * (1.0 / self.res)).astype(np.intp)
        np.clip(ix, 0, w - 1, out=ix)
        np.clip(iy, 0, h - 1, out=iy)
        return iy * w + ix

    def lookup(self, xy: FloatArray) -> NDArray[np.int32]:
        """Nearest feature index of each room-frame point."""
        idx: NDArray[np.int32] = self.nearest.ravel()[self.cell_of(xy)]
        return idx

    def residuals(self, xy: FloatArray) -> FloatArray:
        """Signed point-to-line distance of each room-frame point to its nearest feature."""
        fid = self.lookup(xy)
        f = self.features[fid]
        r: FloatArray = f[:, 0] * xy[:, 0] + f[:, 1] * xy[:, 1] - f[:, 2]
        if self.n_circles:
            c = fid >= self.n_lines
            r[c] = np.hypot(xy[c, 0] - f[c, 0], xy[c, 1] - f[c, 1]) - f[c, 2]
        return r

    def nbytes(self) -> int:
        return int(self.features.nbytes + self.nearest.nbytes + self.dist.nbytes + self.anchors.nbytes)


def _segment_features(seg: FloatArray) -> tuple[FloatArray, FloatArray]:
    d = seg[:, 2:4] - seg[:, 0:2]
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 1e-9
    seg, d, length = seg[keep], d[keep], length[keep]
    n = np.column_stack([-d[:, 1] / length, d[:, 0] / length])
    off = n[:, 0] * seg[:, 0] + n[:, 1] * seg[:, 1]
    feats = np.column_stack([n, off, np.zeros(len(seg))])
    mids = 0.5 * (seg[:, 0:2] + seg[:, 2:4])
    return feats, mids


def point_normals(xy: FloatArray, k: int = 8) -> FloatArray:
    """Unit normals of survey points from the PCA of their k nearest neighbours (vectorised)."""
    m = xy.shape[0]
    if m < 3:
        return np.tile(np.array([1.0, 0.0]), (m, 1))
    k = min(k, m)
    _, nb = cKDTree(xy).query(xy, k=k)
    nbp = xy[nb]  # (m, k, 2)
    c = nbp - nbp.mean(axis=1, keepdims=True)
    sxx = np.einsum("mk,mk->m", c[:, :, 0], c[:, :, 0])
    syy = np.einsum("mk,mk->m", c[:, :, 1], c[:, :, 1])
    sxy = np.einsum("mk,mk->m", c[:, :, 0], c[:, :, 1])
    return scatter_normals(sxx, sxy, syy)


def _choose_res(bounds: tuple[float, float, float, float], margin: float, res: float) -> float:
    w = bounds[2] - bounds[0] + 2 * margin
    h = bounds[3] - bounds[1] + 2 * margin
    return max(res, math.sqrt(w * h / MAX_CELLS))


@dataclass(frozen=True)
class _Features:
    """Features (m, 4), an anchor per feature (m, 2), and wall samples (k, 2) with the feature
    each belongs to (k,), from which the nearest-feature grid is drawn."""

    feats: FloatArray
    anchors: FloatArray
    samples: FloatArray
    labels: NDArray[np.int32]


def _point_features(points: FloatArray) -> _Features:
    """One feature per survey point [x, y, sigma]: point-to-plane to its estimated normal."""
    pts = points[:, :2].astype(np.float64)
    n = point_normals(pts)
    feats = np.column_stack([n, (n * pts).sum(axis=1), points[:, 2]])
    return _Features(feats, pts, pts, np.arange(len(pts), dtype=np.int32))


def _wall_features(seg: FloatArray, res: float) -> _Features:
    """One feature per drawn segment, each sampled at half a cell so no wall cell is skipped."""
    if not len(seg):
        return _Features(np.zeros((0, 4)), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int32))
    feats, anchors = _segment_features(seg)
    keep = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) > 1e-9
    s = seg[keep]
    length = np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])
    counts = np.maximum(2, np.ceil(length / (0.5 * res)).astype(np.int64) + 1)
    sid = np.repeat(np.arange(len(s)), counts)
    starts = np.cumsum(counts) - counts
    u = (np.arange(counts.sum()) - np.repeat(starts, counts)) / np.repeat(counts - 1, counts)
    samples = s[sid, 0:2] + u[:, None] * (s[sid, 2:4] - s[sid, 0:2])
    return _Features(feats, anchors, samples, sid.astype(np.int32))


def _with_posts(f: _Features, room: Room, radius: float) -> tuple[_Features, int]:
    """Reflector posts (circles of ``radius``) appended after the lines; and where they start
    (-1 without posts)."""
    refl = room.reflectors() if radius > 0 else ()
    if not refl:
        return f, -1
    n_lines = int(f.feats.shape[0])
    cxy = np.array([[lm.x, lm.y] for lm in refl])
    circ = np.column_stack([cxy, np.full(len(refl), radius), np.zeros(len(refl))])
    a = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    ring = (cxy[:, None, :] + radius * np.stack([np.cos(a), np.sin(a)], axis=1)[None])
    labels = np.concatenate([f.labels, n_lines + np.repeat(np.arange(len(refl)), len(a))]).astype(np.int32)
    return _Features(np.vstack([f.feats, circ]), np.vstack([f.anchors, cxy]),
                     np.vstack([f.samples, ring.reshape(-1, 2)]), labels), n_lines


def _nearest_grid(f: _Features, x0: float, y0: float, res: float, h: int, w: int,
                  ) -> tuple[NDArray[np.int32], FloatArray]:
    """Nearest feature per cell (h, w) and the distance to the nearest wall sample (h, w, m),
    from one Euclidean distance transform of the samples' cells."""
    label_img = np.full((h, w), -1, dtype=np.int32)
    ix = np.clip(((f.samples[:, 0] - x0) / res).astype(np.intp), 0, w - 1)
    iy = np.clip(((f.samples[:, 1] - y0) / res).astype(np.intp), 0, h - 1)
    label_img[iy, ix] = f.labels
    dist, (ny_, nx_) = ndimage.distance_transform_edt(
        label_img < 0, return_distances=True, return_indices=True
    )
    nearest: NDArray[np.int32] = label_img[ny_, nx_].astype(np.int32)
    return nearest, dist * res


def build_field(
    room: Room,
    res: float = 0.05,
    margin: float = 2.0,
    use_points: bool | None = None,
    reflector_radius: float = 0.04,
) -> RoomField:
    """Precompute the features and grids of ``room`` (done once per room).

    Reflector landmarks become posts of ``reflector_radius`` (0 = ignore them): their returns
    sit centimetres in front of the wall and would otherwise bias the fit.
    """
    seg = room.segments()
    has_points = room.points is not None and len(room.points) >= 3
    from_points = has_points if use_points is None else (use_points and has_points)
    bounds = room.bounds()
    res = _choose_res(bounds, margin, res)
    x0, y0 = bounds[0] - margin, bounds[1] - margin
    w = max(1, math.ceil((bounds[2] - bounds[0] + 2 * margin) / res))
    h = max(1, math.ceil((bounds[3] - bounds[1] + 2 * margin) / res))
    if from_points:
        assert room.points is not None
        f = _point_features(room.points)
    else:
        f = _wall_features(seg, res)
    if f.feats.shape[0] == 0:
        return RoomField(
            features=np.zeros((0, 4)),
            nearest=np.zeros((1, 1), dtype=np.int32),
            dist=np.full((1, 1), np.inf, dtype=np.float32),
            origin=(x0, y0),
            res=res,
            from_points=from_points,
            anchors=np.zeros((0, 2)),
            segments=seg,
        )
    f, n_lines = _with_posts(f, room, reflector_radius)
    nearest, dist_m = _nearest_grid(f, x0, y0, res, h, w)
    return RoomField(
        features=np.ascontiguousarray(f.feats, dtype=np.float64),
        nearest=nearest,
        dist=dist_m.astype(np.float32),
        origin=(x0, y0),
        res=res,
        from_points=from_points,
        anchors=f.anchors,
        segments=seg,
        n_lines=n_lines,
    )


def room_symmetries(room: Room, field: RoomField, tol: float = 0.02) -> list[FloatArray]:
    """Rigid motions S (x, y, theta) that map the room onto itself: 90°, 180° and 270° turns about
    the centre of its bounds. A pose P and S ⊕ P then see the same walls (a scan cannot tell
    them apart unless reflectors or the prior do), so relocalization reports them as twins.
    """
    if field.empty:
        return []
    seg = room.segments()
    if room.points is not None and len(room.points) >= 3:
        samples = room.points[:, :2]
    elif len(seg):
        length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
        counts = np.maximum(2, np.ceil(length / 0.1).astype(np.int64))
        sid = np.repeat(np.arange(len(seg)), counts)
        starts = np.cumsum(counts) - counts
        u = (np.arange(counts.sum()) - np.repeat(starts, counts) + 0.5) / np.repeat(counts, counts)
        samples = seg[sid, 0:2] + u[:, None] * (seg[sid, 2:4] - seg[sid, 0:2])
    else:
        return []
    x0, y0, x1, y1 = room.bounds()
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    out: list[FloatArray] = []
    for k in (1, 2, 3):
        th = 0.5 * math.pi * k
        # Rotation about (cx, cy) as a pose: t = centre - R·centre.
        rc = rotate_points(th, np.array([[cx, cy]]))[0]
        t = np.array([cx - rc[0], cy - rc[1], th])
        moved = transform_points(t, samples)
        if float(np.mean(np.abs(field.residuals(moved)) < tol)) >= 0.99:
            out.append(t)
    return out
