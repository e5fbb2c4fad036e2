"""Summed score-grid cells of search blocks: the correlative search's inner loop.

Each function has two implementations that return the same integers: numba kernels (the
``fast`` extra, which the lock installs) and numpy, used when numba is not installed or when
``ROOMPOSE_KERNELS=numpy``.

- ``shifted_scores``, the block sums: the kernel reads each cell once per shift and sums as it
  goes, where numpy gathers every cell into a temporary, widens, weighs and sums it in four
  passes. The eight CARMEN logs' searches take 0.5-0.6x the CPU with it (docs/realdata.md,
  "The search's compiled kernel").
- ``rotated_cells``, ``inside_children`` and ``descend``: the search's steps around the sums
  (the turned points' distinct cells, the children kept at each level, the greedy descents),
  whose numpy passes over temporaries took about 40 % of a search's time once the sums were
  compiled (docs/realdata.md, "The search's other steps compiled").

numba is imported on the first call, not with this module: importing it and loading the
cached kernel costs about 0.6 s and 110-120 MB RSS, which a process that never searches (a
CLI call that only tracks, the service's main process) should not pay.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Grid cells gathered per step of the numpy implementation: ~200k cells keep the index and
#: gathered arrays in the cache (1.5M cells were 1.8x slower on the real logs' searches).
_GATHER_CELLS = 200_000
_UINT16_MAX = int(np.iinfo(np.uint16).max)

#: ``ROOMPOSE_KERNELS``: ``auto`` (numba when installed) or ``numpy``.
KERNELS_ENV = "ROOMPOSE_KERNELS"

_Kernel = Callable[..., Any]


def _sums1(grid: NDArray[np.uint8], cells: NDArray[np.int32], weights: NDArray[np.uint16],
           t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64], width: int,
           o0: int, out: NDArray[np.int64]) -> None:
    """The kernel of one shift (compiled by numba; as plain Python it is the reference)."""
    m = cells.shape[1]
    for i in range(t.shape[0]):
        ti = t[i]
        base = y[i] * width + x[i] + o0
        s = 0
        for c in range(m):
            s += int(grid[cells[ti, c] + base]) * int(weights[ti, c])
        out[i] = s


def _sums4(grid: NDArray[np.uint8], cells: NDArray[np.int32], weights: NDArray[np.uint16],
           t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64], width: int,
           o0: int, o1: int, o2: int, o3: int, out: NDArray[np.int64]) -> None:
    """The kernel of four shifts (a block's four children): each cell's index and weight are
    read once for all four."""
    m = cells.shape[1]
    for i in range(t.shape[0]):
        ti = t[i]
        base = y[i] * width + x[i]
        s0 = s1 = s2 = s3 = 0
        for c in range(m):
            p = cells[ti, c] + base
            w = int(weights[ti, c])
            s0 += int(grid[p + o0]) * w
            s1 += int(grid[p + o1]) * w
            s2 += int(grid[p + o2]) * w
            s3 += int(grid[p + o3]) * w
        out[i, 0] = s0
        out[i, 1] = s1
        out[i, 2] = s2
        out[i, 3] = s3


def _descend_k(levels: NDArray[np.uint8], plane: int, cells: NDArray[np.int32], weights: NDArray[np.uint16],
               t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64], width: int, top: int,
               ix1: int, iy1: int, leaf: NDArray[np.int64]) -> None:
    """The kernel of ``descend`` (x and y are overwritten with the leaves' cells): per level,
    ``_sums4``'s four sums of the block's children and the first best inside the box."""
    m = cells.shape[1]
    for i in range(t.shape[0]):
        ti = t[i]
        xi = x[i]
        yi = y[i]
        best = 0
        for level in range(top, 0, -1):
            half = 1 << (level - 1)
            o2 = half * width
            base = yi * width + xi + (level - 1) * plane
            s0 = s1 = s2 = s3 = 0
            for c in range(m):
                p = cells[ti, c] + base
                w = int(weights[ti, c])
                s0 += int(levels[p]) * w
                s1 += int(levels[p + half]) * w
                s2 += int(levels[p + o2]) * w
                s3 += int(levels[p + o2 + half]) * w
            # The first child (the block's own corner) is always inside; ties go to the first.
            best, dx, dy = s0, 0, 0
            if xi + half < ix1 and s1 > best:
                best, dx, dy = s1, half, 0
            if yi + half < iy1:
                if s2 > best:
                    best, dx, dy = s2, 0, half
                if xi + half < ix1 and s3 > best:
                    best, dx, dy = s3, half, half
            xi += dx
            yi += dy
        x[i] = xi
        y[i] = yi
        leaf[i] = best


def _inside_k(t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64], s4: NDArray[np.int64],
              half: int, ix1: int, iy1: int, ot: NDArray[np.int64], ox: NDArray[np.int64],
              oy: NDArray[np.int64], os: NDArray[np.int64]) -> int:
    """The kernel of ``inside_children``: writes the children inside the box, returns how many."""
    k = 0
    for i in range(t.shape[0]):
        for j in range(4):
            cx = x[i] + half * (j & 1)
            cy = y[i] + half * (j >> 1)
            if cx < ix1 and cy < iy1:
                ot[k] = t[i]
                ox[k] = cx
                oy[k] = cy
                os[k] = s4[i, j]
                k += 1
    return k


def _offsets_k(px: NDArray[np.float64], py: NDArray[np.float64], cos_t: NDArray[np.float64],
               sin_t: NDArray[np.float64], res: float, width: int, out: NDArray[np.int32]) -> None:
    """The kernel of ``numpy_offsets`` into ``out`` (n_theta, n)."""
    for t in range(cos_t.shape[0]):
        c = cos_t[t]
        s = sin_t[t]
        for i in range(px.shape[0]):
            # The same operations in the same order as ``numpy_offsets``: the same cells.
            ox = math.floor((c * px[i] - s * py[i]) / res + 0.5)
            oy = math.floor((s * px[i] + c * py[i]) / res + 0.5)
            out[t, i] = oy * width + ox


def _distinct_k(srt: NDArray[np.int32]) -> tuple[NDArray[np.int32], NDArray[np.uint16]]:
    """The kernel of ``numpy_distinct_cells`` on rows already sorted."""
    T, n = srt.shape
    m = 1
    for t in range(T):
        d = 1
        for i in range(1, n):
            d += srt[t, i] != srt[t, i - 1]
        m = max(m, d)
    cells = np.empty((T, m), dtype=np.int32)
    weights = np.zeros((T, m), dtype=np.uint16)
    for t in range(T):
        d = 0
        cells[t, 0] = srt[t, 0]
        weights[t, 0] = 1
        for i in range(1, n):
            if srt[t, i] != srt[t, i - 1]:
                d += 1
                cells[t, d] = srt[t, i]
            weights[t, d] += 1
        cells[t, d + 1:] = srt[t, 0]
    return cells, weights


def _numpy_forced() -> bool:
    return os.environ.get(KERNELS_ENV, "auto").strip().lower() == "numpy"


def configured_backend() -> str:
    """The implementation this process would use (``numba`` when it is installed and not
    turned off), found without loading numba: a caller that only reports it does not take on
    numba's memory (about 110-120 MB RSS)."""
    return "numpy" if _numpy_forced() or importlib.util.find_spec("numba") is None else "numba"


_KERNELS = (_sums1, _sums4, _descend_k, _inside_k, _offsets_k, _distinct_k)


@dataclass(frozen=True, slots=True)
class _Kernels:
    sums1: _Kernel
    sums4: _Kernel
    descend: _Kernel
    inside: _Kernel
    offsets: _Kernel
    distinct: _Kernel


@functools.cache
def _load_compiled() -> _Kernels | None:
    """The numba kernels, compiled or loaded from numba's cache, once per process; None when
    numba is missing or turned off."""
    if _numpy_forced():
        return None
    try:
        import numba
    except ImportError:
        return None
    try:
        jit: Any = numba.njit(cache=True, nogil=True, boundscheck=False)
        return _Kernels(*(jit(f) for f in _KERNELS))
    except RuntimeError:
        # No writable cache directory (a read-only install and home): compile in memory,
        # about 1 s per process more.
        jit = numba.njit(cache=False, nogil=True, boundscheck=False)
        return _Kernels(*(jit(f) for f in _KERNELS))


def backend() -> str:
    """Which implementation ``shifted_scores`` uses in this process: ``numba`` or ``numpy``."""
    return "numba" if _load_compiled() is not None else "numpy"


def warm_up() -> str:
    """Load the kernels now (numba's import and its cached machine code, about 0.6 s) instead
    of on the first search; returns ``backend()``. A service worker that is to use them calls
    it as it starts, so a sensor's first relocalization does not pay for it while frames wait."""
    grid = np.zeros(4, dtype=np.uint8)
    cells = np.zeros((1, 1), dtype=np.int32)
    weights = np.ones((1, 1), dtype=np.uint16)
    block = np.zeros(1, dtype=np.int64)
    shifted_scores(grid, cells, weights, block, block, block, 2, (0,), 1)
    shifted_scores(grid, cells, weights, block, block, block, 2, (0, 1, 2, 3), 1)
    rotated_cells(np.zeros((1, 2)), np.zeros(1), 1.0, 2)
    inside_children(block, block, block, np.zeros((1, 4), dtype=np.int64), 1, 2, 2)
    descend(np.zeros((2, 2, 2), dtype=np.uint8), cells, weights, block, block, block, 1, 2, 2, 1)
    return backend()


def numpy_shifted_scores(grid: NDArray[np.uint8], cells: NDArray[np.int32], weights: NDArray[np.uint16],
                         t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64],
                         width: int, shifts: tuple[int, ...], n_points: int) -> NDArray[np.int64]:
    """``shifted_scores`` in numpy gathers (the fallback)."""
    out = np.empty((t.shape[0], len(shifts)), dtype=np.int64)
    # Exact sums in the narrowest type that holds 255 x n: numpy reduces about twice as fast
    # into uint16 as into int64 (the result is the same integer).
    acc: type[np.unsignedinteger[Any]] = np.uint16 if 255 * n_points <= _UINT16_MAX else np.uint32
    chunk = max(1, _GATHER_CELLS // max(1, int(cells.shape[1])))
    for a in range(0, t.shape[0], chunk):
        e = a + chunk
        rows = t[a:e]
        idx = cells[rows] + (y[a:e] * width + x[a:e]).astype(np.int32)[:, None]
        w = weights[rows]
        for j, shift in enumerate(shifts):
            v = grid[shift:].take(idx).astype(acc)
            v *= w
            out[a:e, j] = v.sum(axis=1, dtype=acc)
    return out


def shifted_scores(grid: NDArray[np.uint8], cells: NDArray[np.int32], weights: NDArray[np.uint16],
                   t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64],
                   width: int, shifts: tuple[int, ...], n_points: int) -> NDArray[np.int64]:
    """(k, len(shifts)) sums of weight x grid cell over every block's cells, the block moved
    by each flat offset in ``shifts``.

    ``grid`` is one level's flat uint8 grid, ``width`` its row length; block i has rotation
    ``t[i]`` and lower-left cell (``x[i]``, ``y[i]``), all (k,) int64; ``cells`` (n_theta, m)
    int32 are each rotation's distinct flat cell offsets and ``weights`` (n_theta, m) how many
    points fall in each (0 for padding), ``n_points`` each rotation's points (every row of
    ``weights`` sums to it; it bounds the sums). The caller keeps every index inside the grid."""
    kernels = _load_compiled()
    if kernels is None or len(shifts) not in (1, 4):
        return numpy_shifted_scores(grid, cells, weights, t, x, y, width, shifts, n_points)
    if len(shifts) == 1:
        one = np.empty(t.shape[0], dtype=np.int64)
        kernels.sums1(grid, cells, weights, t, x, y, width, shifts[0], one)
        return one[:, None]
    out = np.empty((t.shape[0], 4), dtype=np.int64)
    kernels.sums4(grid, cells, weights, t, x, y, width, *shifts, out)
    return out


def numpy_offsets(pts: NDArray[np.float64], thetas: NDArray[np.float64], res: float, width: int) -> NDArray[np.int32]:
    """Flat grid offsets (n_theta, n) of the points (n, 2) turned by every heading (``thetas``,
    rad) on a grid of cell ``res`` (m) and row length ``width``."""
    # All rotations at once as one outer product: this batch is the search's flat kernel, so
    # the rotation is written here rather than one geom.rotate_points call per heading.
    c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    # The +0.5 centres the translation in its cell.
    ox = np.floor((c * pts[:, 0] - s * pts[:, 1]) / res + 0.5).astype(np.int64)
    oy = np.floor((s * pts[:, 0] + c * pts[:, 1]) / res + 0.5).astype(np.int64)
    return (oy * width + ox).astype(np.int32)  # int32 halves the gather traffic


def numpy_distinct_cells(offs: NDArray[np.int32]) -> tuple[NDArray[np.int32], NDArray[np.uint16]]:
    """Per row of ``offs`` (n_theta, n): its distinct values in ascending order and how often
    each occurs, padded to one width with the row's first value at weight 0."""
    T, n = offs.shape
    srt = np.sort(offs, axis=1)
    first = np.ones((T, n), dtype=bool)
    first[:, 1:] = srt[:, 1:] != srt[:, :-1]
    starts = np.flatnonzero(first)
    rows = starts // n
    ends = np.minimum(np.append(starts[1:], T * n), (rows + 1) * n)
    rank = (np.cumsum(first, axis=1) - 1).reshape(-1)[starts]
    m = int(rank.max()) + 1
    cells = np.repeat(srt[:, :1], m, axis=1)
    weights = np.zeros((T, m), dtype=np.uint16)
    cells[rows, rank] = srt.reshape(-1)[starts]
    weights[rows, rank] = ends - starts
    return cells, weights


def rotated_cells(pts: NDArray[np.float64], thetas: NDArray[np.float64], res: float,
                  width: int) -> tuple[NDArray[np.int32], NDArray[np.uint16]]:
    """``numpy_distinct_cells(numpy_offsets(pts, thetas, res, width))``: per heading, the
    distinct flat offsets (n_theta, m) of the turned points (n, 2), n >= 1, and how many points
    fall in each (``shifted_scores``' ``cells`` and ``weights``)."""
    kernels = _load_compiled()
    if kernels is None:
        return numpy_distinct_cells(numpy_offsets(pts, thetas, res, width))
    offs = np.empty((thetas.shape[0], pts.shape[0]), dtype=np.int32)
    kernels.offsets(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), np.cos(thetas),
                    np.sin(thetas), float(res), int(width), offs)
    # numpy's sort (vectorised) is far faster than a compiled one on rows of a few hundred.
    offs.sort(axis=1)
    cells, weights = kernels.distinct(offs)
    return cells, weights


