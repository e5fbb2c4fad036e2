"""Pure MQTT payloads and settings: VDA 5050 schema validity, NaN safety, instantActions parsing."""

from __future__ import annotations

import json
import math
import re
from datetime import UTC, datetime

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from roompose.core.types import Pose2D, PoseEstimate
from roompose.mqtt import payloads as P
from roompose.mqtt.config import MqttSettings, Vda5050Identity, resolve_identity
from roompose.poses import pose_message

ISO_MS_Z = re.compile(r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}\.\d{3}Z$")
SETTINGS = MqttSettings(url="mqtt://127.0.0.1:1883")
IDENT = Vda5050Identity(manufacturer="Acme", serial_number="FL-07")


def _schema(shared_dir, name: str) -> jsonschema.Draft202012Validator:
    doc = json.loads((shared_dir / "vda5050/2.1.0" / f"{name}.schema").read_text())
    return jsonschema.Draft202012Validator(doc)


def _pose(rng: np.random.Generator, status: str = "tracking") -> dict:
    a = rng.normal(size=(3, 3)) * 0.05
    cov = a @ a.T
    est = PoseEstimate(
        Pose2D(*rng.uniform(-20, 20, 2), rng.uniform(-10, 10)),
        cov,
        status,  # type: ignore[arg-type]
        quality=float(rng.uniform(0, 1)),
        stamp_ms=int(rng.integers(0, 2**31)),
    )
    return pose_message(
        est, sensor="fl-07", seq=1, stamp=1.8e9 + rng.uniform(0, 1e6), room_id="hall-a@3"
    ).to_json()


def test_visualization_validates_and_carries_the_pose(shared_dir) -> None:
    validator = _schema(shared_dir, "visualization")
    rng = np.random.default_rng(7)
    for i in range(200):
        status = ["tracking", "lost", "initializing", "relocalizing"][i % 4]
        msg = _pose(rng, status)
        vis = P.visualization_payload(msg, header_id=i, settings=SETTINGS, ident=IDENT, now=0.0)
        validator.validate(vis)
        # through JSON without NaN: what goes on the wire
        vis = json.loads(P.dumps(vis))
        assert vis["headerId"] == i
        assert ISO_MS_Z.match(vis["timestamp"]) and vis["timestamp"] == msg["stamp"]
        assert (vis["version"], vis["manufacturer"], vis["serialNumber"]) == (
            "2.1.0",
            "Acme",
            "FL-07",
        )
        pos = vis["agvPosition"]
        assert (pos["x"], pos["y"]) == (msg["x"], msg["y"])
        assert -math.pi <= pos["theta"] <= math.pi
        assert math.isclose(math.cos(pos["theta"]), math.cos(msg["theta"]), abs_tol=1e-9)
        assert math.isclose(math.sin(pos["theta"]), math.sin(msg["theta"]), abs_tol=1e-9)
        assert pos["mapId"] == "hall-a@3"
        assert pos["positionInitialized"] is (status == "tracking")
        assert pos["localizationScore"] == msg["quality"]
        cov = np.array(msg["covariance"])
        assert pos["deviationRange"] == pytest.approx(
            P.DEVIATION_SIGMAS * math.sqrt(np.linalg.eigvalsh(cov[:2, :2]).max()), rel=1e-5
        )


def test_deviation_range_is_the_major_axis() -> None:
    # an ellipse with 0.3 m and 0.1 m standard deviations, rotated 30 degrees
    c, s = math.cos(0.5236), math.sin(0.5236)
    r = np.array([[c, -s], [s, c]])
    cov = np.zeros((3, 3))
    cov[:2, :2] = r @ np.diag([0.09, 0.01]) @ r.T
    cov[2, 2] = 1e-4
    assert P.deviation_range(cov.tolist()) == pytest.approx(P.DEVIATION_SIGMAS * 0.3, rel=1e-6)
    cov[0, 1] = float("nan")
    assert P.deviation_range(cov.tolist()) is None
    assert P.deviation_range(None) is None
    assert P.deviation_range([[1.0]]) is None


