"""Room fields: the grid picks a feature, the residual is the exact point-to-line distance."""

from __future__ import annotations

import numpy as np
import pytest
from tests.helpers.localize import lshape

from roompose.core.fields import build_field, point_normals
from roompose.core.room import Room, parse_room


def _point_segment_distance(p: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point to each segment (n, m) and whether the foot is inside (n, m)."""
    a, b = seg[None, :, 0:2], seg[None, :, 2:4]
    ab = b - a
    t = ((p[:, None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1)
    foot = a + np.clip(t, 0, 1)[..., None] * ab
    return np.hypot(*(p[:, None, :] - foot).transpose(2, 0, 1)), (t > 0.05) & (t < 0.95)


def test_residual_is_exact_distance_to_the_nearest_wall() -> None:
    room = lshape()
    field = build_field(room, res=0.05)
    rng = np.random.default_rng(0)
    seg = room.segments()
    # Points scattered within 20 cm of the walls, away from the corners.
    k = rng.integers(0, len(seg), 4000)
    t = np.asarray(rng.uniform(0.1, 0.9, k.shape[0]))
    base = seg[k, 0:2] + t[:, None] * (seg[k, 2:4] - seg[k, 0:2])
    pts = base + rng.normal(0.0, 0.08, base.shape)
    d, inside = _point_segment_distance(pts, seg)
    order = np.sort(d, axis=1)
    nearest = np.argmin(d, axis=1)
    # Unambiguous points: the nearest wall is clearly nearer than the second one.
    clear = (order[:, 1] - order[:, 0] > 0.1) & inside[np.arange(len(pts)), nearest]
    assert clear.sum() > 1000
    r = field.residuals(pts[clear])
    np.testing.assert_allclose(np.abs(r), order[clear, 0], atol=1e-9)


def test_survey_points_get_normals_across_their_wall() -> None:
    x = np.linspace(-3, 3, 300)
    pts = np.column_stack([x, 0.002 * np.sin(7 * x)])
    n = point_normals(pts)
    assert np.all(np.abs(n[:, 1]) > 0.99)
    room = Room(name="pts", points=np.column_stack([pts, np.full(len(pts), 0.005)]))
    field = build_field(room)
    assert field.from_points
    probe = np.array([[0.5, 0.3], [-1.0, -0.2]])
    np.testing.assert_allclose(np.abs(field.residuals(probe)), [0.3, 0.2], atol=0.01)


def test_room_without_features_gives_an_empty_field() -> None:
    field = build_field(Room(name="void"))
    assert field.empty


def test_reflector_posts_are_circles() -> None:
    room = parse_room({
        "format": "roompose.room/1", "name": "r",
        "walls": [[[0, 0], [10, 0], [10, 8], [0, 8]]],
        "landmarks": [{"id": "R1", "kind": "reflector", "x": 5.0, "y": 4.0}],
    })
    field = build_field(room, res=0.02, reflector_radius=0.04)
    a = np.linspace(0, 2 * np.pi, 50)
    probe = np.column_stack([5.0 + 0.07 * np.cos(a), 4.0 + 0.07 * np.sin(a)])
    np.testing.assert_allclose(field.residuals(probe), 0.03, atol=1e-9)


@pytest.mark.parametrize("where", [(13.5, 4.0), (-3.5, -2.5)])
def test_a_reflector_beyond_the_walls_box_is_on_the_grid(where: tuple[float, float]) -> None:
    """Bug caught (``_nearest_grid``): the post samples' cells not clamped at the grid's low
    edge. The grid spans the walls' box and a 2 m margin; a reflector beyond it (on a column
    outside the drawn hall) has its post's samples clamped onto the border cells, which then
    name the post, so its returns (off the grid, read at the border) are still matched. A
    negative index unclamped wraps to the opposite border instead: a post left of or below
    the grid vanishes and its returns read the far walls. Oracle: the post's circle."""
    x, y = where
    room = parse_room({
        "format": "roompose.room/1", "name": "r",
        "walls": [[[0, 0], [10, 0], [10, 8], [0, 8]]],
        "landmarks": [{"id": "R1", "kind": "reflector", "x": x, "y": y}],
    })
    field = build_field(room, res=0.02, reflector_radius=0.04)
    a = np.linspace(0, 2 * np.pi, 50)
    probe = np.column_stack([x + 0.07 * np.cos(a), y + 0.07 * np.sin(a)])
    np.testing.assert_allclose(field.residuals(probe), 0.03, atol=1e-9)
    assert (field.lookup(probe) == field.n_lines).all()


def test_symmetries_of_rectangle_square_and_marked_hall() -> None:
    from tests.helpers.localize import paper_hall

    from roompose.core.fields import room_symmetries

    rect = paper_hall(marker=False)
    sym = room_symmetries(rect, build_field(rect, res=0.05))
    assert len(sym) == 1 and abs(abs(sym[0][2]) - np.pi) < 1e-9
    square = parse_room({"format": "roompose.room/1", "name": "sq",
                         "walls": [[[1, 1], [7, 1], [7, 7], [1, 7]]]})
    assert len(room_symmetries(square, build_field(square, res=0.05))) == 3
    marked = paper_hall(marker=True)
    assert room_symmetries(marked, build_field(marked, res=0.05)) == []


