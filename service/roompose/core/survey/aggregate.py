"""Phase 3: statistical aggregation.

All returns in the room frame are thinned to a one-cell-wide boundary skeleton; per skeleton
cell the robust centre (median offset along the local normal) and spread (1.4826·MAD) become
the ``points`` [x, y, sigma]. Cells seen in too few frames (people walking by) are dropped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from roompose.core.align import paper as align
from roompose.core.deskew import deskew
from roompose.core.geom import transform_points
from roompose.core.survey.frames import Frame
from roompose.core.types import FloatArray

#: Free-space evidence is gathered from every FREE_STRIDE-th frame (it only has to outvote
#: transient returns, not measure anything).
FREE_STRIDE = 4


@dataclass(frozen=True)
class _Grid:
    """The aggregation grid: origin, cell size, shape and every return's flat cell."""

    lo: FloatArray  # (2,) origin (m)
    res: float
    h: int
    w: int
    flat: NDArray[np.int64]  # (n,) flat cell of each return

    def cells(self, xy: FloatArray) -> NDArray[np.int64]:
        """Flat cells of points (m, 2) inside the grid (points outside are dropped)."""
        inside = (xy[:, 0] >= self.lo[0]) & (xy[:, 1] >= self.lo[1])
        fx = ((xy[inside, 0] - self.lo[0]) / self.res).astype(np.int64)
        fy = ((xy[inside, 1] - self.lo[1]) / self.res).astype(np.int64)
        ok = (fx < self.w) & (fy < self.h)
        out: NDArray[np.int64] = fy[ok] * self.w + fx[ok]
        return out


def _grid(world: FloatArray, res: float) -> _Grid:
    lo = world.min(axis=0) - 0.2
    hi = world.max(axis=0) + 0.2
    w = math.ceil(float(hi[0] - lo[0]) / res) + 1
    h = math.ceil(float(hi[1] - lo[1]) / res) + 1
    ix = ((world[:, 0] - lo[0]) / res).astype(np.int64)
    iy = ((world[:, 1] - lo[1]) / res).astype(np.int64)
    return _Grid(lo, res, h, w, iy * w + ix)


def _skeleton(world: FloatArray, g: _Grid, min_frames: int, nms: float,
              ) -> tuple[NDArray[np.bool_], FloatArray, FloatArray]:
    """The one-cell-wide boundary skeleton (h, w) and the per-cell normal (h, w) x, y."""
    h, w, res = g.h, g.w, g.res
    cnt = np.bincount(g.flat, minlength=h * w).reshape(h, w).astype(np.float64)
    sm = ndimage.gaussian_filter(cnt, 1.0)
    nrm = align.estimate_normals(world, res, (float(g.lo[0]), float(g.lo[1])), (h, w), window=2)
    # Per-cell normal (from any point of the cell; they share their neighbourhood moments).
    cnx_f = np.zeros(h * w)
    cny_f = np.zeros(h * w)
    cnx_f[g.flat] = nrm[:, 0]
    cny_f[g.flat] = nrm[:, 1]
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
    return skel, cnx, cny


@dataclass(frozen=True)
class _Cells:
    """Robust statistics per skeleton cell that returns were assigned to."""

    uniq: NDArray[np.int64]  # (c,) flat cell
    med: FloatArray  # (c,) median offset along the cell's normal (m)
    mad: FloatArray  # (c,) median absolute deviation of the offsets (m)
    frames_per: NDArray[np.int64]  # (c,) distinct frames seen in the cell


