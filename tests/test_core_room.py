import numpy as np
import pytest

from roompose.core.room import parse_room, room_to_doc
from roompose.errors import RoomValidationError

HALL = {
    "format": "roompose.room/1",
    "name": "hall-a",
    "walls": [[[-5.35, -4.45], [5.35, -4.45], [5.35, 4.45], [-5.35, 4.45]],
              {"polyline": [[0, 0], [1, 0]]}],
    "landmarks": [{"id": "R1", "kind": "reflector", "x": -5.3, "y": -3.0}],
    "points": [[-5.35, -4.1, 0.004]],
    "meta": {"source": "survey", "frames": 640},
}


def test_round_trip():
    room = parse_room(HALL)
    assert room.name == "hall-a"
    assert room.segments().shape == (5, 4)
    again = parse_room(room_to_doc(room))
    assert np.allclose(again.polygons[0], room.polygons[0])
    assert again.landmarks == room.landmarks


def test_accuracy_round_trips_and_is_optional():
    """A room states how far it may be off; the document keeps it, and a room without it
    writes none (stored rooms from before the key read back unchanged)."""
    room = parse_room({**HALL, "accuracy": {"xy_m": 0.02, "theta_rad": 0.003}})
    assert room.accuracy is not None and (room.accuracy.xy_m, room.accuracy.theta_rad) == (0.02, 0.003)
    assert parse_room(room_to_doc(room)).accuracy == room.accuracy
    assert parse_room(HALL).accuracy is None and "accuracy" not in room_to_doc(parse_room(HALL))


@pytest.mark.parametrize(
    ("patch", "path"),
    [
        ({"extra": 1}, "$.extra"),
        ({"format": "x"}, "$.format"),
        ({"walls": [[[0, 0], [1, 1]]]}, "$.walls[0]"),
        ({"walls": [[[0, 0], [1, 1], [1, 0], [0, 1]]]}, "$.walls[0]"),
        ({"walls": [[[0, 0], [float("nan"), 1], [1, 0]]]}, "$.walls[0][1][0]"),
        ({"walls": [[[0, 0], [5000, 1], [1, 0]]]}, "$.walls[0][1][0]"),
        ({"landmarks": [{"id": "a", "kind": "reflector", "x": 0, "y": 0}] * 2}, "$.landmarks[1].id"),
        ({"landmarks": [{"id": "a", "kind": "lamp", "x": 0, "y": 0}]}, "$.landmarks[0].kind"),
        ({"points": [[0, 0, 0.1], [0, "a", 0.1]]}, "$.points[1][1]"),
        ({"walls": [], "points": []}, "$"),
        ({"accuracy": {"xy_m": 0.02}}, "$.accuracy"),
        ({"accuracy": {"xy_m": 0.02, "theta_rad": 0.0, "z": 1}}, "$.accuracy"),
        ({"accuracy": {"xy_m": -0.01, "theta_rad": 0.0}}, "$.accuracy.xy_m"),
        ({"accuracy": {"xy_m": float("nan"), "theta_rad": 0.0}}, "$.accuracy.xy_m"),
        ({"accuracy": {"xy_m": 0.02, "theta_rad": True}}, "$.accuracy.theta_rad"),
        ({"accuracy": {"xy_m": 0.02, "theta_rad": 2.0}}, "$.accuracy.theta_rad"),
    ],
)
def test_validation_names_path(patch, path):
    doc = {**HALL, **patch}
    with pytest.raises(RoomValidationError) as ei:
        parse_room(doc)
    assert ei.value.path == path


TRI = [[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]]
SQUARE = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]


def _doc(**patch):
    return {"format": "roompose.room/1", "name": "r", "walls": [SQUARE], **patch}