def children_xy(x: NDArray[np.int64], y: NDArray[np.int64], half: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """x and y (4k,) of the four half-size children of each block at (``x``, ``y``), (k,):
    block by block, at dx, dy = (0, 0), (half, 0), (0, half), (half, half)."""
    return (np.repeat(x, 4) + np.tile(np.array([0, half, 0, half]), len(x)),
            np.repeat(y, 4) + np.tile(np.array([0, 0, half, half]), len(y)))


def inside_children(t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64], s4: NDArray[np.int64],
                    half: int, ix1: int, iy1: int) -> tuple[NDArray[np.int64], ...]:
    """The children of the blocks (``t``, ``x``, ``y``, all (k,)) with their scores ``s4``
    (k, 4) (children at dx, dy = (0, 0), (half, 0), (0, half), (half, half)) that lie inside
    x < ``ix1``, y < ``iy1``: their t, x, y and score, each (k',), in that order."""
    kernels = _load_compiled()
    if kernels is None:
        x4, y4 = children_xy(x, y, half)
        ok = (x4 < ix1) & (y4 < iy1)
        return np.repeat(t, 4)[ok], x4[ok], y4[ok], s4.reshape(-1)[ok]
    k = 4 * t.shape[0]
    out = tuple(np.empty(k, dtype=np.int64) for _ in range(4))
    n = kernels.inside(t, x, y, s4, half, ix1, iy1, *out)
    return tuple(a[:n] for a in out)