def _cell_statistics(world: FloatArray, frame_id: NDArray[np.int64], n_frames: int, g: _Grid,
                     skel: NDArray[np.bool_], cnx: FloatArray, cny: FloatArray, band: float,
                     ) -> _Cells | None:
    """Assign every return to its nearest skeleton cell; median and MAD of the offsets."""
    w, res, flat = g.w, g.res, g.flat
    dist, (ny_, nx_) = ndimage.distance_transform_edt(~skel, return_indices=True)
    near = (ny_ * w + nx_).ravel()[flat]
    ncx = cnx.ravel()[near]
    ncy = cny.ravel()[near]
    cx = g.lo[0] + (near % w + 0.5) * res
    cy = g.lo[1] + (near // w + 0.5) * res
    off = ncx * (world[:, 0] - cx) + ncy * (world[:, 1] - cy)
    ok = (np.abs(off) <= band) & (dist.ravel()[flat] * res <= 2.0 * res)
    gi_, o, fr = near[ok], off[ok], frame_id[ok]
    if len(gi_) == 0:
        return None
    order = np.lexsort((o, gi_))
    gi_, o, fr = gi_[order], o[order], fr[order]
    uniq, start, count = np.unique(gi_, return_index=True, return_counts=True)
    med = 0.5 * (o[start + (count - 1) // 2] + o[start + count // 2])
    dev = np.abs(o - np.repeat(med, count))
    gi = np.repeat(np.arange(len(uniq)), count)
    order2 = np.lexsort((dev, gi))
    dev = dev[order2]
    mad = 0.5 * (dev[start + (count - 1) // 2] + dev[start + count // 2])
    # Distinct frames per cell: people walking by leave few.
    pair = np.unique(gi.astype(np.int64) * (n_frames + 1) + fr)
    frames_per = np.bincount(pair // (n_frames + 1), minlength=len(uniq))
    return _Cells(uniq, med, mad, frames_per)


def _seen_through(g: _Grid, free: Sequence[FloatArray]) -> FloatArray:
    """Per flat cell: how many frames saw through it (scaled back by the frame stride)."""
    seen = np.zeros(g.h * g.w)
    for fp in free:  # one bincount per frame: distinct frames per cell
        seen[np.unique(g.cells(fp))] += 1
    # The beams were thinned (every 4th beam of every FREE_STRIDE-th frame): a cell's
    # neighbourhood stands for it, and the count is scaled back by the frame stride.
    through: FloatArray = FREE_STRIDE * ndimage.maximum_filter(seen.reshape(g.h, g.w), size=3).ravel()
    return through


def aggregate(
    world: FloatArray, frame_id: NDArray[np.int64], n_frames: int, *, res: float = 0.02,
    min_frames: int | None = None, band: float = 0.05, nms: float = 0.12,
    free: Sequence[FloatArray] | None = None,
) -> FloatArray:
    """Robust boundary points (m, 3) [x, y, sigma] from all returns (n, 2) in the room frame.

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
    g = _grid(world, res)
    skel, cnx, cny = _skeleton(world, g, min_frames, nms)
    if not skel.any():
        return np.zeros((0, 3))
    cells = _cell_statistics(world, frame_id, n_frames, g, skel, cnx, cny, band)
    if cells is None:
        return np.zeros((0, 3))
    keep = cells.frames_per >= min_frames
    if free is not None:
        keep &= _seen_through(g, free)[cells.uniq] <= 2 * cells.frames_per
    u = cells.uniq[keep]
    px = g.lo[0] + (u % g.w + 0.5) * res + cells.med[keep] * cnx.ravel()[u]
    py = g.lo[1] + (u // g.w + 0.5) * res + cells.med[keep] * cny.ravel()[u]
    sig = np.maximum(1.4826 * cells.mad[keep], 1e-4)
    return np.column_stack([px, py, sig])


def free_space(frames: list[Frame], poses: FloatArray, tw: FloatArray, good: NDArray[np.bool_],
               step: float = 0.1, margin: float = 0.3) -> list[FloatArray]:
    """Points along the beams of every ``FREE_STRIDE``-th frame (every 4th steep beam, every
    ``step`` m, up to ``margin`` before the return): space the sensor saw through."""
    out: list[FloatArray] = []
    for k in range(0, len(frames), FREE_STRIDE):
        if not good[k]:
            continue
        f = frames[k]
        xy = deskew(f.xy[f.steep][::4], f.times[f.steep][::4], tw[k], series=False)
        r = np.hypot(xy[:, 0], xy[:, 1])
        if len(r) == 0:
            continue
        s = np.arange(step, float(r.max()), step)
        frac = s[None, :] / np.maximum(r[:, None], 1e-9)
        m = s[None, :] < (r[:, None] - margin)
        local = (xy[:, None, :] * frac[:, :, None])[m]
        out.append(transform_points(poses[k], local))
    return out
