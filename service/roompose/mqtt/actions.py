"""``instantActions`` of both VDA 5050 versions, parsed into typed requests (pure).

Understood: ``initPosition`` (2.x) / ``initializePosition`` (3.0) — both names in both
versions, since fleet managers in transition mix them — the map distribution actions
``downloadMap``, ``enableMap``, ``deleteMap``, and the state actions ``stateRequest`` and
``clearInstantActions`` (acted upon only where roompose publishes ``state``). Other action
types are counted and ignored.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from roompose.mqtt.payloads import InitPosition, MalformedMessage, _init_position, _params

INIT_TYPES = frozenset({"initPosition", "initializePosition"})
MAP_TYPES = frozenset({"downloadMap", "enableMap", "deleteMap"})
MapActionType = Literal["downloadMap", "enableMap", "deleteMap"]
STATE_TYPES = frozenset({"stateRequest", "clearInstantActions"})
StateActionType = Literal["stateRequest", "clearInstantActions"]

#: A map id becomes a room id and a topic-free reference ``mapId@mapVersion``.
_MAP_ID = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")
#: Room store versions are positive integers.
_MAP_VERSION = re.compile(r"^[1-9][0-9]{0,8}$")


@dataclass(frozen=True, slots=True)
class MapAction:
    """A ``downloadMap`` / ``enableMap`` / ``deleteMap`` request."""

    action_type: MapActionType
    action_id: str
    map_id: str
    map_version: str
    download_link: str | None = None
    map_hash: str | None = None

    @property
    def ref(self) -> str:
        """The room store reference ``mapId@mapVersion``."""
        return f"{self.map_id}@{self.map_version}"


@dataclass(frozen=True, slots=True)
class Rejected:
    """An understood action whose parameters are unusable (reported FAILED)."""

    action_id: str
    action_type: str
    reason: str


@dataclass(frozen=True, slots=True)
class StateAction:
    """``stateRequest`` (send a state now) / ``clearInstantActions`` (drop finished ones)."""

    action_type: StateActionType
    action_id: str


Action = InitPosition | MapAction | StateAction | Rejected


@dataclass(slots=True)
class ParsedActions:
    #: in message order, so actions run in the order the fleet manager sent them
    actions: list[Action] = field(default_factory=list)
    ignored: int = 0
    header_id: int | None = None


def _map_action(action: Mapping[str, Any], kind: MapActionType) -> MapAction:
    p = _params(action)
    map_id, version = p.get("mapId"), p.get("mapVersion")
    if isinstance(version, int) and not isinstance(version, bool):
        version = str(version)  # lenient: a number where the spec says string
    if not isinstance(map_id, str) or not _MAP_ID.match(map_id):
        raise ValueError(f"mapId must be 1-128 of letters, digits, '_', '.', '-': {map_id!r}")
    if not isinstance(version, str) or not _MAP_VERSION.match(version.strip()):
        raise ValueError(
            f"mapVersion must be a positive integer (room store versions): {version!r}"
        )
    link = p.get("mapDownloadLink")
    digest = p.get("mapHash")
    if kind == "downloadMap" and (not isinstance(link, str) or not link):
        raise ValueError("missing parameter 'mapDownloadLink'")
    if digest is not None and not isinstance(digest, str):
        raise ValueError("mapHash must be a string")
    return MapAction(
        action_type=kind,
        action_id=str(action.get("actionId", "")),
        map_id=map_id,
        map_version=str(int(version)),
        download_link=link if kind == "downloadMap" else None,
        map_hash=digest or None,
    )


def parse_actions(payload: bytes | str) -> ParsedActions:
    """Parse an ``instantActions`` message; :class:`MalformedMessage` if it is not one."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise MalformedMessage(f"not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise MalformedMessage("not a JSON object")
    actions = doc.get("actions")
    if actions is None:
        actions = doc.get("instantActions")  # the 1.x name
    if not isinstance(actions, list):
        raise MalformedMessage("no 'actions' list")
    out = ParsedActions()
    hid = doc.get("headerId")
    if isinstance(hid, int) and not isinstance(hid, bool):
        out.header_id = hid
    for a in actions:
        if not isinstance(a, Mapping):
            out.actions.append(Rejected("", "", "action is not an object"))
            continue
        kind = a.get("actionType")
        aid = str(a.get("actionId", ""))
        try:
            if kind in INIT_TYPES:
                out.actions.append(_init_position(a))
            elif kind in MAP_TYPES:
                out.actions.append(_map_action(a, kind))
            elif kind in STATE_TYPES:
                out.actions.append(StateAction(kind, aid))
            else:
                out.ignored += 1
        except ValueError as exc:
            out.actions.append(Rejected(aid, str(kind), str(exc)))
    return out


__all__ = [
    "INIT_TYPES",
    "MAP_TYPES",
    "STATE_TYPES",
    "Action",
    "MapAction",
    "ParsedActions",
    "Rejected",
    "StateAction",
    "parse_actions",
]
