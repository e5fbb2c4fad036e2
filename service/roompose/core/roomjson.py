"""Decoding a room document's JSON with the same flood limits everywhere it arrives
(``POST /api/v1/rooms``, VDA 5050 ``downloadMap``). Pure: bytes in, JSON value out.
"""

from __future__ import annotations

import json
from typing import Any

from roompose.core import room as R
from roompose.errors import RoomValidationError

#: Upper bounds on the arrays and values a valid document can hold (every vertex and point is
#: an array; every number a value). Counted on the raw bytes, so a flood is refused before the
#: JSON decoder (which holds the event loop) ever sees it.
MAX_ARRAYS = R.MAX_POINTS + R.MAX_WALL_VERTICES + R.MAX_WALLS + R.MAX_FREEFORM_NODES + 16
MAX_VALUES = (
    4 * R.MAX_POINTS + 3 * R.MAX_WALL_VERTICES + 5 * R.MAX_LANDMARKS + R.MAX_FREEFORM_NODES + 64
)


def decode_room_json(raw: bytes) -> Any:
    """The JSON of a room document, refusing floods and non-standard JSON (naming why)."""
    if raw.count(b"[") > MAX_ARRAYS:
        raise RoomValidationError("$", f"more than {MAX_ARRAYS} arrays (limit points + vertices)")
    if raw.count(b",") > MAX_VALUES:
        raise RoomValidationError("$", f"more than {MAX_VALUES} values (limit points + vertices)")
    try:
        # NaN / Infinity decode to floats here; the validator refuses them naming their path.
        return json.loads(raw)
    except RecursionError:
        raise RoomValidationError("$", f"nested too deeply (limit nesting {R.MAX_NESTING})") from None
    except ValueError as exc:  # bad JSON, bad UTF-8, an integer of thousands of digits
        raise RoomValidationError("$", f"not valid JSON: {exc}") from None


__all__ = ["MAX_ARRAYS", "MAX_VALUES", "decode_room_json"]