@pytest.mark.parametrize(
    ("patch", "path", "message"),
    [
        ({"walls": "x"}, "$.walls", "must be a list"),
        ({"walls": [SQUARE, "abc"]}, "$.walls[1]", "must be a list of [x, y] pairs"),
        ({"walls": [SQUARE, 5]}, "$.walls[1]", "must be a list of [x, y] pairs"),
        ({"walls": [[[0, 0], [1, 0], [1]]]}, "$.walls[0][2]", "must be an [x, y] pair"),
        ({"walls": [[[0, 0], "ab", [1, 1]]]}, "$.walls[0][1]", "must be an [x, y] pair"),
        ({"walls": [[[0, 0], [1, "y"], [1, 1]]]}, "$.walls[0][1][1]", "must be a number"),
        ({"walls": [[[0, 0], [1, 0]]]}, "$.walls[0]", "needs at least 3 vertices"),
        ({"walls": [SQUARE, {"polyline": [[0, 0]]}]}, "$.walls[1].polyline", "needs at least 2 vertices"),
        # An object item with a key besides "polyline" is refused at the item's own path.
        ({"walls": [SQUARE, {"polyline": [[0, 0], [1, 0]], "z": 1}]}, "$.walls[1]",
         "an object item must be {\"polyline\": [[x, y], ...]}"),
        ({"walls": [SQUARE, [[0, 0], [1, 0], [0, 0], [1, 0]]]}, "$.walls[1]",
         "a polygon needs at least 3 distinct vertices"),
        # Vertices 3e-10 m apart are one vertex (rounded to 1e-9 m).
        ({"walls": [SQUARE, [[0, 0], [1, 0], [1.0000000003, 0]]]}, "$.walls[1]",
         "a polygon needs at least 3 distinct vertices"),
        ({"walls": [SQUARE, [[0, 0], [1, 0], [2, 0]]]}, "$.walls[1]",
         "polygon has (almost) zero area (0 m²); collinear vertices?"),
        # 0.01 m × 0.016 m / 2 = 8e-05 m²: below the 1e-4 m² minimum.
        ({"walls": [SQUARE, [[0, 0], [0.01, 0], [0, 0.016]]]}, "$.walls[1]",
         "polygon has (almost) zero area (8e-05 m²); collinear vertices?"),
        ({"walls": [[[0, 0], [2, 2], [2, 0], [0, 1]]]}, "$.walls[0]",
         "polygon self-intersects (edges 0 and 2)"),
        ({"walls": [[[0, 0]] * 5001]}, "$.walls[0]",
         "at most 5000 vertices per polygon (limit polygon_vertices)"),
        # 20 000 vertices in lists pass the count; the string item then fails on its own.
        ({"walls": [[[0, 0]] * 5000] * 4 + ["x"]}, "$.walls[4]", "must be a list of [x, y] pairs"),
        ({"landmarks": ["x"]}, "$.landmarks[0]", "must be an object"),
        ({"landmarks": [{"id": "a", "kind": "marker", "x": 0, "y": 0, "color": 1}]},
         "$.landmarks[0].color", "unknown key"),
        ({"landmarks": [{"id": "", "kind": "marker", "x": 0, "y": 0}]}, "$.landmarks[0].id",
         "must be a non-empty string of at most 64 characters"),
        ({"landmarks": [{"id": 5, "kind": "marker", "x": 0, "y": 0}]}, "$.landmarks[0].id",
         "must be a non-empty string of at most 64 characters"),
        ({"landmarks": [{"id": "a" * 65, "kind": "marker", "x": 0, "y": 0}]}, "$.landmarks[0].id",
         "must be a non-empty string of at most 64 characters"),
        ({"landmarks": [{"id": "a\n", "kind": "marker", "x": 0, "y": 0}]}, "$.landmarks[0].id",
         "contains a control character (newline, tab, ...)"),
        ({"landmarks": [{"id": "a", "kind": "marker", "x": 0, "y": 0}] * 2}, "$.landmarks[1].id",
         "duplicate landmark id 'a'"),
        ({"landmarks": [{"id": "a", "kind": "lamp", "x": 0, "y": 0}]}, "$.landmarks[0].kind",
         "must be one of reflector, corner, marker"),
        ({"landmarks": [{"id": "a", "kind": "corner", "x": "0", "y": 0}]}, "$.landmarks[0].x",
         "must be a number"),
        ({"landmarks": [{"id": "a", "kind": "corner", "x": 0, "y": None}]}, "$.landmarks[0].y",
         "must be a number"),
    ],
)
def test_refusals_name_the_path_and_the_reason(patch, path, message):
    """Bugs caught (mutants ``make mutate`` left in ``core/room``): a refusal's path or text
    lost or changed (``None``, another index), a string or a number taken for a vertex list or
    a two-character string for a pair, the vertex-count limits not counted (or a non-list item
    counted as one vertex), the polygon area's formula (×1.5, another roll), the distinct-vertex
    check on the wrong axis, a landmark id of 0 or 65 characters accepted. The texts are the
    API's (the 422 body names them)."""
    with pytest.raises(RoomValidationError) as ei:
        parse_room(_doc(**patch))
    assert (ei.value.path, ei.value.message) == (path, message)