def test_non_finite_values_never_leave(shared_dir) -> None:
    validator = _schema(shared_dir, "visualization")
    base = {
        "sensor": "fl-07",
        "stamp": "2026-12-13T08:00:00.125Z",
        "x": 1.0,
        "y": 2.0,
        "theta": 7.0,
        "covariance": [[float("inf"), 0, 0], [0, 1, 0], [0, 0, 1]],
        "quality": float("nan"),
        "status": "tracking",
        "room_id": None,
    }
    vis = P.visualization_payload(base, header_id=3, settings=SETTINGS, ident=IDENT, now=0.0)
    validator.validate(vis)
    P.dumps(vis)  # allow_nan=False: raises on any NaN/inf
    pos = vis["agvPosition"]
    assert "localizationScore" not in pos and "deviationRange" not in pos
    assert pos["mapId"] == "" and pos["theta"] == pytest.approx(7.0 - 2 * math.pi)
    for bad in (None, float("nan"), float("inf"), "1.0"):
        vis = P.visualization_payload(
            {**base, "x": bad}, header_id=4, settings=SETTINGS, ident=IDENT, now=1.8e9
        )
        validator.validate(vis)
        assert "agvPosition" not in vis  # no made-up position
        P.dumps(vis)
    # a message without a stamp gets "now"
    vis = P.visualization_payload({"x": 1}, header_id=0, settings=SETTINGS, ident=IDENT, now=1.8e9)
    assert vis["timestamp"] == datetime.fromtimestamp(1.8e9, UTC).strftime("%Y-%m-%dT%H:%M:%S.000Z")
    with pytest.raises(ValueError):
        P.dumps({"x": float("nan")})


def test_map_id_override_and_quality_clipping() -> None:
    msg = {"x": 0.0, "y": 0.0, "theta": 0.0, "quality": 1.7, "status": "tracking", "room_id": "a@1"}
    pos = P.agv_position(msg, map_id="hall-b")
    assert pos is not None and pos["mapId"] == "hall-b" and pos["localizationScore"] == 1.0


def test_state_payload_validates(shared_dir) -> None:
    validator = _schema(shared_dir, "state")
    rng = np.random.default_rng(3)
    st = P.state_payload(
        _pose(rng),
        header_id=5,
        settings=SETTINGS,
        ident=IDENT,
        now=1.8e9,
        action_states=[P.ActionState("a1", "FINISHED"), P.ActionState("a2", "FAILED", "no room")],
        last_node_id="n7",
    )
    validator.validate(st)
    assert [a["actionStatus"] for a in st["actionStates"]] == ["FINISHED", "FAILED"]
    assert st["lastNodeId"] == "n7" and "agvPosition" in st
    validator.validate(P.state_payload(None, header_id=0, settings=SETTINGS, ident=IDENT, now=0.0))


def _actions(*actions: dict, **hdr) -> bytes:
    doc = {
        "headerId": 9,
        "timestamp": "2026-12-13T08:00:00.00Z",
        "version": "2.1.0",
        "manufacturer": "Acme",
        "serialNumber": "FL-07",
        "actions": list(actions),
        **hdr,
    }
    return json.dumps(doc).encode()


def _init(action_id: str, **params) -> dict:
    return {
        "actionType": "initPosition",
        "actionId": action_id,
        "blockingType": "HARD",
        "actionParameters": [{"key": k, "value": v} for k, v in params.items()],
    }


