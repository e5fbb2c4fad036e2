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
