"""VDA 5050 3.0 beside 2.1, pure: the integrity rule, every message of both versions against
its official schema, instantActions of both versions, the map hash check."""

from __future__ import annotations

import hashlib
import json

import jsonschema
import numpy as np
import pytest
from pydantic import ValidationError

from roompose.errors import MapActionError
from roompose.mqtt import actions as A
from roompose.mqtt import payloads as P
from roompose.mqtt import payloads_v3 as P3
from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.mqtt.integrity import LocalizationErrorLatch, position_std, vouched
from roompose.mqtt.vda import VdaVehicle
from roompose.mqtt.vda_common import ActionState, MapEntry, VdaError
from roompose.runtime.mapfetch import check_hash, check_link

SETTINGS = MqttSettings(url="mqtt://127.0.0.1:1883")
ID21 = Vda5050Identity(manufacturer="Acme", serial_number="FL-07")
ID30 = Vda5050Identity(manufacturer="Acme", serial_number="FL-08", version="3.0")
STATUSES = ["initializing", "tracking", "coasting", "relocalizing", "lost", "stale"]


def _validators(shared_dir) -> dict[tuple[str, str], jsonschema.Draft202012Validator]:
    out = {}
    for ver, folder in (("2.1", "2.1.0"), ("3.0", "3.0")):
        for name in ("visualization", "state", "connection", "instantActions"):
            doc = json.loads((shared_dir / "vda5050" / folder / f"{name}.schema").read_text())
            out[(ver, name)] = jsonschema.Draft202012Validator(doc)
    return out


def _cov(std: float) -> list[list[float]]:
    return [[std**2, 0.0, 0.0], [0.0, (0.5 * std) ** 2, 0.0], [0.0, 0.0, 1e-4]]


def _msg(status: str, std: float | None = 0.02, x: float | None = 1.0) -> dict:
    return {
        "sensor": "fl-07",
        "seq": 1,
        "stamp": "2026-12-15T08:00:00.125Z",
        "sensor_ts_ms": 125,
        "x": x,
        "y": -2.0,
        "theta": 4.0,
        "covariance": _cov(std) if std is not None else None,
        "quality": 0.8,
        "status": status,
        "room_id": "hall-a@3",
        "matched_ratio": 0.9,
        "latency_ms": 3.0,
    }


# --- the integrity rule ----------------------------------------------------------------


def test_vouched_rule() -> None:
    assert vouched(_msg("tracking", std=None))  # tracking: this scan was fitted and validated
    assert vouched(_msg("tracking", std=5.0))
    # By default a pose this scan did not confirm is never vouched for, however tight.
    assert not vouched(_msg("coasting", std=0.001))
    assert vouched(_msg("coasting", std=0.05), max_std_m=0.1)
    assert not vouched(_msg("coasting", std=0.1), max_std_m=0.1)  # at the bound: no longer
    assert not vouched(_msg("coasting", std=0.3), max_std_m=0.1)
    assert not vouched(_msg("coasting", std=None), max_std_m=0.1)  # an unusable bound fails
    assert vouched(_msg("coasting", std=0.3), max_std_m=0.5)
    for status in ("initializing", "relocalizing", "lost", "stale"):
        assert not vouched(_msg(status, std=0.001)), status
    # the major axis counts, not the x axis alone
    cov = [[0.0001, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, 0.0, 0.0]]
    assert position_std(cov) == pytest.approx(0.2)
    assert not vouched({**_msg("coasting"), "covariance": cov})


def test_both_versions_use_the_one_rule() -> None:
    rng = np.random.default_rng(3)
    settings = MqttSettings(localized_max_std_m=0.07)
    seen = set()
    for i in range(300):
        msg = _msg(STATUSES[i % 6], std=float(rng.uniform(0.0, 0.15)))
        want = vouched(msg, 0.07)
        seen.add(want)
        v2 = P.visualization_payload(msg, header_id=i, settings=settings, ident=ID21, now=0.0)
        v3 = P3.visualization_payload(msg, header_id=i, settings=settings, ident=ID30, now=0.0)
        assert v2["agvPosition"]["positionInitialized"] is want
        assert v3["mobileRobotPosition"]["localized"] is want
        s2 = P.state_payload(msg, header_id=i, settings=settings, ident=ID21, now=0.0)
        s3 = P3.state_payload(msg, header_id=i, settings=settings, ident=ID30, now=0.0)
        assert s2["agvPosition"]["positionInitialized"] is want
        assert s3["mobileRobotPosition"]["localized"] is want
        # the shared mapping: the same numbers in both
        for k in ("x", "y", "theta", "localizationScore", "deviationRange"):
            assert v2["agvPosition"][k] == v3["mobileRobotPosition"][k]
    assert seen == {True, False}


