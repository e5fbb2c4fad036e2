"""The correlative search's block scores: the compiled kernel and the numpy fallback give the
same integers as reading every cell one by one, and the environment picks the implementation."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from roompose.core.align import block_scores


def _case(n_points: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                             np.ndarray, np.ndarray, int]:
    """A random uint8 grid, rotations whose cells repeat (weights > 1) with a zero-weight pad,
    and blocks placed so that every shifted read stays inside the grid."""
    rng = np.random.default_rng(seed)
    width, height = 97, 83
    # High scores, so that 300 points' sums pass 65535: the uint16 sums would wrap there.
    grid = rng.integers(200, 256, width * height, dtype=np.uint8)
    n_theta, m = 5, 40
    rows_y = rng.integers(0, 20, (n_theta, m))
    rows_x = rng.integers(0, 20, (n_theta, m))
    cells = (rows_y * width + rows_x).astype(np.int32)
    # Every row's points over its first m - 3 cells; the last three are padding, weighing 0.
    weights = np.zeros((n_theta, m), dtype=np.uint16)
    weights[:, :-3] = rng.multinomial(n_points, np.full(m - 3, 1.0 / (m - 3)), size=n_theta)
    k = 300
    t = rng.integers(0, n_theta, k).astype(np.int64)
    x = rng.integers(0, width - 40, k).astype(np.int64)
    y = rng.integers(0, height - 40, k).astype(np.int64)
    return grid, cells, weights, t, x, y, width


def _naive(grid: np.ndarray, cells: np.ndarray, weights: np.ndarray, t: np.ndarray, x: np.ndarray,
           y: np.ndarray, width: int, shifts: tuple[int, ...]) -> np.ndarray:
    g = grid.astype(np.int64)
    return np.array([[sum(int(g[cells[ti, c] + yi * width + xi + s]) * int(weights[ti, c])
                          for c in range(cells.shape[1])) for s in shifts]
                     for ti, xi, yi in zip(t, x, y, strict=True)], dtype=np.int64)


# 120 points: the numpy path sums in uint16; 300 points (255 x 300 > 65535): in uint32.
@pytest.mark.parametrize("n_points", [120, 300])
@pytest.mark.parametrize("shifts", [(0,), (3,), (0, 2, 2 * 97, 2 * 97 + 2), (0, 1, 5)])
def test_both_implementations_equal_the_cell_by_cell_sum(n_points: int, shifts: tuple[int, ...]) -> None:
    case = _case(n_points, n_points + len(shifts))
    want = _naive(*case, shifts)
    assert np.array_equal(block_scores.numpy_shifted_scores(*case, shifts, n_points), want)
    assert np.array_equal(block_scores.shifted_scores(*case, shifts, n_points), want)


def test_the_lock_installs_the_compiled_kernel() -> None:
    # requirements.lock carries the ``fast`` extra: the suite runs the search on the kernel
    # users of ``make`` get (and the test above compares it with the fallback).
    if os.environ.get(block_scores.KERNELS_ENV, "auto").lower() == "numpy":
        pytest.fail(f"{block_scores.KERNELS_ENV}=numpy is set: the kernel is not under test")
    assert block_scores.warm_up() == "numba"


def test_roompose_kernels_numpy_selects_the_fallback() -> None:
    code = "from roompose.core.align import block_scores; print(block_scores.backend())"
    env = {**os.environ, block_scores.KERNELS_ENV: "numpy"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "numpy"


def test_the_configured_backend_is_found_without_loading_numba() -> None:
    code = ("import sys; from roompose.core.align import block_scores as b; "
            "print(b.configured_backend(), 'numba' in sys.modules, b.backend(), 'numba' in sys.modules)")
    for value, want in (("auto", "numba False numba True"), ("numpy", "numpy False numpy False")):
        env = {**os.environ, block_scores.KERNELS_ENV: value}
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == want
