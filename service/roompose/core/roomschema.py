"""The ``roompose.room/1`` format as a JSON Schema and as a Markdown page, built from the
validator's own constants (``roompose.core.room``), so the published description cannot drift
from what :func:`roompose.core.room.parse_room` accepts.

The schema states every structural rule and limit a schema can; the few that need geometry
(polygon self-intersection and area, collinear walls, the total wall length and extent) are
listed in its ``description`` and on the page, and only :func:`parse_room` checks them.
``openapi/room.schema.json`` and ``docs/room-format.md`` are written by
``python -m roompose.api.openapi_dump`` (``make openapi``).
"""

from __future__ import annotations

from typing import Any

from roompose.core import room as R
from roompose.core.corners import FEATURE_NAMES

SCHEMA_ID = "https://roompose.invalid/schemas/roompose.room-1.json"

#: Checks that need geometry: stated in words (schema description and the docs page).
GEOMETRY_RULES = (
    "a polygon needs at least 3 distinct vertices and an area of at least "
    f"{R.MIN_POLYGON_AREA_M2:g} m²; a closing vertex equal to the first is dropped",
    "a polygon must not self-intersect (two edges properly crossing)",
    "a room needs walls or points; walls without at least 3 points must not all lie on one line",
    f"the total wall length is at most {R.MAX_WALL_LENGTH_M:g} m",
    f"walls and points span at most {R.MAX_EXTENT_M:g} m in x and in y",
    f"all wall vertices together are at most {R.MAX_WALL_VERTICES}",
    "landmark ids are unique",
    "names and landmark ids contain no control characters; no text contains NUL or a lone "
    "surrogate",
    f"`meta` and `corner_model` are plain JSON nested at most {R.MAX_NESTING} levels with at "
    f"most {R.MAX_FREEFORM_NODES} values, finite numbers, integers within 64 bits",
)


def _coord() -> dict[str, Any]:
    return {"type": "number", "minimum": -R.MAX_EXTENT_M, "maximum": R.MAX_EXTENT_M}


def _xy() -> dict[str, Any]:
    return {
        "type": "array",
        "description": "[x, y] in metres, in the room frame",
        "prefixItems": [_coord(), _coord()],
        "minItems": 2,
        "maxItems": 2,
        "items": False,
    }


