"""The correlative search's block scores: the compiled kernel and the numpy fallback give the
same integers as reading every cell one by one, and the environment picks the implementation."""

from __future__ import annotations

import math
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


# --------------------------------------------------------------------------------------------
# The search's other compiled steps against their numpy implementations (``_load_compiled``
# patched to None runs the fallback in this process).


def _numpy_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(block_scores, "_load_compiled", lambda: None)


def test_rotated_cells_are_the_distinct_offsets_of_the_turned_points(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bugs caught: a cell rounded another way than the numpy offsets (a float operation
    reordered), a repeated cell counted twice or its count lost, the padding not the row's
    first cell at weight 0. Points on cell edges, repeated points and a 0.1 m grid."""
    rng = np.random.default_rng(71)
    res, width = 0.1, 613
    edges = (rng.integers(-300, 300, (60, 2)) + 0.5) * res  # x.5 cells at heading 0
    pts = np.vstack([rng.uniform(-25.0, 25.0, (150, 2)), edges, edges[:20], np.zeros((3, 2))])
    thetas = np.concatenate([[0.0, math.pi / 2, -math.pi], rng.uniform(-math.pi, math.pi, 200)])
    want = block_scores.numpy_distinct_cells(block_scores.numpy_offsets(pts, thetas, res, width))
    got = block_scores.rotated_cells(pts, thetas, res, width)
    assert block_scores.backend() == "numba"
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert got[1].dtype == np.uint16 and got[0].dtype == np.int32
    assert bool(np.all(got[1].sum(axis=1) == len(pts))) and int(got[1].max()) >= 3
    _numpy_only(monkeypatch)
    again = block_scores.rotated_cells(pts, thetas, res, width)
    assert np.array_equal(again[0], want[0]) and np.array_equal(again[1], want[1])


def _blocks_near_the_edge(rng: np.random.Generator, k: int, ix1: int, iy1: int,
                          n_theta: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = rng.integers(0, n_theta, k).astype(np.int64)
    x = rng.integers(ix1 - 12, ix1, k).astype(np.int64)
    y = rng.integers(iy1 - 12, iy1, k).astype(np.int64)
    return t, x, y


def test_children_inside_the_box(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bugs caught: a child past the box's end kept or one inside dropped, the children's
    order (dx first, then dy), a child's score taken from another."""
    rng = np.random.default_rng(72)
    t, x, y = _blocks_near_the_edge(rng, 400, 90, 70, 5)
    s4 = rng.integers(0, 1000, (400, 4)).astype(np.int64)
    for half in (2, 4, 8):
        got = block_scores.inside_children(t, x, y, s4, half, 90, 70)
        dx, dy = np.array([0, half, 0, half]), np.array([0, 0, half, half])
        want = [(ti, xi + a, yi + b, s) for ti, xi, yi, row in zip(t, x, y, s4, strict=True)
                for a, b, s in zip(dx, dy, row, strict=True) if xi + a < 90 and yi + b < 70]
        assert 0 < len(want) < 4 * len(t)
        assert [tuple(int(v) for v in c) for c in zip(*got, strict=True)] == want
        with monkeypatch.context() as m:
            _numpy_only(m)
            slow = block_scores.inside_children(t, x, y, s4, half, 90, 70)
        assert all(np.array_equal(a, b) for a, b in zip(got, slow, strict=True))


def test_descents_take_the_first_best_child_inside_the_box(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bugs caught: a tie taken by a later child, a child past the box's end taken, a level
    skipped or read from the wrong plane of the stack. Oracle: the numpy descents, on a grid of
    few values (many ties) with blocks at the box's edge."""
    rng = np.random.default_rng(73)
    depth, h, w = 4, 64, 80
    stack = rng.choice(np.array([0, 100, 200, 250], dtype=np.uint8), (depth + 1, h, w))
    cells = rng.integers(0, 6, (3, 5)).astype(np.int32) * w + rng.integers(0, 6, (3, 5)).astype(np.int32)
    weights = rng.integers(0, 3, (3, 5)).astype(np.uint16)
    ix1, iy1 = 40, 30
    t, x, y = _blocks_near_the_edge(rng, 300, ix1, iy1, 3)
    for top in (1, 3, depth):
        got = block_scores.descend(stack, cells, weights, t, x, y, top, ix1, iy1, int(weights.sum(axis=1).max()))
        with monkeypatch.context() as m:
            _numpy_only(m)
            want = block_scores.descend(stack, cells, weights, t, x, y, top, ix1, iy1, 15)
        assert all(np.array_equal(a, b) for a, b in zip(got, want, strict=True))
        assert bool(np.all(got[0] < ix1)) and bool(np.all(got[1] < iy1))
        assert bool(np.any(got[0] != x))  # the descents moved
