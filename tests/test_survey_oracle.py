"""Small pure pieces of the survey (``core.survey``) against closed forms: polygon areas,
the corner order around a cycle of edges, the caller's poses of the usable frames."""

from __future__ import annotations

import numpy as np
import pytest

from roompose.core.survey.landmarks import _area, _cycle
from roompose.core.survey.pipeline import _given_poses
from roompose.core.types import Pose2D
from roompose.errors import SurveyError


def test_area_is_the_polygons_area_in_either_orientation() -> None:
    """A 3 x 2 rectangle (6 m²) shifted off the origin, a right triangle (½·4·3), an L (5 m²),
    clockwise or counter-clockwise."""
    rect = np.array([[1.0, 1.0], [4.0, 1.0], [4.0, 3.0], [1.0, 3.0]])
    tri = np.array([[-2.0, 0.0], [2.0, 0.0], [-2.0, 3.0]])
    ell = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [1.0, 1.0], [1.0, 3.0], [0.0, 3.0]])
    for poly, want in ((rect, 6.0), (tri, 6.0), (ell, 5.0)):
        assert _area(poly) == pytest.approx(want, abs=1e-12)
        assert _area(poly[::-1]) == pytest.approx(want, abs=1e-12)


def _edges(n: int, pairs: list[tuple[int, int]]) -> np.ndarray:
    e = np.zeros((n, n), dtype=bool)
    for a, b in pairs:
        e[a, b] = e[b, a] = True
    return e


def test_cycle_walks_the_ring_from_its_first_member() -> None:
    """A ring 0-3-1-4-2-0 (plus an unrelated ring 5-6-7): the walk from member 0 visits every
    member once along the edges; a triangle closes too."""
    e = _edges(8, [(0, 3), (3, 1), (1, 4), (4, 2), (2, 0), (5, 6), (6, 7), (7, 5)])
    cyc = _cycle(e, np.array([0, 1, 2, 3, 4]))
    assert cyc is not None and cyc[0] == 0 and sorted(cyc) == [0, 1, 2, 3, 4]
    assert cyc in ([0, 3, 1, 4, 2], [0, 2, 4, 1, 3])
    assert _cycle(e, np.array([5, 6, 7])) in ([5, 6, 7], [5, 7, 6])


def test_cycle_of_members_that_do_not_form_one_ring_is_none() -> None:
    """Two rings given as one component's members: the walk closes before visiting them all."""
    e = _edges(6, [(0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 3)])
    assert _cycle(e, np.arange(6)) is None


def test_given_poses_are_the_usable_frames_rows() -> None:
    """One pose per input scan, as ``Pose2D`` or as an (n, 3) array; the rows of the usable
    frames are returned, as float64; a wrong count is refused naming both counts."""
    poses = [Pose2D(float(i), 2.0 * i, 0.1 * i) for i in range(5)]
    got = _given_poses(poses, 5, [0, 2, 3])
    assert got.dtype == np.float64 and got.shape == (3, 3)
    np.testing.assert_array_equal(got, [[0.0, 0.0, 0.0], [2.0, 4.0, 0.2], [3.0, 6.0, 0.30000000000000004]])
    arr = np.array([[1, 2, 3], [4, 5, 6]])
    got = _given_poses(arr, 2, [1])
    assert got.dtype == np.float64 and got.tolist() == [[4.0, 5.0, 6.0]]
    with pytest.raises(SurveyError) as exc:
        _given_poses(poses[:4], 5, [0])
    assert str(exc.value) == "4 poses for 5 frames"
