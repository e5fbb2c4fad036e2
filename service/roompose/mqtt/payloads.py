"""Topics and payloads of the MQTT bridge (pure: dicts and bytes in, dicts and bytes out).

VDA 5050 2.x field names (3.0 is ``payloads_v3``; both share ``vda_common``). Every number that leaves here is finite: a non-finite value
either drops the field (optional fields) or the whole ``agvPosition`` (required ones).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.mqtt.integrity import DEFAULT_MAX_STD_M, position_std
from roompose.mqtt.vda_common import (
    DEVIATION_SIGMAS,
    ActionState,
    MapEntry,
    VdaError,
    position,
    wrap_pi,
)
from roompose.poses import iso_utc

STATUS_ONLINE = b"online"
STATUS_OFFLINE = b"offline"
#: The sensor is connected but has not delivered a pose for ``pipeline.stale_after_s``.
STATUS_STALE = b"stale"


# --- topics ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SensorTopics:
    """Every topic of one sensor."""

    visualization: str
    state: str
    instant_actions: str
    pose: str
    status: str
    connection: str = ""


def vda5050_base(settings: MqttSettings, ident: Vda5050Identity,
                 default_major: str | None = None) -> str:
    """``{interface}/{major}/{manufacturer}/{serial}`` of one vehicle (``default_major``: the
    protocol version's own, e.g. ``v3``; 2.1 takes the configured one)."""
    interface = ident.interface_name or settings.vda5050_interface
    major = ident.major_version or default_major or settings.vda5050_major_version
    return f"{interface}/{major}/{ident.manufacturer}/{ident.serial_number}"


def sensor_topics(settings: MqttSettings, sensor: str, ident: Vda5050Identity,
                  default_major: str | None = None) -> SensorTopics:
    base = vda5050_base(settings, ident, default_major)
    own = f"{settings.roompose_prefix}/{sensor}"
    return SensorTopics(
        visualization=f"{base}/visualization",
        state=f"{base}/state",
        instant_actions=f"{base}/instantActions",
        pose=f"{own}/pose",
        status=f"{own}/status",
        connection=f"{base}/connection",
    )


# --- helpers -----------------------------------------------------------------------------


def iso_utc_ms(t: float) -> str:
    """UTC ISO 8601 with milliseconds and ``Z`` (the VDA 5050 timestamp format)."""
    return iso_utc(t)


def _num(v: Any) -> float | None:
    """A finite float or None (bools and strings are not numbers here)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _lenient_num(v: Any) -> float | None:
    """Like :func:`_num`, but numeric strings count: VDA 5050 senders differ there."""
    if isinstance(v, str):
        try:
            v = float(v.strip())
        except ValueError:
            return None
    return _num(v)


def deviation_range(covariance: Any) -> float | None:
    """``DEVIATION_SIGMAS`` x the standard deviation along the major axis of the xy covariance."""
    std = position_std(covariance)
    return round(DEVIATION_SIGMAS * std, 6) if std is not None else None


def header(
    header_id: int, timestamp: str, settings: MqttSettings, ident: Vda5050Identity
) -> dict[str, Any]:
    return {
        "headerId": int(header_id),
        "timestamp": timestamp,
        "version": settings.vda5050_version,
        "manufacturer": ident.manufacturer,
        "serialNumber": ident.serial_number,
    }


def _stamp_of(pose_msg: Mapping[str, Any], now: float) -> str:
    # The position refers to the scan instant, which the pose message carries already in
    # the right format; fall back to "now" for a message without one.
    s = pose_msg.get("stamp")
    if isinstance(s, str) and s.endswith("Z"):
        return s
    return iso_utc_ms(now)


# --- visualization / state ---------------------------------------------------------------


def agv_position(
    pose_msg: Mapping[str, Any],
    map_id: str | None = None,
    *,
    max_std_m: float = DEFAULT_MAX_STD_M,
) -> dict[str, Any] | None:
    """VDA 5050 ``agvPosition`` from a pose message; None when the message has no finite pose."""
    p = position(pose_msg, map_id, max_std_m=max_std_m)
    if p is None:
        return None
    pos: dict[str, Any] = {
        "x": p.x,
        "y": p.y,
        "theta": p.theta,
        "mapId": p.map_id,
        "positionInitialized": p.localized,
    }
    if p.score is not None:
        pos["localizationScore"] = p.score
    if p.deviation is not None:
        pos["deviationRange"] = p.deviation
    return pos


def visualization_payload(
    pose_msg: Mapping[str, Any],
    *,
    header_id: int,
    settings: MqttSettings,
    ident: Vda5050Identity,
    now: float,
    map_id: str | None = None,
) -> dict[str, Any]:
    """The ``…/visualization`` message for one pose message.

    Without a finite pose the message carries the header only (every visualization field is
    optional), so a controller still sees the vehicle is alive but gets no made-up position.
    """
    msg = header(header_id, _stamp_of(pose_msg, now), settings, ident)
    pos = agv_position(pose_msg, map_id, max_std_m=settings.localized_max_std_m)
    if pos is not None:
        msg["agvPosition"] = _map_id_setting(pos, settings)
    return msg


def _map_id_setting(pos: dict[str, Any], settings: MqttSettings) -> dict[str, Any]:
    # A master control configured with the map `hall-a` does not match `hall-a@3`; the
    # version stays available in `state.maps` (mapVersion).
    if not settings.map_id_with_version and isinstance(pos.get("mapId"), str):
        pos["mapId"] = pos["mapId"].split("@", 1)[0]
    return pos


def state_payload(
    pose_msg: Mapping[str, Any] | None,
    *,
    header_id: int,
    settings: MqttSettings,
    ident: Vda5050Identity,
    now: float,
    action_states: Sequence[ActionState] = (),
    last_node_id: str = "",
    map_id: str | None = None,
    maps: Sequence[MapEntry] = (),
    errors: Sequence[VdaError] = (),
) -> dict[str, Any]:
    """A minimal VDA 5050 ``state`` for setups where roompose is the vehicle's adapter.

    It carries ``agvPosition``, the ``actionStates`` of the instant actions, ``maps`` and the
    localization / map ``errors``; the other fields the schema requires are neutral
    placeholders (no order, no e-stop), because roompose knows nothing about orders, the
    battery or safety.
    """
    msg = header(header_id, iso_utc_ms(now), settings, ident)
    msg.update(
        {
            "orderId": "",
            "orderUpdateId": 0,
            "lastNodeId": last_node_id,
            "lastNodeSequenceId": 0,
            "nodeStates": [],
            "edgeStates": [],
            "driving": False,
            "actionStates": [
                {
                    "actionId": a.action_id,
                    "actionType": a.action_type,
                    "actionStatus": a.status,
                    **({"resultDescription": a.description} if a.description else {}),
                }
                for a in action_states
            ],
            "batteryState": {"batteryCharge": 0.0, "charging": False},
            "operatingMode": "AUTOMATIC",
            "errors": [e.as_dict() for e in errors],
            "safetyState": {"eStop": "NONE", "fieldViolation": False},
            "maps": [m.as_dict() for m in maps],
        }
    )
    if pose_msg is not None:
        pos = agv_position(pose_msg, map_id, max_std_m=settings.localized_max_std_m)
        if pos is not None:
            msg["agvPosition"] = _map_id_setting(pos, settings)
    return msg


def connection_payload(
    state: str,
    *,
    header_id: int,
    settings: MqttSettings,
    ident: Vda5050Identity,
    now: float,
) -> dict[str, Any]:
    """``…/connection``: ONLINE | OFFLINE | CONNECTIONBROKEN (2.x spelling)."""
    return {**header(header_id, iso_utc_ms(now), settings, ident), "connectionState": state}


#: 2.x spelling of the last-will connection state.
CONNECTION_BROKEN = "CONNECTIONBROKEN"


def pose_payload(pose_msg: Mapping[str, Any]) -> bytes:
    """``roompose/{sensor}/pose``: the pose message as is (already NaN-free)."""
    return dumps(pose_msg)


def dumps(obj: Any) -> bytes:
    # allow_nan=False is the last line of defence: a NaN that slipped through is a bug we
    # want to see as an error rather than as invalid JSON on the wire.
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# --- instantActions ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class InitPosition:
    """An ``initPosition`` instant action: set the vehicle's pose (metres / radians)."""

    x: float
    y: float
    theta: float
    map_id: str | None = None
    last_node_id: str | None = None
    action_id: str = ""


@dataclass(slots=True)
class InstantActions:
    """What an ``instantActions`` message asked for."""

    init_positions: list[InitPosition] = field(default_factory=list)
    #: actions of other types (ignored by roompose)
    ignored: int = 0
    #: ``initPosition`` actions whose parameters were unusable (with the reason)
    rejected: list[tuple[str, str]] = field(default_factory=list)
    header_id: int | None = None


class MalformedMessage(ValueError):
    """The payload is not an instantActions message at all (not JSON, no actions list)."""


def _params(action: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    raw = action.get("actionParameters")
    if isinstance(raw, list):
        for p in raw:
            if isinstance(p, Mapping) and isinstance(p.get("key"), str):
                out[p["key"]] = p.get("value")
    # VDA 5050 1.x carried the pose as one object parameter ``pose``.
    pose = out.get("pose")
    if isinstance(pose, Mapping):
        for k, v in pose.items():
            out.setdefault(str(k), v)
    return out


def _init_position(action: Mapping[str, Any]) -> InitPosition:
    p = _params(action)
    vals: dict[str, float] = {}
    for k in ("x", "y", "theta"):
        if k not in p:
            raise ValueError(f"missing parameter {k!r}")
        v = _lenient_num(p[k])
        if v is None:
            raise ValueError(f"parameter {k!r} is not a finite number: {p[k]!r}")
        vals[k] = v
    if max(abs(vals["x"]), abs(vals["y"])) > 1e6:
        raise ValueError("position out of range")
    map_id = p.get("mapId")
    node = p.get("lastNodeId")
    return InitPosition(
        x=vals["x"],
        y=vals["y"],
        theta=wrap_pi(vals["theta"]),
        map_id=str(map_id) if map_id not in (None, "") else None,
        last_node_id=str(node) if node not in (None, "") else None,
        action_id=str(action.get("actionId", "")),
    )


def parse_instant_actions(payload: bytes | str) -> InstantActions:
    """Parse an ``instantActions`` message; raise :class:`MalformedMessage` if it is not one.

    Lenient where VDA 5050 senders differ in practice: numbers may be strings, header fields
    may be missing. Other action types are counted and ignored.
    """
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise MalformedMessage(f"not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise MalformedMessage("not a JSON object")
    actions = doc.get("actions")
    # Some senders use the 1.x name.
    if actions is None:
        actions = doc.get("instantActions")
    if not isinstance(actions, list):
        raise MalformedMessage("no 'actions' list")
    out = InstantActions()
    hid = doc.get("headerId")
    if isinstance(hid, int) and not isinstance(hid, bool):
        out.header_id = hid
    for a in actions:
        if not isinstance(a, Mapping):
            out.rejected.append(("", "action is not an object"))
            continue
        if a.get("actionType") != "initPosition":
            out.ignored += 1
            continue
        try:
            out.init_positions.append(_init_position(a))
        except ValueError as exc:
            out.rejected.append((str(a.get("actionId", "")), str(exc)))
    return out


__all__ = [
    "CONNECTION_BROKEN",
    "DEVIATION_SIGMAS",
    "STATUS_OFFLINE",
    "STATUS_ONLINE",
    "STATUS_STALE",
    "ActionState",
    "InitPosition",
    "InstantActions",
    "MalformedMessage",
    "SensorTopics",
    "agv_position",
    "connection_payload",
    "deviation_range",
    "dumps",
    "header",
    "iso_utc_ms",
    "parse_instant_actions",
    "pose_payload",
    "sensor_topics",
    "state_payload",
    "vda5050_base",
    "visualization_payload",
    "wrap_pi",
]