def test_localization_error_latch() -> None:
    latch = LocalizationErrorLatch()
    seq = ["initializing", "tracking", "coasting", "lost", "relocalizing", "coasting", "tracking"]
    got = [latch.update(_msg(s, std=0.3 if s == "coasting" and i > 3 else 0.02)) for i, s in enumerate(seq)]
    # raised by lost, held while relocalizing and coasting beyond the bound, cleared by tracking
    assert got == [False, False, False, True, True, True, False]


# --- every message of both versions against its official schema -------------------------


def test_every_message_validates_against_its_schema(shared_dir) -> None:
    val = _validators(shared_dir)
    rng = np.random.default_rng(5)
    actions = [
        ActionState("a1", "FINISHED", "", "initPosition"),
        ActionState("a2", "FAILED", "no such room", "initPosition"),
        ActionState("m1", "INITIALIZING", "", "downloadMap"),
        ActionState("m2", "RUNNING", "", "downloadMap"),
        ActionState("m3", "FINISHED", "", "enableMap"),
        ActionState("m4", "FAILED", "in use", "deleteMap"),
    ]
    maps = [MapEntry("hall-a", "3", True), MapEntry("hall-a", "2", False), MapEntry("b", "1", False)]
    errors = [
        VdaError("LOCALIZATION_ERROR", "FATAL", "lost"),
        VdaError("DUPLICATE_MAP", "WARNING", "", (("mapId", "hall-a"), ("mapVersion", "3"))),
    ]
    for i in range(120):
        status = STATUSES[i % 6]
        msg = _msg(status, std=float(rng.uniform(0, 0.2)), x=None if i % 11 == 0 else 1.0)
        for ver, ident in (("2.1", ID21), ("3.0", ID30)):
            vehicle = VdaVehicle(SETTINGS, "fl-07", ident)
            vehicle.note_pose(msg)
            for a in actions:
                vehicle.record(a)
            vehicle.maps = maps
            vehicle.map_errors = errors[1:]
            vis = json.loads(P.dumps(vehicle.visualization(msg, now=1.8e9, map_id=None)))
            st = json.loads(P.dumps(vehicle.state(now=1.8e9, map_id=None)))
            val[(ver, "visualization")].validate(vis)
            val[(ver, "state")].validate(st)
            for c in ("ONLINE", "OFFLINE", vehicle.connection_broken):
                val[(ver, "connection")].validate(vehicle.connection(c, header_id=i, now=1.8e9))
            if msg["x"] is None:
                assert "agvPosition" not in vis and "mobileRobotPosition" not in vis
            # the schemas are not vacuous: a message of one version fails the other's schema
            other = "2.1" if ver == "3.0" else "3.0"
            with pytest.raises(jsonschema.ValidationError):
                val[(other, "state")].validate(st)
    with pytest.raises(jsonschema.ValidationError):
        val[("2.1", "connection")].validate(
            P.connection_payload("CONNECTION_BROKEN", header_id=0, settings=SETTINGS, ident=ID21, now=0)
        )