def test_accepted_edge_cases_and_rounding():
    """Bugs caught: a triangle refused (``<= 3`` distinct vertices, the area's roll making it
    0), the repeated closing vertex kept (or two vertices dropped), a 64-character landmark id
    refused, ``room_to_doc`` rounding to another number of decimals than 6."""
    closed = parse_room(_doc(walls=[[*TRI, TRI[0]]]))
    np.testing.assert_array_equal(closed.polygons[0], TRI)
    assert len(parse_room(_doc(walls=[TRI])).polygons[0]) == 3
    lm = {"id": "a" * 64, "kind": "reflector", "x": 1.23456789, "y": -2.98765432}
    room = parse_room(_doc(walls=[[[0.0, 0.0], [4.123456789, 0.0], [4.0, 4.0], [0.0, 4.0]]],
                           landmarks=[lm], points=[[1.00000049, 2.0000016, 0.1]]))
    doc = room_to_doc(room)
    assert doc["walls"][0][1] == [4.123457, 0.0]
    assert doc["landmarks"] == [{"id": "a" * 64, "kind": "reflector", "x": 1.234568, "y": -2.987654}]
    assert doc["points"][0][:2] == [1.0, 2.000002]
    line = room_to_doc(parse_room(_doc(walls=[SQUARE, {"polyline": [[0.1234564, 0], [1, 1]]}])))
    assert line["walls"][1] == {"polyline": [[0.123456, 0.0], [1.0, 1.0]]}


def _nested_dicts(levels: int) -> dict:
    d: dict = {}
    for _ in range(levels):
        d = {"a": d}
    return d


def _nested_lists(levels: int) -> list:
    v: list = []
    for _ in range(levels):
        v = [v]
    return v


_H = {"polyline": [[-500.0, 0.0], [500.0, 0.0]]}
_V = {"polyline": [[0.0, -500.0], [0.0, 500.0]]}