def test_cell_of_clips_points_outside_the_grid_to_its_border() -> None:
    """Bugs caught (mutants ``make mutate`` left in ``core/fields``): ``cell_of``'s clipping
    bounds (1 for 0, ``w - 2`` for ``w - 1``, none) or the clip's result discarded, so that a
    point in the first or last row or column, or outside the grid, got another cell or an
    index past the grid. Reference: the cell counted by hand and clamped."""
    room = lshape()
    field = build_field(room, res=0.05)
    h, w = field.shape
    ox, oy = field.origin
    res = field.res
    # Cell centres of the first and last rows and columns, and points far outside.
    xs = np.array([ox + 0.5 * res, ox + (w - 0.5) * res, ox - 7.0, ox + w * res + 7.0, ox + 3.33])
    ys = np.array([oy + 0.5 * res, oy + (h - 0.5) * res, oy - 5.0, oy + h * res + 5.0, oy + 2.21])
    pts = np.array([[x, y] for x in xs for y in ys])
    ix = np.clip(np.floor((pts[:, 0] - ox) / res), 0, w - 1).astype(int)
    iy = np.clip(np.floor((pts[:, 1] - oy) / res), 0, h - 1).astype(int)
    assert field.cell_of(pts).tolist() == (iy * w + ix).tolist()


def test_point_normals_match_a_brute_force_pca() -> None:
    """Bugs caught: ``point_normals`` centring the neighbourhoods on the mean of all points (or
    adding the mean), the cross moment from the wrong coordinates, three points handled as
    "too few". Reference: per point, the k nearest by sorting all distances and the smallest
    eigenvector of their scatter by ``numpy.linalg.eigh``."""
    rng = np.random.default_rng(7)
    a = rng.uniform(0.0, 1.5 * np.pi, 120)
    pts = np.column_stack([3.0 * np.cos(a) + 1.0, 2.0 * np.sin(a) - 0.5]) + rng.normal(0, 0.01, (120, 2))
    for xy, k in ((pts, 8), (pts[:3], 8), (pts[:5], 4)):
        n = point_normals(xy, k=k)
        kk = min(k, len(xy))
        for i in range(len(xy)):
            nb = xy[np.argsort(np.hypot(*(xy - xy[i]).T))[:kk]]
            c = nb - nb.mean(axis=0)
            _, v = np.linalg.eigh(c.T @ c)
            assert abs(abs(float(n[i] @ v[:, 0])) - 1.0) < 1e-9, (len(xy), i)
    np.testing.assert_array_equal(point_normals(pts[:2]), [[1.0, 0.0], [1.0, 0.0]])


def test_residual_is_exact_for_slanted_walls() -> None:
    """Bug caught: a wall's normal with the sign of one component flipped, (dy, dx) instead of
    (−dy, dx): not perpendicular unless the wall is axis-aligned, which every other field test's
    room is. Reference: the brute-force point-to-segment distance."""
    c, s = np.cos(0.4), np.sin(0.4)
    quad = [[0.0, 0.0], [8.0, 1.0], [7.0, 6.0], [-1.0, 5.0]]
    room = parse_room({"format": "roompose.room/1", "name": "slant",
                       "walls": [[[c * x - s * y, s * x + c * y] for x, y in quad]]})
    field = build_field(room, res=0.05)
    seg = room.segments()
    rng = np.random.default_rng(8)
    k = rng.integers(0, len(seg), 2000)
    t = rng.uniform(0.2, 0.8, k.shape[0])
    pts = seg[k, 0:2] + t[:, None] * (seg[k, 2:4] - seg[k, 0:2]) + rng.normal(0.0, 0.05, (k.shape[0], 2))
    d, inside = _point_segment_distance(pts, seg)
    order = np.sort(d, axis=1)
    nearest = np.argmin(d, axis=1)
    clear = (order[:, 1] - order[:, 0] > 0.1) & inside[np.arange(len(pts)), nearest]
    assert clear.sum() > 1000
    np.testing.assert_allclose(np.abs(field.residuals(pts[clear])), order[clear, 0], atol=1e-9)


def test_an_empty_rooms_grids_have_the_fields_one_shape() -> None:
    """``dist`` is documented as (h, w) like ``nearest``: a consumer indexing one grid by the
    other's cell (``cell_of``) must find the same cells. For a room with nothing to match the
    field is one cell with no feature at any distance (inf). Nothing in the service reads an
    empty field's distances today (the localizer stops at ``field.empty``, the score grids of
    an empty field score nothing), so this pins the contract, not a visible behaviour; bug it
    catches: the empty branch building grids of two shapes (``dist`` (1, 2))."""
    field = build_field(Room(name="void"))
    assert field.shape == (1, 1)
    assert field.nearest.shape == field.dist.shape == field.shape
    assert field.dist.dtype == np.float32 and np.all(np.isinf(field.dist))
    assert field.nbytes() == field.nearest.nbytes + field.dist.nbytes == 8


def test_each_reflector_post_is_its_own_feature() -> None:
    """Bug caught (``_with_posts``): the post samples' feature labels counted down from the
    first post (n_lines - k) instead of up, so the second post's cells name the last wall line
    and the third's the one before: a return off those posts is fitted to a far wall, not to
    its circle. Oracle: three posts; around each, 3 cm off its 4 cm circle, the residual is
    0.03 and the feature is that post's (n_lines + k)."""
    xy = [(3.0, 2.0), (7.0, 2.0), (5.0, 6.0)]
    room = parse_room({
        "format": "roompose.room/1", "name": "r",
        "walls": [[[0, 0], [10, 0], [10, 8], [0, 8]]],
        "landmarks": [{"id": f"R{k}", "kind": "reflector", "x": x, "y": y} for k, (x, y) in enumerate(xy)],
    })
    field = build_field(room, res=0.02, reflector_radius=0.04)
    assert field.n_lines == 4
    a = np.linspace(0, 2 * np.pi, 50)
    for k, (x, y) in enumerate(xy):
        probe = np.column_stack([x + 0.07 * np.cos(a), y + 0.07 * np.sin(a)])
        np.testing.assert_allclose(field.residuals(probe), 0.03, atol=1e-9)
        assert (field.lookup(probe) == field.n_lines + k).all()