def test_version_specific_fields_and_topics() -> None:
    v3 = VdaVehicle(SETTINGS, "fl-08", ID30)
    v2 = VdaVehicle(SETTINGS, "fl-07", ID21)
    assert v3.topics.visualization == "uagv/v3/Acme/FL-08/visualization"
    assert v3.topics.connection == "uagv/v3/Acme/FL-08/connection"
    assert v2.topics.state == "uagv/v2/Acme/FL-07/state"
    assert v2.topics.connection == "uagv/v2/Acme/FL-07/connection"
    msg = _msg("lost")
    v3.note_pose(msg)
    v3.record(ActionState("i1", "FINISHED", "", "initPosition"))
    st = v3.state(now=0.0, map_id=None)
    assert st["version"] == "3.0.0"
    # 3.0 keeps the version out of mapId (it is in maps[].mapVersion)
    assert st["mobileRobotPosition"]["mapId"] == "hall-a"
    assert st["mobileRobotPosition"]["localized"] is False
    assert st["errors"][0]["errorType"] == "LOCALIZATION_ERROR"
    assert st["errors"][0]["errorLevel"] == "FATAL"
    assert st["actionStates"] == []
    assert st["instantActionStates"] == [
        {"actionId": "i1", "actionType": "initializePosition", "actionStatus": "FINISHED"}
    ]
    vis = v3.visualization(msg, now=0.0, map_id=None)
    assert vis["referenceStateHeaderId"] == 0
    v2.note_pose(msg)
    s2 = v2.state(now=0.0, map_id=None)
    assert s2["agvPosition"]["mapId"] == "hall-a@3" and s2["version"] == "2.1.0"
    assert s2["errors"][0]["errorType"] == "LOCALIZATION_ERROR"
    # the same action id is updated in place (INITIALIZING → RUNNING → FINISHED)
    v2.record(ActionState("d", "INITIALIZING", "", "downloadMap"))
    v2.record(ActionState("d", "RUNNING", "", "downloadMap"))
    assert [a.status for a in v2.action_states] == ["RUNNING"]
    with pytest.raises(ValidationError):
        Vda5050Identity(version="2.0")  # type: ignore[arg-type]


# --- instantActions of both versions -----------------------------------------------------


def _actions(*acts: dict, version: str = "3.0.0") -> dict:
    return {
        "headerId": 3,
        "timestamp": "2026-12-15T08:00:00.000Z",
        "version": version,
        "manufacturer": "Acme",
        "serialNumber": "FL-08",
        "actions": list(acts),
    }


def _act(kind: str, aid: str, **params: object) -> dict:
    return {
        "actionType": kind,
        "actionId": aid,
        "blockingType": "NONE",
        "actionParameters": [{"key": k, "value": v} for k, v in params.items()],
    }


def test_parse_actions_both_versions(shared_dir) -> None:
    val = _validators(shared_dir)
    msg = _actions(
        _act("downloadMap", "d1", mapId="hall-a", mapVersion="4",
             mapDownloadLink="http://127.0.0.1:9/a.json", mapHash="sha256:" + "0" * 64),
        _act("enableMap", "e1", mapId="hall-a", mapVersion="4"),
        _act("initializePosition", "i1", x=1.0, y=2.0, theta=0.5, mapId="hall-a", lastNodeId="n7"),
        _act("initPosition", "i2", x="1.5", y="2", theta="0"),
        _act("deleteMap", "x1", mapId="hall-a", mapVersion="v4"),
        _act("downloadMap", "x2", mapId="hall-a", mapVersion="5"),
        _act("enableMap", "x3", mapId="hall/a", mapVersion="5"),
        _act("startPause", "p1"),
        _act("stateRequest", "s1"),
    )
    val[("3.0", "instantActions")].validate(msg)
    val[("2.1", "instantActions")].validate({**msg, "version": "2.1.0"})
    parsed = A.parse_actions(json.dumps(msg))
    assert parsed.ignored == 1 and parsed.header_id == 3
    kinds = [type(a).__name__ for a in parsed.actions]
    assert kinds == ["MapAction", "MapAction", "InitPosition", "InitPosition"] + ["Rejected"] * 3 + [
        "StateAction"
    ]
    d, e, i1, i2, *rej, sr = parsed.actions
    assert sr == A.StateAction("stateRequest", "s1")
    assert isinstance(d, A.MapAction) and d.ref == "hall-a@4" and d.map_hash and d.download_link
    assert isinstance(e, A.MapAction) and e.action_type == "enableMap" and e.download_link is None
    assert (i1.x, i1.y, i1.map_id, i1.last_node_id) == (1.0, 2.0, "hall-a", "n7")  # type: ignore[union-attr]
    assert i2.x == 1.5  # type: ignore[union-attr]
    reasons = [r.reason for r in rej]  # type: ignore[union-attr]
    assert "mapVersion" in reasons[0] and "mapDownloadLink" in reasons[1] and "mapId" in reasons[2]
    assert [r.action_id for r in rej] == ["x1", "x2", "x3"]  # type: ignore[union-attr]
    with pytest.raises(P.MalformedMessage):
        A.parse_actions(b"{\"actions\": 3}")