@pytest.mark.parametrize(
    ("patch", "path", "message"),
    [
        # free-form parts: the object itself, keys, text, numbers, nesting and size
        ({"meta": [1]}, "$.meta", "must be an object"),
        ({"corner_model": [1]}, "$.corner_model", "must be an object of plain arrays"),
        ({"corner_model": {"x": float("nan")}}, "$.corner_model.x",
         "must be finite (no NaN or Infinity)"),
        ({"meta": {"x": float("-inf")}}, "$.meta.x", "must be finite (no NaN or Infinity)"),
        ({"meta": {"x": 2**63}}, "$.meta.x", "integer out of the 64-bit range"),
        ({"meta": {"x": [0, -(2**63) - 1]}}, "$.meta.x[1]", "integer out of the 64-bit range"),
        ({"meta": {"x": {1, 2}}}, "$.meta.x", "must be plain JSON"),
        ({"meta": {"x": {1: "a"}}}, "$.meta.x", "object keys must be strings"),
        ({"meta": {"k\ud800": 1}}, "$.meta.'k\\ud800'",
         "contains an invalid character (a lone surrogate)"),
        ({"meta": {"x": ["a", "b\x00"]}}, "$.meta.x[1]", "contains a NUL character"),
        ({"meta": _nested_dicts(16)}, "$.meta" + ".a" * 16,
         "nested deeper than 16 levels (limit nesting)"),
        ({"meta": {"l": _nested_lists(16)}}, "$.meta.l" + "[0]" * 15,
         "nested deeper than 16 levels (limit nesting)"),
        ({"meta": {"a": [0] * 99_999}}, "$.meta", "at most 100000 values (limit freeform_nodes)"),
        # survey points
        ({"points": "x"}, "$.points", "must be a list of [x, y, sigma]"),
        ({"points": [[0, 0, 0.1]] * 200_001}, "$.points", "at most 200000 points (limit points)"),
        ({"points": [[0, 0, True]]}, "$.points[0][2]", "must be a number"),
        ({"points": [[0, 0, "1.5"]]}, "$.points[0][2]", "must be a number"),
        ({"points": [[0, 0, 10**400]]}, "$.points[0][2]", "exceeds the 1000 m extent limit"),
        ({"points": [[0, 0]]}, "$.points[0]", "must be [x, y, sigma]"),
        ({"points": [[0, 0, 0.1], [0, 0]]}, "$.points[1]", "must be [x, y, sigma]"),
        ({"points": [[0, 0, 0.1, 5]]}, "$.points[0]", "must be [x, y, sigma]"),
        ({"points": [[0, 0, 0.1], [1, 1000.5, 0.1]]}, "$.points[1][1]",
         "must be finite and within the extent limit"),
        ({"points": [[0, 0, 0.1], [1, 0, float("nan")]]}, "$.points[1][2]",
         "must be finite and within the extent limit"),
        ({"points": [[0, 0, 0.1], [0, 0, 0.0], [0, 0, -0.5], [0, 0, -1]]}, "$.points[2][2]",
         "sigma must be >= 0"),
        # walls: none at all, too long, on one line; the room's extent
        ({"walls": []}, "$", "a room needs walls or points"),
        ({"walls": [], "points": []}, "$", "a room needs walls or points"),
        ({"walls": [SQUARE, *[_H, _V] * 5]}, "$.walls",
         "total wall length 10016 m exceeds 10000 m (limit wall_length)"),
        ({"walls": [{"polyline": [[0, 0], [1, 0]]}, {"polyline": [[2, 0], [3, 0]]}]}, "$.walls",
         "the walls are collinear; a room needs walls in two directions"),
        ({"walls": [{"polyline": [[0, 0], [1, 0]]}], "points": [[0, 1, 0.1], [1, 1, 0.1]]},
         "$.walls", "the walls are collinear; a room needs walls in two directions"),
        # Collinear far from the origin: the spread is measured about the vertices' mean.
        ({"walls": [{"polyline": [[100, 100], [101, 100]]}, {"polyline": [[102, 100], [103, 100]]}]},
         "$.walls", "the walls are collinear; a room needs walls in two directions"),
        # Numbers that are not JSON's (a numpy scalar) pass the per-entry search: the list as a whole.
        ({"points": [[np.float64(0.0), 0, 0.1]]}, "$.points", "must be a list of [x, y, sigma]"),
        ({"walls": [[[-600, 0], [600, 0], [0, 600]]]}, "$", "room extent exceeds 1000 m"),
        ({"walls": [], "points": [[-600, 0, 0.1], [600, 0, 0.1]]}, "$",
         "room extent exceeds 1000 m"),
        # numbers
        ({"walls": [[[0, 0], [10**400, 0], [0, 1]]]}, "$.walls[0][1][0]",
         "exceeds the 1000 m extent limit"),
        ({"walls": [[[0, 0], [-1000.001, 0], [0, 1]]]}, "$.walls[0][1][0]",
         "exceeds the 1000 m extent limit"),
        ({"walls": [[[0, 0], [float("inf"), 0], [0, 1]]]}, "$.walls[0][1][0]", "must be finite"),
        ({"walls": [[[0, 0], [True, 0], [0, 1]]]}, "$.walls[0][1][0]", "must be a number"),
        # landmarks
        ({"landmarks": {}}, "$.landmarks", "must be a list"),
        ({"landmarks": [{"id": f"L{i}", "kind": "marker", "x": 0, "y": 0} for i in range(1001)]},
         "$.landmarks", "at most 1000 landmarks (limit landmarks)"),
        # accuracy
        ({"accuracy": "x"}, "$.accuracy", 'must be {"xy_m": number, "theta_rad": number}'),
        ({"accuracy": {"xy_m": 0.02}}, "$.accuracy", 'must be {"xy_m": number, "theta_rad": number}'),
        ({"accuracy": {"xy_m": -0.01, "theta_rad": 0.0}}, "$.accuracy.xy_m",
         "must be between 0 and 10"),
        ({"accuracy": {"xy_m": 10.001, "theta_rad": 0.0}}, "$.accuracy.xy_m",
         "must be between 0 and 10"),
        ({"accuracy": {"xy_m": 0.0, "theta_rad": 1.001}}, "$.accuracy.theta_rad",
         "must be between 0 and 1"),
        ({"accuracy": {"xy_m": float("inf"), "theta_rad": 0.0}}, "$.accuracy.xy_m",
         "must be a finite number"),
        ({"accuracy": {"xy_m": "1", "theta_rad": 0.0}}, "$.accuracy.xy_m", "must be a finite number"),
        ({"accuracy": {"xy_m": 0.0, "theta_rad": False}}, "$.accuracy.theta_rad",
         "must be a finite number"),
    ],
)
def test_limits_and_refusals_of_points_walls_and_free_form_parts(patch, path, message):
    """Mutation survivors and untested mutants of ``core/room`` (a run with every room mutant
    checked): ``check_freeform`` (every branch: keys, text, the 64-bit integers, non-finite
    floats, non-JSON values, the nesting and node limits), ``_parse_points`` (its fast path and
    the per-entry search for the bad one), ``_check_wall_extent`` (no walls, the total length,
    collinear walls with fewer than three points), ``_number``'s limits, the landmark count and
    ``accuracy``'s texts — each refusal's exact path and API text."""
    with pytest.raises(RoomValidationError) as ei:
        parse_room(_doc(**patch))
    assert (ei.value.path, ei.value.message) == (path, message)


