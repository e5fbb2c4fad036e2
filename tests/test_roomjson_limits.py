"""The flood limits of a room document's raw JSON (``core.roomjson.decode_room_json``): each
refusal at exactly one past its limit, with its path and text, and the largest valid document
still admitted."""

from __future__ import annotations

import json

import pytest

from roompose.core import room as R
from roompose.core.roomjson import MAX_ARRAYS, MAX_VALUES, decode_room_json
from roompose.errors import RoomValidationError


def _refusal(raw: bytes) -> RoomValidationError:
    with pytest.raises(RoomValidationError) as exc:
        decode_room_json(raw)
    return exc.value


def test_array_count_refused_one_past_the_limit() -> None:
    """``MAX_ARRAYS`` brackets pass the count (and then fail as nesting), one more is refused
    by the count before decoding. Guards ``>`` for ``>=`` and the message."""
    e = _refusal(b"[" * (MAX_ARRAYS + 1))
    assert (e.path, e.message) == ("$", f"more than {MAX_ARRAYS} arrays (limit points + vertices)")
    e = _refusal(b"[" * MAX_ARRAYS)
    assert (e.path, e.message) == ("$", f"nested too deeply (limit nesting {R.MAX_NESTING})")


def test_value_count_refused_one_past_the_limit() -> None:
    """``MAX_VALUES`` commas pass the count (and then fail as JSON), one more is refused by
    the count; the array count is checked with its own limit, not the values'."""
    e = _refusal(b"," * (MAX_VALUES + 1))
    assert (e.path, e.message) == ("$", f"more than {MAX_VALUES} values (limit points + vertices)")
    e = _refusal(b"," * MAX_VALUES)
    assert e.path == "$" and e.message.startswith("not valid JSON: Expecting value: line 1 column 1")
    # Many values in few arrays: within both limits, decoded.
    raw = b"[" + b",".join([b"1"] * (MAX_VALUES + 1)) + b"]"  # MAX_VALUES commas
    assert len(decode_room_json(raw)) == MAX_VALUES + 1


def test_bad_json_names_the_decoder_error() -> None:
    """Bad JSON, bad UTF-8 and a huge integer are refused at ``$`` with the decoder's words."""
    e = _refusal(b'{"format": ')
    assert e.message.startswith("not valid JSON: Expecting value")
    e = _refusal(b'{"name": "\xff"}')
    assert e.message.startswith("not valid JSON: ") and "utf-8" in e.message.lower()
    e = _refusal(b"1" * 5000)
    assert e.message.startswith("not valid JSON: Exceeds the limit")
    assert str(e).startswith("$: not valid JSON")


def test_the_largest_valid_document_passes_the_counts() -> None:
    """A document holding every array and value the validator allows (the maximum of points,
    wall vertices, walls and free-form values) is not refused as a flood, and it decodes to
    what was written. Guards the limits against being tighter than the validator's."""
    n_walls = R.MAX_WALLS
    per_wall = R.MAX_WALL_VERTICES // n_walls
    walls = [[[float(i), float(k)] for k in range(per_wall)] for i in range(n_walls)]
    doc = {
        "format": R.ROOM_FORMAT, "name": "flood",
        "walls": walls,
        "points": [[0.5, 0.5, 0.01]] * R.MAX_POINTS,
        "landmarks": [{"id": f"L{i}", "kind": "reflector", "x": 1.0, "y": 2.0}
                      for i in range(R.MAX_LANDMARKS)],
        "meta": {"values": [0] * (R.MAX_FREEFORM_NODES - 2)},
    }
    raw = json.dumps(doc, separators=(",", ":")).encode()
    assert raw.count(b"[") <= MAX_ARRAYS and raw.count(b",") <= MAX_VALUES
    assert decode_room_json(raw) == doc
    assert decode_room_json(b'{"a": NaN}')["a"] != 0  # NaN passes here; the validator refuses it