def test_map_hash_and_link_checks() -> None:
    data = b'{"format": "roompose.room/1"}'
    digest = hashlib.sha256(data).hexdigest()
    check_hash(data, digest)
    check_hash(data, "SHA256:" + digest.upper())
    check_hash(data, "sha512:" + hashlib.sha512(data).hexdigest())
    for bad in ("0" * 64, "sha256:" + "0" * 64, "nosuchalgo:00"):
        with pytest.raises(MapActionError) as exc:
            check_hash(data, bad)
        assert exc.value.error_type == "MAP_HASH_MISMATCH"
    check_link("https://maps.example/a.json")
    for bad in ("ftp://h/a", "file:///etc/passwd", "http:///nohost", "gopher://x"):
        with pytest.raises(MapActionError):
            check_link(bad)


# --- asyncapi.yaml documents the 3.0 side too ------------------------------------------------


def test_asyncapi_documents_both_versions(shared_dir) -> None:
    import re
    from pathlib import Path

    import yaml

    doc = yaml.safe_load(
        (Path(__file__).resolve().parents[1] / "openapi" / "asyncapi.yaml").read_text()
    )
    val = _validators(shared_dir)

    def documented(name: str) -> jsonschema.Draft202012Validator:
        return jsonschema.Draft202012Validator({**doc, "$ref": f"#/components/schemas/{name}"})

    # the connection channel is where the bridge publishes, for either major version
    for ident in (ID21, ID30):
        v = VdaVehicle(SETTINGS, "fl-07", ident)
        values = {"interface": "uagv", "major": "v3" if v.v3 else "v2",
                  "manufacturer": "Acme", "serial": ident.serial_number}
        addr = re.sub(r"\{(\w+)\}", lambda m, vals=values: vals[m.group(1)], doc["channels"]["connection"]["address"])
        assert addr == v.topics.connection
    v3 = VdaVehicle(SETTINGS, "fl-08", ID30)
    v2 = VdaVehicle(SETTINGS, "fl-07", ID21)
    for i, status in enumerate(STATUSES * 3):
        msg = _msg(status, std=0.02 * i)
        for v, vis_name, st_name in ((v2, "visualization", "state"), (v3, "visualizationV3", "stateV3")):
            v.note_pose(msg)
            v.record(ActionState(f"d{i}", ["INITIALIZING", "RUNNING", "FINISHED", "FAILED"][i % 4], "", "downloadMap"))
            v.maps = [MapEntry("hall-a", str(i + 1), i % 2 == 0)]
            v.map_errors = [VdaError("MAP_IN_USE", "WARNING", "x", (("mapId", "hall-a"),))]
            documented(vis_name).validate(json.loads(P.dumps(v.visualization(msg, now=1.8e9, map_id=None))))
            documented(st_name).validate(json.loads(P.dumps(v.state(now=1.8e9, map_id=None))))
            for c in ("ONLINE", "OFFLINE", v.connection_broken):
                documented("connection").validate(v.connection(c, header_id=i, now=1.8e9))
    # the documented map lifecycle example is a valid 3.0 message and parses as documented
    examples = doc["components"]["messages"]["instantActions"]["examples"]
    ex = next(e for e in examples if e["name"] == "mapLifecycle")["payload"]
    val[("3.0", "instantActions")].validate(ex)
    documented("instantActions").validate(ex)
    kinds = [getattr(a, "action_type", "init") for a in A.parse_actions(json.dumps(ex)).actions]
    assert kinds == ["downloadMap", "enableMap", "init"]
    # not vacuous: a 2.1 state is not a documented 3.0 one
    with pytest.raises(jsonschema.ValidationError):
        documented("stateV3").validate(v2.state(now=0.0, map_id=None))