def test_limits_are_inclusive_and_free_form_parts_are_kept():
    """The same functions' accepted side, each limit at its value: 15 levels of nesting below
    ``meta``, 100 000 free-form values, ±2⁶³ − 1 / −2⁶³, text with control characters in
    ``meta``'s values and keys (only names and ids refuse them), 200 000 points, sigma 0, coordinates at ±1000 m,
    a total wall length of exactly 10 000 m, three points beside collinear walls, accuracy at
    0 and at its caps (integers taken as floats), exactly 1000 landmarks, a room of points
    only."""
    parse_room(_doc(meta=_nested_dicts(15)))
    parse_room(_doc(meta={"l": _nested_lists(14)}))
    room = parse_room(_doc(meta={"a": [0] * 99_998}, corner_model={"c": [1.5, "t\n", None, True]}))
    assert room.meta == {"a": [0] * 99_998} and room.corner_model == {"c": [1.5, "t\n", None, True]}
    room = parse_room(_doc(meta={"big": 2**63 - 1, "small": -(2**63), "text": "a\tb", "k\ne\x7fy": 1}))
    assert room.meta == {"big": 2**63 - 1, "small": -(2**63), "text": "a\tb", "k\ne\x7fy": 1}
    room = parse_room(_doc(points=[[0.0, 0.0, 0.1]] * 200_000))
    assert room.points is not None and room.points.shape == (200_000, 3)
    room = parse_room(_doc(points=[[1000, 4, 0], [0, 0.0, 0.5]]))
    assert room.points is not None and room.points.dtype == np.float64
    np.testing.assert_array_equal(room.points, [[1000.0, 4.0, 0.0], [0.0, 0.0, 0.5]])
    empty = parse_room(_doc(points=[]))
    assert empty.points is not None and empty.points.shape == (0, 3)
    assert parse_room(_doc()).points is None
    assert len(parse_room(_doc(walls=[_H, _V] * 5)).polylines) == 10
    three = [[0, 1, 0.1], [1, 1, 0.1], [2, 1, 0.1]]
    assert len(parse_room(_doc(walls=[{"polyline": [[0, 0], [1, 0]]}], points=three)).polylines) == 1
    bent = parse_room(_doc(walls=[{"polyline": [[0, 0], [1, 0], [1, 0.01]]}]))
    assert len(bent.polylines) == 1
    acc = parse_room(_doc(accuracy={"xy_m": 10, "theta_rad": 1})).accuracy
    assert acc is not None and (acc.xy_m, acc.theta_rad) == (10.0, 1.0) and type(acc.xy_m) is float
    acc = parse_room(_doc(accuracy={"xy_m": 0, "theta_rad": 0.0})).accuracy
    assert acc is not None and (acc.xy_m, acc.theta_rad) == (0.0, 0.0)
    lms = [{"id": f"L{i}", "kind": "marker", "x": 0, "y": 0} for i in range(1000)]
    assert len(parse_room(_doc(landmarks=lms)).landmarks) == 1000
    only_points = parse_room(_doc(walls=[], points=three))
    assert only_points.polygons == () and only_points.points is not None
    edge = parse_room(_doc(walls=[[[0, 0], [1000.0, 0], [0, -0.5]]]))
    assert edge.polygons[0][1, 0] == 1000.0
    edge = parse_room(_doc(walls=[[[0, 0], [-1000.0, 0], [0, -0.5]]], points=[[-996, 0, 0.1]]))
    assert edge.polygons[0][1, 0] == -1000.0
