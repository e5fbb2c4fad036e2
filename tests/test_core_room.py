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
    ],
)
def test_validation_names_path(patch, path):
    doc = {**HALL, **patch}
    with pytest.raises(RoomValidationError) as ei:
        parse_room(doc)
    assert ei.value.path == path
