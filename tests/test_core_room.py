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