def test_parse_instant_actions(shared_dir) -> None:
    validator = _schema(shared_dir, "instantActions")
    raw = _actions(
        _init("a1", x=1.5, y=-2.25, theta=0.5, mapId="hall-b", lastNodeId="n3"),
        {"actionType": "startPause", "actionId": "p1", "blockingType": "HARD"},
        _init("a2", x=" 3.25 ", y="-1e-1", theta="4.0", mapId=""),
        _init("a3", x="nan", y=0, theta=0),
        _init("a4", x=1, theta=0),
        _init("a5", x=True, y=0, theta=0),
    )
    validator.validate(json.loads(raw))
    got = P.parse_instant_actions(raw)
    assert got.header_id == 9 and got.ignored == 1
    assert got.init_positions == [
        P.InitPosition(1.5, -2.25, 0.5, "hall-b", "n3", "a1"),
        P.InitPosition(3.25, -0.1, pytest.approx(4.0 - 2 * math.pi), None, None, "a2"),
    ]
    assert [r[0] for r in got.rejected] == ["a3", "a4", "a5"]
    assert "'y'" in got.rejected[1][1]


def test_parse_instant_actions_v1_pose_object() -> None:
    raw = _actions(
        {
            "actionType": "initPosition",
            "actionId": "old",
            "blockingType": "HARD",
            "actionParameters": [
                {"key": "pose", "value": {"x": "1", "y": 2, "theta": 0, "mapId": "m"}}
            ],
        }
    )
    (ip,) = P.parse_instant_actions(raw).init_positions
    assert (ip.x, ip.y, ip.map_id) == (1.0, 2.0, "m")


@pytest.mark.parametrize(
    "raw", [b"", b"not json", b"[1, 2]", b'{"actions": 3}', b'{"headerId": 1}', b"\xff\xfe"]
)
def test_malformed_instant_actions(raw: bytes) -> None:
    with pytest.raises(P.MalformedMessage):
        P.parse_instant_actions(raw)


def test_topics() -> None:
    s = MqttSettings(url="mqtt://h", vda5050_interface="fleet", roompose_prefix="site/rp")
    t = P.sensor_topics(s, "fl-07", IDENT)
    assert t.visualization == "fleet/v2/Acme/FL-07/visualization"
    assert t.instant_actions == "fleet/v2/Acme/FL-07/instantActions"
    assert t.state == "fleet/v2/Acme/FL-07/state"
    assert (t.pose, t.status) == ("site/rp/fl-07/pose", "site/rp/fl-07/status")
    other = Vda5050Identity(
        manufacturer="B", serial_number="9", interface_name="x", major_version="v3"
    )
    assert P.sensor_topics(s, "s", other).visualization == "x/v3/B/9/visualization"
    assert resolve_identity("fl-08", None).serial_number == "fl-08"
    assert resolve_identity("fl-08", IDENT).serial_number == "FL-07"


def test_settings() -> None:
    s = MqttSettings(url="mqtts://user:p%40ss@broker.example:8884", ca_file="ca.pem")
    assert (s.host, s.port, s.tls) == ("broker.example", 8884, True)
    assert s.credentials() == ("user", "p@ss")
    assert s.redacted_url() == "mqtts://broker.example:8884"
    assert MqttSettings(url="mqtts://b").port == 8883 and MqttSettings(url="mqtt://b").port == 1883
    assert MqttSettings(url="mqtt://u:x@b", username="v", password="w").credentials() == ("v", "w")
    assert MqttSettings().client_id != MqttSettings().client_id  # unique per instance
    for bad in ("http://b", "mqtt://", "mqtt://b:99999", "mqtt://b/path"):
        with pytest.raises(ValidationError):
            MqttSettings(url=bad)
    with pytest.raises(ValidationError, match="surprise"):
        MqttSettings(url="mqtt://b", surprise=1)
    with pytest.raises(ValidationError):
        MqttSettings(publish={"visualisation": True})
    with pytest.raises(ValidationError):
        Vda5050Identity(serial_number="a/b")
    with pytest.raises(ValidationError):
        MqttSettings(reconnect_min_s=3, reconnect_max_s=1)
    # every field documents itself (the config reference is generated from these)
    for model in (MqttSettings, Vda5050Identity):
        for name, f in model.model_fields.items():
            assert f.description, name


