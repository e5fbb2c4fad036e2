"""openapi/asyncapi.yaml documents every topic the bridge uses, with schemas the payloads meet."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml

from roompose.core.types import DevicePose, Pose2D, PoseEstimate
from roompose.mqtt import payloads as P
from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.poses import pose_message

DOC_PATH = Path(__file__).resolve().parents[1] / "openapi" / "asyncapi.yaml"
SETTINGS = MqttSettings()
IDENT = Vda5050Identity(manufacturer="Acme", serial_number="FL-07")


@pytest.fixture(scope="module")
def doc() -> dict:
    return yaml.safe_load(DOC_PATH.read_text())


def _validator(doc: dict, schema: str) -> jsonschema.Draft202012Validator:
    # the whole document is the root resource, so local $refs resolve
    return jsonschema.Draft202012Validator({**doc, "$ref": f"#/components/schemas/{schema}"})


def _poses(n: int) -> list[dict]:
    rng = np.random.default_rng(11)
    out = []
    for i in range(n):
        a = rng.normal(size=(3, 3)) * 0.03
        est = PoseEstimate(
            Pose2D(*rng.uniform(-9, 9, 3)) if i % 5 else None,
            a @ a.T if i % 7 else None,
            ["tracking", "lost", "relocalizing", "initializing", "stale"][i % 5],  # type: ignore[arg-type]
            quality=float(rng.uniform()),
            stamp_ms=i * 125,
        )
        dev = DevicePose(1.0, 2.0, 0.1, 3) if i % 3 == 0 else None
        out.append(
            pose_message(
                est, sensor="fl-07", seq=i, stamp=1.8e9 + i / 8, room_id="a@1", device=dev
            ).to_json()
        )
    return out


def test_channels_match_the_bridge_topics(doc: dict) -> None:
    assert doc["asyncapi"].startswith("3.")
    channels = doc["channels"]
    t = P.sensor_topics(SETTINGS, "fl-07", IDENT)
    values = {
        "interface": SETTINGS.vda5050_interface,
        "major": SETTINGS.vda5050_major_version,
        "manufacturer": "Acme",
        "serial": "FL-07",
        "prefix": SETTINGS.roompose_prefix,
        "sensor": "fl-07",
    }
    addresses = {
        name: re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], ch["address"])
        for name, ch in channels.items()
    }
    assert addresses["visualization"] == t.visualization
    assert addresses["instantActions"] == t.instant_actions
    assert addresses["state"] == t.state
    assert addresses["pose"] == t.pose
    assert addresses["status"] == t.status
    assert addresses["wsPoses"] == "/api/v1/ws/poses"
    assert "sensor" in channels["wsPoses"]["bindings"]["ws"]["query"]["properties"]
    for name, ch in channels.items():
        for p in re.findall(r"\{(\w+)\}", ch["address"]):
            assert p in ch["parameters"], (name, p)
    # every operation points at an existing channel
    for op in doc["operations"].values():
        assert op["channel"]["$ref"].split("/")[-1] in channels
    status = doc["components"]["messages"]["status"]["payload"]["enum"]
    assert set(status) == {P.STATUS_ONLINE.decode(), P.STATUS_STALE.decode(),
                           P.STATUS_OFFLINE.decode()}
    assert addresses["actions"] == f"{SETTINGS.roompose_prefix}/fl-07/actions"


def test_init_results_meet_the_documented_schema(doc: dict) -> None:
    from roompose.mqtt.initresults import InitResult

    v = _validator(doc, "initResult")
    v.validate(InitResult("fl-07", "a1", "initPosition", "rejected", "missing x").as_dict(
        "2026-12-13T08:00:00.125Z"))
    v.validate(InitResult("fl-07", "a2", "initializePosition", "overridden", "far", 1.0, 2.0,
                          0.5).as_dict("2026-12-13T08:00:00.125Z"))


def test_payloads_meet_the_documented_schemas(doc: dict, shared_dir) -> None:
    vis_doc = _validator(doc, "visualization")
    state_doc = _validator(doc, "state")
    pose_doc = _validator(doc, "poseMessage")
    for i, msg in enumerate(_poses(40)):
        pose_doc.validate(json.loads(P.pose_payload(msg)))
        vis = P.visualization_payload(msg, header_id=i, settings=SETTINGS, ident=IDENT, now=1.8e9)
        vis_doc.validate(vis)
        st = P.state_payload(
            msg,
            header_id=i,
            settings=SETTINGS,
            ident=IDENT,
            now=1.8e9 + 0.0004,
            action_states=[P.ActionState("a", "FINISHED")],
        )
        state_doc.validate(st)
    # the documented schemas are not vacuous
    with pytest.raises(jsonschema.ValidationError):
        pose_doc.validate({**_poses(2)[1], "status": "happy"})
    with pytest.raises(jsonschema.ValidationError):
        vis_doc.validate({**vis, "timestamp": "2026-12-13T08:00:00Z"})


def test_documented_instant_actions_example(doc: dict, shared_dir) -> None:
    official = jsonschema.Draft202012Validator(
        json.loads((shared_dir / "vda5050/2.1.0/instantActions.schema").read_text())
    )
    examples = doc["components"]["messages"]["instantActions"]["examples"]
    example = next(e for e in examples if e["name"] == "initPosition")
    official.validate(example["payload"])
    _validator(doc, "instantActions").validate(example["payload"])
    (init,) = P.parse_instant_actions(json.dumps(example["payload"])).init_positions
    assert (init.x, init.y, init.theta, init.map_id) == (1.5, -2.0, 0.5, "hall-a")
    (pose_example,) = doc["components"]["messages"]["pose"]["examples"]
    _validator(doc, "poseMessage").validate(pose_example["payload"])
