"""The occupancy grid handed to the AMCL peer (benchmarks only; the GPL bindings themselves are
not installed by the project, so only the grid is tested here): the bindings take the origin as
the centre of cell (0, 0) and rows along y, and their beam model casts rays through the grid."""

from __future__ import annotations

import numpy as np

from roompose.benchmarks.amcl_peer import occupancy_rows


def test_a_point_lands_in_the_cell_whose_centre_is_nearest_rows_along_y() -> None:
    pts = np.array([[0.0, 0.0], [2.0, 1.0], [1.024, 0.476]])
    g = occupancy_rows(pts, cell_m=0.05, margin_m=0.5, dilate=0)
    ox, oy = g.origin_xy
    assert (ox, oy) == (-0.5, -0.5)
    assert g.rows.shape == (41, 61)  # (ny, nx): 1 m and 2 m, a 0.5 m margin each side
    occupied = {(int(j), int(i)) for j, i in zip(*np.nonzero(g.rows == 100), strict=True)}
    # (1.024, 0.476): nearest centre x = -0.5 + 30 * 0.05 = 1.0, y = -0.5 + 20 * 0.05 = 0.5;
    # a corner convention (floor without the half cell) would give column 30, row 19.
    assert occupied == {(10, 10), (30, 50), (20, 30)}
    assert set(np.unique(g.rows).tolist()) == {0, 100}


def test_a_wall_of_sparse_points_has_no_gap_a_ray_could_pass() -> None:
    # Points 8 cm apart along y = 0: 5 cm cells leave every other cell free, one cell of
    # dilation closes the wall (and makes it three cells thick).
    xs = np.arange(0.0, 2.0, 0.08)
    pts = np.column_stack([xs, np.zeros_like(xs)])
    sparse = occupancy_rows(pts, cell_m=0.05, margin_m=0.2, dilate=0)
    closed = occupancy_rows(pts, cell_m=0.05, margin_m=0.2, dilate=1)
    row = 4  # y = 0 is the centre of row 4 with a 0.2 m margin
    span = slice(4, 4 + 40)  # x from 0 to 1.95 m
    assert (sparse.rows[row, span] == 0).any()
    for r in (row - 1, row, row + 1):
        assert (closed.rows[r, span] == 100).all()
    assert (closed.rows[row + 2] == 0).all() and (closed.rows[row - 2] == 0).all()
