"""Summed score-grid cells of search blocks: the correlative search's inner loop.

One function, two implementations that return the same integers: a numba kernel (the ``fast``
extra, which the lock installs) and numpy gathers, used when numba is not installed or when
``ROOMPOSE_KERNELS=numpy``. The kernel reads each cell once per shift and sums as it goes,
where numpy gathers every cell into a temporary, widens, weighs and sums it in four passes:
the eight CARMEN logs' searches take 0.5-0.6x the CPU with it (docs/realdata.md, "The
search's compiled kernel").

numba is imported on the first call, not with this module: importing it and loading the
cached kernel costs about 0.6 s and 110-120 MB RSS, which a process that never searches (a
CLI call that only tracks, the service's main process) should not pay.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Grid cells gathered per step of the numpy implementation: ~200k cells keep the index and
#: gathered arrays in the cache (1.5M cells were 1.8x slower on the real logs' searches).
_GATHER_CELLS = 200_000
_UINT16_MAX = int(np.iinfo(np.uint16).max)

#: ``ROOMPOSE_KERNELS``: ``auto`` (numba when installed) or ``numpy``.
KERNELS_ENV = "ROOMPOSE_KERNELS"

_Kernel = Callable[..., None]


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


def _numpy_forced() -> bool:
    return os.environ.get(KERNELS_ENV, "auto").strip().lower() == "numpy"


def configured_backend() -> str:
    """The implementation this process would use (``numba`` when it is installed and not
    turned off), found without loading numba: a caller that only reports it does not take on
    numba's memory (about 110-120 MB RSS)."""
    return "numpy" if _numpy_forced() or importlib.util.find_spec("numba") is None else "numba"


@functools.cache
def _load_compiled() -> tuple[_Kernel, _Kernel] | None:
    """The numba kernels (one shift, four shifts), compiled or loaded from numba's cache, once
    per process; None when numba is missing or turned off."""
    if _numpy_forced():
        return None
    try:
        import numba
    except ImportError:
        return None
    try:
        jit: Any = numba.njit(cache=True, nogil=True, boundscheck=False)
        return jit(_sums1), jit(_sums4)
    except RuntimeError:
        # No writable cache directory (a read-only install and home): compile in memory,
        # about 1 s per process more.
        jit = numba.njit(cache=False, nogil=True, boundscheck=False)
        return jit(_sums1), jit(_sums4)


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
    sums1, sums4 = kernels
    if len(shifts) == 1:
        one = np.empty(t.shape[0], dtype=np.int64)
        sums1(grid, cells, weights, t, x, y, width, shifts[0], one)
        return one[:, None]
    out = np.empty((t.shape[0], 4), dtype=np.int64)
    sums4(grid, cells, weights, t, x, y, width, *shifts, out)
    return out