# Over 60 lines on purpose: a data literal (the JSON schema), read top to bottom like the spec.
def room_json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a ``roompose.room/1`` document."""
    polygon = {
        "type": "array",
        "description": "A closed polygon: its vertices in order (the first wall is the outer "
        "boundary, further ones are obstacles such as pillars or racks).",
        "items": {"$ref": "#/$defs/xy"},
        "minItems": 3,
        "maxItems": R.MAX_POLYGON_VERTICES,
    }
    polyline = {
        "type": "object",
        "description": "An open wall (a polyline), e.g. a partition that is not closed.",
        "properties": {
            "polyline": {"type": "array", "items": {"$ref": "#/$defs/xy"}, "minItems": 2}
        },
        "required": ["polyline"],
        "additionalProperties": False,
    }
    landmark = {
        "type": "object",
        "properties": {
            "id": {"type": "string", "minLength": 1, "maxLength": R.MAX_ID_CHARS},
            "kind": {
                "type": "string",
                "enum": list(R.LANDMARK_KINDS),
                "description": "`reflector` (a retro-reflector the NAV-350 reports), `corner` "
                "(a wall corner), `marker` (the survey's orientation marker).",
            },
            "x": _coord(),
            "y": _coord(),
        },
        "required": ["id", "kind", "x", "y"],
        "additionalProperties": False,
    }
    point = {
        "type": "array",
        "description": "[x, y, sigma]: an aggregated survey point and its standard deviation (m).",
        "prefixItems": [_coord(), _coord(), {"type": "number", "minimum": 0, "maximum": R.MAX_EXTENT_M}],
        "minItems": 3,
        "maxItems": 3,
        "items": False,
    }
    matrix = {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}
    corner_model = {
        "type": "object",
        "description": "The survey's small corner classifier as plain arrays (no code). Any "
        "plain JSON object is stored; the paper localizer uses it only in this shape.",
        "properties": {
            "kind": {"const": "mlp"},
            "version": {"type": "integer"},
            "features": {"type": "array", "items": {"enum": list(FEATURE_NAMES)}},
            "classes": {"type": "array", "items": {"type": "integer"}},
            "activation": {"type": "string"},
            "mean": {"type": "array", "items": {"type": "number"}},
            "scale": {"type": "array", "items": {"type": "number"}},
            "weights": {"type": "array", "items": matrix},
            "biases": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
        },
    }
    top_keys = sorted(R._TOP_KEYS)
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": R.ROOM_FORMAT,
        "description": "A reference room for roompose: walls, landmarks, survey points and "
        "an optional corner classifier. Checked beyond this schema by the service: "
        + "; ".join(GEOMETRY_RULES) + ".",
        "type": "object",
        "properties": {
            "format": {"const": R.ROOM_FORMAT},
            "name": {"type": "string", "minLength": 1, "maxLength": 200,
                     "description": "The room's name; its slug is the stored room id."},
            "walls": {
                "type": "array",
                "maxItems": R.MAX_WALLS,
                "items": {"oneOf": [{"$ref": "#/$defs/polygon"}, {"$ref": "#/$defs/polyline"}]},
            },
            "landmarks": {
                "type": "array", "maxItems": R.MAX_LANDMARKS, "items": {"$ref": "#/$defs/landmark"}
            },
            "points": {
                "type": "array", "maxItems": R.MAX_POINTS, "items": {"$ref": "#/$defs/point"}
            },
            "accuracy": {
                "type": "object",
                "description": "How far the walls or points may be off locally (1 sigma): the "
                "error of the drawing, or of the poses a map was drawn with. The localizer floors "
                "every frame's covariance with it.",
                "properties": {
                    "xy_m": {"type": "number", "minimum": 0, "maximum": R.MAX_ACCURACY_XY_M},
                    "theta_rad": {"type": "number", "minimum": 0, "maximum": R.MAX_ACCURACY_THETA_RAD},
                },
                "required": ["xy_m", "theta_rad"],
                "additionalProperties": False,
            },
            "corner_model": {"$ref": "#/$defs/corner_model"},
            "meta": {"type": "object", "description": "Free-form plain JSON (source, survey "
                     "figures, notes); stored as given."},
        },
        "required": ["format", "name"],
        "additionalProperties": False,
        "$defs": {
            "xy": _xy(),
            "polygon": polygon,
            "polyline": polyline,
            "landmark": landmark,
            "point": point,
            "corner_model": corner_model,
        },
    }
    assert sorted(schema["properties"]) == top_keys, "schema and validator keys differ"
    return schema


def room_format_markdown() -> str:
    """``docs/room-format.md``: the same rules for people."""
    lines = [
        f"# The room document `{R.ROOM_FORMAT}`",
        "",
        "<!-- Generated by `make openapi` (roompose.core.roomschema) from the validator's own",
        "     limits; edit the code, not this page. -->",
        "",
        "A room is one JSON object. The service (`POST /api/v1/rooms`, VDA 5050 `downloadMap`)",
        "and the CLI (`--room`) validate it with `roompose.core.room.parse_room`; an error names",
        "the JSON path (`$.walls[1]`). The JSON Schema is `openapi/room.schema.json`.",
        "",
        "| key | type | required | meaning |",
        "|---|---|---|---|",
        f"| `format` | string `{R.ROOM_FORMAT}` | yes | the format and its version |",
        "| `name` | string, 1–200 characters | yes | the room's name; its slug is the stored id |",
        f"| `walls` | list (≤ {R.MAX_WALLS}) of polygons `[[x, y], …]` (3–{R.MAX_POLYGON_VERTICES} "
        "vertices) or `{\"polyline\": [[x, y], …]}` (≥ 2) | no | the first polygon is the outer "
        "boundary, the others obstacles; polylines are open walls |",
        f"| `landmarks` | list (≤ {R.MAX_LANDMARKS}) of `{{id, kind, x, y}}` | no | `kind` one of "
        + ", ".join(f"`{k}`" for k in R.LANDMARK_KINDS)
        + f"; `id` 1–{R.MAX_ID_CHARS} characters, unique |",
        f"| `points` | list (≤ {R.MAX_POINTS}) of `[x, y, sigma]` | no | aggregated survey "
        "points with their standard deviation (m, ≥ 0) |",
        f"| `accuracy` | `{{xy_m, theta_rad}}` (0–{R.MAX_ACCURACY_XY_M:g} m, "
        f"0–{R.MAX_ACCURACY_THETA_RAD:g} rad) | no | how far the walls or points may be off locally "
        "(1σ): the drawing's error, or that of the poses a map was drawn with "
        "(`survey --use-logged-poses` writes 0.02 m, 0.003 rad); the localizer floors every "
        "frame's covariance with it |",
        "| `corner_model` | object | no | the survey's corner classifier as plain arrays: `kind` "
        "`mlp`, `version`, `features` ("
        + ", ".join(f"`{f}`" for f in FEATURE_NAMES)
        + "), `classes`, `activation`, `mean`, `scale`, `weights`, `biases` |",
        "| `meta` | object | no | free-form plain JSON (source, survey figures) |",
        "",
        f"Coordinates are metres in the room frame, each within ±{R.MAX_EXTENT_M:g} m. No other "
        "keys are allowed, at the top or in a landmark.",
        "",
        "Checked beyond the JSON Schema:",
        "",
        *[f"- {rule}." for rule in GEOMETRY_RULES],
        "",
        "A minimal room:",
        "",
        "```json",
        '{"format": "' + R.ROOM_FORMAT + '", "name": "Hall A",',
        ' "walls": [[[-5, -4], [5, -4], [5, 4], [-5, 4]], [[1, 1], [1.6, 1], [1.6, 1.5], [1, 1.5]]],',
        ' "landmarks": [{"id": "R1", "kind": "reflector", "x": -4.95, "y": -3.0}]}',
        "```",
        "",
    ]
    return "\n".join(lines)
