"""The odometry sample: the pydantic model, the asyncapi schema and its examples agree."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import pytest
import yaml

from roompose.mqtt.bridge import MqttBridge
from roompose.mqtt.config import MqttSettings
from roompose.odomsg import OdometryInput, describe_error, parse_odometry_json
from roompose.poses import PoseBus

DOC = yaml.safe_load(
    (Path(__file__).resolve().parents[1] / "openapi" / "asyncapi.yaml").read_text()
)
SCHEMA = jsonschema.Draft202012Validator({**DOC, "$ref": "#/components/schemas/odometry"})

GOOD = [
    ({"stamp": 10, "vx": 0.5, "omega": 0.1}, [OdometryInput(10, None, twist=(0.5, 0.0, 0.1))]),
    ({"stamp": 10, "vx": 0.5, "vy": -0.1, "omega": 0.1},
     [OdometryInput(10, None, twist=(0.5, -0.1, 0.1))]),
    ({"samples": [{"stamp": 1, "x": 1, "y": 2, "theta": 3}]},
     [OdometryInput(1, None, pose=(1.0, 2.0, 3.0))]),
    ({"stamp": "2026-01-05T10:00:00.125Z", "x": 0, "y": 0, "theta": 0},
     [OdometryInput(None, 1767607200.125, pose=(0.0, 0.0, 0.0))]),
    # no offset = UTC
    ({"stamp": "2026-01-05T10:00:00", "vx": 0, "omega": 0},
     [OdometryInput(None, 1767607200.0, twist=(0.0, 0.0, 0.0))]),
]

BAD = [
    ({"stamp": 10, "vx": 0.5}, "samples.0", "needs vx and omega"),
    ({"stamp": 10, "x": 1, "y": 2}, "samples.0", "needs x, y and theta"),
    ({"stamp": 10}, "samples.0", "give either"),
    ({"stamp": 10, "vx": 1, "omega": 0, "theta": 1}, "samples.0", "not both"),
    ({"stamp": 1.5, "vx": 1, "omega": 0}, "samples.0.stamp", "integer"),
    ({"stamp": True, "vx": 1, "omega": 0}, "samples.0.stamp", "integer"),
    ({"stamp": -1, "vx": 1, "omega": 0}, "samples.0.stamp", "0…4294967295"),
    ({"stamp": 2**32, "vx": 1, "omega": 0}, "samples.0.stamp", "0…4294967295"),
    ({"stamp": "noon", "vx": 1, "omega": 0}, "samples.0.stamp", "not an ISO 8601"),
    ({"stamp": 1, "vx": "fast", "omega": 0}, "samples.0.vx", "valid number"),
    ({"stamp": 1, "vx": 1, "omega": 0, "wheel": 2}, "samples.0.wheel", "Extra"),
    ({"samples": []}, "samples", "at least 1"),
    ({"samples": [{"stamp": 1, "vx": 1, "omega": 0}] * 1001}, "samples", "at most 1000"),
    ([{"stamp": 1, "vx": 1, "omega": 0}], "", "object"),
]


@pytest.mark.parametrize(("body", "want"), GOOD)
def test_good_samples(body: dict, want: list[OdometryInput]) -> None:
    assert parse_odometry_json(json.dumps(body)) == want
    SCHEMA.validate(body)


@pytest.mark.parametrize(("body", "path", "why"), BAD)
def test_malformed_samples_name_the_field(body: object, path: str, why: str) -> None:
    with pytest.raises(ValueError) as ei:
        parse_odometry_json(json.dumps(body))
    text = describe_error(ei.value)
    assert text.startswith(f"{path}: " if path else "") and why in text, text
    if not (isinstance(body, dict) and isinstance(body.get("stamp"), str)):
        with pytest.raises(jsonschema.ValidationError):
            SCHEMA.validate(body)


def test_non_finite_values_pass_the_shape_check_for_the_buffer_to_reject() -> None:
    # NaN is well-formed JSON to Python; the odometry buffer counts it with a reason.
    (s,) = parse_odometry_json('{"stamp": 5, "vx": NaN, "omega": 0}')
    assert s.twist is not None and math.isnan(s.twist[0])
    with pytest.raises(ValueError):
        parse_odometry_json(b"\xff\xfe")


def test_documented_examples_and_topic() -> None:
    msgs = DOC["components"]["messages"]["odometry"]["examples"]
    for ex in msgs:
        SCHEMA.validate(ex["payload"])
        assert parse_odometry_json(json.dumps(ex["payload"]))
    settings = MqttSettings()
    bridge = MqttBridge(settings, PoseBus(), {"fl-07": None}, on_odometry=lambda s, x: None)  # type: ignore[arg-type,return-value]
    assert bridge._odometry_topic == {f"{settings.roompose_prefix}/fl-07/odometry": "fl-07"}
    assert DOC["channels"]["odometry"]["address"] == "{prefix}/{sensor}/odometry"
    assert DOC["operations"]["receiveOdometry"]["channel"]["$ref"] == "#/channels/odometry"
