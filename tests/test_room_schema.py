"""The published room format (openapi/room.schema.json, docs/room-format.md) is generated from
the validator and agrees with it: what the schema refuses, parse_room refuses too."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from tests.helpers.service import box_room

from roompose.api.openapi_dump import render_room_schema
from roompose.core.room import parse_room
from roompose.core.roomschema import room_format_markdown, room_json_schema
from roompose.errors import RoomValidationError
from roompose.sim import builtin_doc

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = jsonschema.Draft202012Validator(room_json_schema())


def test_published_files_are_the_generated_ones() -> None:
    # Before: the format was specified only outside the repository.
    assert (ROOT / "openapi" / "room.schema.json").read_text() == render_room_schema()
    assert (ROOT / "docs" / "room-format.md").read_text() == room_format_markdown()
    jsonschema.Draft202012Validator.check_schema(room_json_schema())


def test_openapi_upload_body_is_the_room_schema() -> None:
    doc = json.loads((ROOT / "openapi" / "openapi.json").read_text())
    body = doc["paths"]["/api/v1/rooms"]["post"]["requestBody"]["content"]["application/json"]
    walls = body["schema"]["properties"]["walls"]
    assert walls["items"] != {} and "oneOf" in walls["items"]
    kinds = body["schema"]["properties"]["landmarks"]["items"]["properties"]["kind"]["enum"]
    assert kinds == ["reflector", "corner", "marker"]
    assert "$ref" not in json.dumps(body["schema"])  # self-contained inside the document


@pytest.mark.parametrize("scene", ["paper", "pillars", "racks", "corridor", "warehouse"])
def test_every_builtin_room_meets_the_schema(scene: str) -> None:
    doc = builtin_doc(scene)
    parse_room(doc)
    VALIDATOR.validate(doc)


def _mutations() -> list[tuple[str, Any]]:
    def m(fn: Any) -> Any:
        d = copy.deepcopy(box_room())
        fn(d)
        return d

    return [
        ("unknown key", m(lambda d: d.update(colour="red"))),
        ("wrong format", m(lambda d: d.update(format="roompose.room/2"))),
        ("empty name", m(lambda d: d.update(name=""))),
        ("name not text", m(lambda d: d.update(name=True))),
        ("walls not a list", m(lambda d: d.update(walls={"a": 1}))),
        ("vertex of 3", m(lambda d: d["walls"][1].__setitem__(0, [1.0, 1.0, 0.0]))),
        ("vertex a bool", m(lambda d: d["walls"][1].__setitem__(0, [True, 1.0]))),
        ("polygon of 2", m(lambda d: d["walls"].__setitem__(1, [[0, 0], [1, 1]]))),
        ("polyline extra key", m(lambda d: d["walls"].append({"polyline": [[0, 0], [1, 0]], "z": 1}))),
        ("too far", m(lambda d: d["walls"][1].__setitem__(0, [2000.0, 1.0]))),
        ("landmark kind", m(lambda d: d["landmarks"][0].update(kind="beacon"))),
        ("landmark extra", m(lambda d: d["landmarks"][0].update(z=1.0))),
        ("landmark no id", m(lambda d: d["landmarks"][0].pop("id"))),
        ("point of 2", m(lambda d: d.update(points=[[0.0, 0.0]]))),
        ("negative sigma", m(lambda d: d.update(points=[[0.0, 0.0, -0.1]]))),
        ("meta not object", m(lambda d: d.update(meta=[1]))),
        ("corner_model not object", m(lambda d: d.update(corner_model=[1]))),
    ]


@pytest.mark.parametrize(("what", "doc"), _mutations(), ids=[w for w, _ in _mutations()])
def test_schema_and_validator_refuse_the_same_structural_faults(what: str, doc: Any) -> None:
    assert not VALIDATOR.is_valid(doc), what
    with pytest.raises(RoomValidationError):
        parse_room(doc)


def test_a_valid_room_passes_both() -> None:
    doc = box_room()
    doc["walls"].append({"polyline": [[-2.0, 0.0], [-2.0, 2.0]]})
    doc["points"] = [[0.0, 4.45, 0.01], [1.0, 4.45, 0.0]]
    parse_room(doc)
    VALIDATOR.validate(doc)