_any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    x=st.one_of(st.none(), _any_float),
    y=_any_float,
    theta=_any_float,
    quality=st.one_of(st.none(), _any_float),
    cov=st.one_of(st.none(), st.lists(_any_float, min_size=9, max_size=9)),
    status=st.sampled_from(["initializing", "tracking", "coasting", "relocalizing", "lost", "stale"]),
)
def test_any_numbers_give_valid_finite_messages(
    shared_dir, x, y, theta, quality, cov, status
) -> None:
    validator = _schema(shared_dir, "visualization")
    msg = {
        "sensor": "fl-07",
        "stamp": "2026-12-13T08:00:00.125Z",
        "x": x,
        "y": y,
        "theta": theta,
        "quality": quality,
        "covariance": None if cov is None else [cov[0:3], cov[3:6], cov[6:9]],
        "status": status,
        "room_id": "a@1",
    }
    vis = P.visualization_payload(msg, header_id=0, settings=SETTINGS, ident=IDENT, now=0.0)
    json.loads(P.dumps(vis))  # raises on NaN / inf
    validator.validate(vis)
    pos = vis.get("agvPosition")
    finite = all(v is not None and math.isfinite(v) for v in (x, y, theta))
    assert (pos is not None) is finite
    if pos is None:
        return
    assert -math.pi <= pos["theta"] <= math.pi
    assert pos["positionInitialized"] is (status == "tracking")
    # The optional fields are there exactly when their input is usable, with the value an
    # independent computation gives: the clipped quality, and 2 σ along the major axis from
    # the closed-form eigenvalue of the symmetrised 2×2 block.
    if quality is not None and math.isfinite(quality):
        assert pos["localizationScore"] == min(1.0, max(0.0, quality))
    else:
        assert "localizationScore" not in pos
    major = _major_eigenvalue(cov)
    if major is None:
        assert "deviationRange" not in pos
    else:
        # Both eigenvalue computations carry rounding of order eps × the largest entry, and
        # the payload rounds to 1 µm: the band allows exactly that.
        lam, tol = major
        lo = 2.0 * math.sqrt(max(0.0, lam - tol)) - 5.1e-7
        hi = 2.0 * math.sqrt(lam + tol) + 5.1e-7
        assert lo <= pos["deviationRange"] <= hi, (pos["deviationRange"], lo, hi)


def _major_eigenvalue(cov: list[float] | None) -> tuple[float, float] | None:
    """(largest eigenvalue, its rounding tolerance) of the symmetrised xy block, closed form;
    None where the payload must leave ``deviationRange`` out."""
    if cov is None or not all(math.isfinite(v) for v in cov):
        return None
    a, b, d = cov[0], 0.5 * cov[1] + 0.5 * cov[3], cov[4]
    scale = max(abs(a), abs(b), abs(d))
    if scale == 0.0:
        return 0.0, 0.0
    lam = scale * (0.5 * (a / scale + d / scale) + math.hypot(0.5 * (a / scale - d / scale), b / scale))
    if not math.isfinite(lam):  # beyond the float range: no usable bound
        return None
    tol = 1e-12 * scale
    if lam < 0.0:
        # The payload leaves deviationRange out for any negative largest eigenvalue (e.g.
        # diag(-1e12, -1): λ = -1, within a rounding band of 1 but still no variance).
        return None
    return lam, tol


def test_map_id_without_version_when_configured() -> None:
    # A master control configured with the map `hall-a` does not match `hall-a@3`.
    rng = np.random.default_rng(5)
    msg = {**_pose(rng), "room_id": "hall-a@3"}
    plain = MqttSettings(url="mqtt://127.0.0.1:1883", map_id_with_version=False)
    for s, want in ((SETTINGS, "hall-a@3"), (plain, "hall-a")):
        vis = P.visualization_payload(msg, header_id=1, settings=s, ident=IDENT, now=0.0)
        st_msg = P.state_payload(msg, header_id=1, settings=s, ident=IDENT, now=0.0)
        assert vis["agvPosition"]["mapId"] == want
        assert st_msg["agvPosition"]["mapId"] == want
