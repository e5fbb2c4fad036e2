"""VDA 5050 3.0 topics and payloads (pure), beside ``payloads`` (2.1).

Differences that matter here: topics ``{interface}/v3/…``; ``mobileRobotPosition`` with the
required ``localized``; visualization requires ``referenceStateHeaderId``; instant actions are
reported in ``instantActionStates`` (``actionResult``), ``actionStates`` is for orders;
``powerSupply`` / ``safetyState.activeEmergencyStop`` replace ``batteryState`` / ``eStop``;
the will is ``CONNECTION_BROKEN``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from roompose.mqtt import payloads as v2
from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.mqtt.integrity import DEFAULT_MAX_STD_M
from roompose.mqtt.payloads import SensorTopics, _stamp_of, iso_utc_ms
from roompose.mqtt.vda_common import ActionState, MapEntry, VdaError, position

MAJOR = "v3"
CONNECTION_BROKEN = "CONNECTION_BROKEN"
#: 3.0 calls ``initPosition`` this.
INIT_TYPE = "initializePosition"


def vda5050_base(settings: MqttSettings, ident: Vda5050Identity) -> str:
    return v2.vda5050_base(settings, ident, MAJOR)


def sensor_topics(settings: MqttSettings, sensor: str, ident: Vda5050Identity) -> SensorTopics:
    return v2.sensor_topics(settings, sensor, ident, MAJOR)


def map_id_of(ref: str) -> str:
    """``hall-a@3`` → ``hall-a`` (room ids never contain ``@``)."""
    return ref.split("@", 1)[0]


def header(
    header_id: int, timestamp: str, settings: MqttSettings, ident: Vda5050Identity
) -> dict[str, Any]:
    return {
        "headerId": int(header_id),
        "timestamp": timestamp,
        "version": settings.vda5050_v3_version,
        "manufacturer": ident.manufacturer,
        "serialNumber": ident.serial_number,
    }


def mobile_robot_position(
    pose_msg: Mapping[str, Any],
    map_id: str | None = None,
    *,
    max_std_m: float = DEFAULT_MAX_STD_M,
) -> dict[str, Any] | None:
    """``mobileRobotPosition``; None when the message has no finite pose."""
    p = position(pose_msg, map_id, max_std_m=max_std_m)
    if p is None:
        return None
    pos: dict[str, Any] = {
        "x": p.x,
        "y": p.y,
        "theta": p.theta,
        # 3.0 keeps the version apart (``maps[].mapVersion``): the room id alone
        "mapId": map_id_of(p.map_id),
        "localized": p.localized,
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
    reference_state_header_id: int = 0,
) -> dict[str, Any]:
    """The 3.0 ``…/visualization`` message for one pose message (header only without a pose)."""
    msg = header(header_id, _stamp_of(pose_msg, now), settings, ident)
    msg["referenceStateHeaderId"] = int(reference_state_header_id)
    pos = mobile_robot_position(pose_msg, map_id, max_std_m=settings.localized_max_std_m)
    if pos is not None:
        msg["mobileRobotPosition"] = pos
    return msg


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
    """A minimal 3.0 ``state`` (placeholders where roompose knows nothing, as in 2.1)."""
    msg = header(header_id, iso_utc_ms(now), settings, ident)
    msg.update(
        {
            "maps": [m.as_dict() for m in maps],
            "orderId": "",
            "orderUpdateId": 0,
            "lastNodeId": last_node_id,
            "lastNodeSequenceId": 0,
            "nodeStates": [],
            "edgeStates": [],
            "driving": False,
            "actionStates": [],
            "instantActionStates": [
                {
                    "actionId": a.action_id,
                    "actionType": INIT_TYPE if a.action_type == "initPosition" else a.action_type,
                    "actionStatus": a.status,
                    **({"actionResult": a.description} if a.description else {}),
                }
                for a in action_states
            ],
            "powerSupply": {"stateOfCharge": 0.0, "charging": False},
            "operatingMode": "AUTOMATIC",
            "errors": [e.as_dict() for e in errors],
            "safetyState": {"activeEmergencyStop": "NONE", "fieldViolation": False},
        }
    )
    if pose_msg is not None:
        pos = mobile_robot_position(pose_msg, map_id, max_std_m=settings.localized_max_std_m)
        if pos is not None:
            msg["mobileRobotPosition"] = pos
    return msg


def connection_payload(
    state: str,
    *,
    header_id: int,
    settings: MqttSettings,
    ident: Vda5050Identity,
    now: float,
) -> dict[str, Any]:
    """``…/connection``: ONLINE | OFFLINE | CONNECTION_BROKEN."""
    return {**header(header_id, iso_utc_ms(now), settings, ident), "connectionState": state}


__all__ = [
    "CONNECTION_BROKEN",
    "INIT_TYPE",
    "MAJOR",
    "connection_payload",
    "header",
    "map_id_of",
    "mobile_robot_position",
    "sensor_topics",
    "state_payload",
    "vda5050_base",
    "visualization_payload",
]