def descend(stack: NDArray[np.uint8], cells: NDArray[np.int32], weights: NDArray[np.uint16],
            t: NDArray[np.int64], x: NDArray[np.int64], y: NDArray[np.int64], top: int,
            ix1: int, iy1: int, n_points: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Greedy descents from the level-``top`` blocks (``t``, ``x``, ``y``, all (k,)) of the
    grids ``stack`` (L, H, W) (level 0 exact), each to the first best child inside the box at
    every level: the leaves' x and y and their scores."""
    width = int(stack.shape[2])
    kernels = _load_compiled()
    if kernels is None:
        leaf = np.zeros(len(t), dtype=np.int64)
        rows = np.arange(len(t))
        for level in range(top, 0, -1):
            half = 1 << (level - 1)
            x4, y4 = children_xy(x, y, half)
            ok = (x4 < ix1) & (y4 < iy1)
            s4 = numpy_shifted_scores(stack[level - 1].reshape(-1), cells, weights, t, x, y, width,
                                      (0, half, half * width, half * width + half), n_points)
            s4 = np.where(ok.reshape(-1, 4), s4, -1)
            j = rows * 4 + s4.argmax(axis=1)
            x, y, leaf = x4[j], y4[j], s4.reshape(-1)[j]
        return x, y, leaf
    x, y = x.copy(), y.copy()
    leaf = np.empty(len(t), dtype=np.int64)
    kernels.descend(stack.reshape(-1), stack.shape[1] * width, cells, weights, t, x, y, width, top, ix1, iy1, leaf)
    return x, y, leaf
