"""Per-vehicle VDA 5050 bookkeeping for the bridge, for either version (pure, no I/O).

One :class:`VdaVehicle` per sensor holds what ``state`` reports beyond the pose — the instant
action states, ``lastNodeId``, the map list, the map errors and the localization-error latch —
and builds that sensor's messages with the payload module of its version.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

from roompose.mqtt import payloads as P
from roompose.mqtt import payloads_v3 as P3
from roompose.mqtt.config import MqttSettings, Vda5050Identity
from roompose.mqtt.integrity import LocalizationErrorLatch
from roompose.mqtt.vda_common import LOCALIZATION_ERROR, ActionState, MapEntry, VdaError

#: Instant action states kept per sensor for ``state``.
MAX_ACTION_STATES = 16


def sensor_topics(settings: MqttSettings, sensor: str, ident: Vda5050Identity) -> P.SensorTopics:
    if ident.version == "3.0":
        return P3.sensor_topics(settings, sensor, ident)
    return P.sensor_topics(settings, sensor, ident)


class VdaVehicle:
    def __init__(self, settings: MqttSettings, sensor: str, ident: Vda5050Identity) -> None:
        self.settings = settings
        self.sensor = sensor
        self.ident = ident
        self.v3 = ident.version == "3.0"
        self.topics = sensor_topics(settings, sensor, ident)
        self.action_states: deque[ActionState] = deque(maxlen=MAX_ACTION_STATES)
        self.last_node = ""
        self.maps: list[MapEntry] = []
        #: map errors last until the next map action is accepted (the spec's report duration)
        self.map_errors: list[VdaError] = []
        self.latch = LocalizationErrorLatch()
        self.last_pose: dict[str, Any] | None = None

    @property
    def init_type(self) -> str:
        return P3.INIT_TYPE if self.v3 else "initPosition"

    @property
    def connection_broken(self) -> str:
        return P3.CONNECTION_BROKEN if self.v3 else P.CONNECTION_BROKEN

    def note_pose(self, msg: dict[str, Any]) -> bool:
        """Remember the pose; True when the localization error came or went."""
        self.last_pose = msg
        before = self.latch.active
        return self.latch.update(msg, self.settings.localized_max_std_m) != before

    def errors(self) -> list[VdaError]:
        return [*([LOCALIZATION_ERROR] if self.latch.active else []), *self.map_errors]

    def record(self, st: ActionState) -> None:
        """Add or update (same action id) an action state."""
        for i, old in enumerate(self.action_states):
            if st.action_id and old.action_id == st.action_id:
                self.action_states[i] = st
                return
        self.action_states.append(st)

    def clear_finished(self) -> None:
        """``clearInstantActions``: drop the FINISHED and FAILED instant action states."""
        keep = [a for a in self.action_states if a.status not in ("FINISHED", "FAILED")]
        self.action_states.clear()
        self.action_states.extend(keep)

    def visualization(self, msg: Mapping[str, Any], *, now: float, map_id: str | None) -> dict[str, Any]:
        if self.v3:
            return P3.visualization_payload(
                msg, header_id=0, settings=self.settings, ident=self.ident, now=now, map_id=map_id
            )
        return P.visualization_payload(
            msg, header_id=0, settings=self.settings, ident=self.ident, now=now, map_id=map_id
        )

    def state(self, *, now: float, map_id: str | None) -> dict[str, Any]:
        build = P3.state_payload if self.v3 else P.state_payload
        return build(
            self.last_pose,
            header_id=0,
            settings=self.settings,
            ident=self.ident,
            now=now,
            action_states=list(self.action_states),
            last_node_id=self.last_node,
            map_id=map_id,
            maps=self.maps,
            errors=self.errors(),
        )

    def connection(self, state: str, *, header_id: int, now: float) -> dict[str, Any]:
        build = P3.connection_payload if self.v3 else P.connection_payload
        return build(state, header_id=header_id, settings=self.settings, ident=self.ident, now=now)


__all__ = ["MAX_ACTION_STATES", "VdaVehicle", "sensor_topics"]
