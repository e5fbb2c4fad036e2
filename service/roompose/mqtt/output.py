"""The MQTT output: the bridge wired to the service's control port and pose bus.

``roompose serve`` composes it when ``mqtt:`` is configured (``Service.add_adapter`` plus one
task in its TaskGroup); the runtime knows it only as a :class:`~roompose.runtime.ports.Output`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from roompose.errors import InputError
from roompose.mqtt.bridge import MqttBridge
from roompose.mqtt.config import MqttSettings
from roompose.mqtt.maps import MapDistribution
from roompose.mqtt.payloads import InitPosition
from roompose.runtime.ports import OutputStatus
from roompose.store import split_room_ref

if TYPE_CHECKING:
    from roompose.runtime.service import Service

#: The bridge counters exported as ``roompose_mqtt_{key}`` Prometheus counters.
METRIC_COUNTERS = ("published", "dropped", "reconnects", "publish_errors")


class MqttOutput:
    """VDA 5050 (2.1 / 3.0) and ``roompose/…`` topics for every sensor of the service."""

    name = "mqtt"

    def __init__(self, settings: MqttSettings, service: Service) -> None:
        self.settings = settings
        self.svc = service
        self.bridge = MqttBridge(
            settings,
            service.bus,
            {p.id: p.cfg.vda5050 for p in service.pipelines.values()},
            on_init_position=self.init_position,
            room_id_for=service.active_room,
            on_odometry=service.feed_odometry,
            maps=MapDistribution(service),
            sensor_health=service.sensor_health,
            # Several instances: each speaks only for the sensors it polls.
            owns=service.owns if service.settings.cluster is not None else None,
        )
        service.on_release(self.bridge.release)

    async def start(self) -> None:
        """Nothing to prepare: the bridge connects (and reconnects) inside :meth:`run`."""

    async def run(self) -> None:
        await self.bridge.run()

    def status(self) -> OutputStatus:
        st = self.bridge.status()
        return OutputStatus(
            connected=bool(st.get("connected")),
            last_error=st.get("last_error"),
            counters={k: float(st.get(k, 0) or 0) for k in METRIC_COUNTERS},
            detail=st,
        )

    async def init_position(self, sensor: str, init: InitPosition) -> None:
        """An ``initPosition`` action: switch to its ``mapId`` when another, then seed the pose."""
        x, y, theta = float(init.x), float(init.y), float(init.theta)
        # The limits of POST /sensors/{id}/initial-pose: MQTT is not a way around them.
        if not all(math.isfinite(v) for v in (x, y, theta)) or max(abs(x), abs(y)) > 1000:
            raise InputError("initPosition x and y must be finite and within ±1000 m")
        if abs(theta) > 100:
            raise InputError("initPosition theta must be within ±100 rad")
        map_id = init.map_id
        if map_id:
            p = self.svc.pipelines.get(sensor)
            if p is not None and (p.room is None or map_id not in (p.room.ref, p.room.room_id)):
                if self.settings.init_position_rooms == "configured":
                    allowed = p.cfg.room
                    if not allowed or str(map_id) not in (allowed, split_room_ref(allowed)[0]):
                        raise InputError(
                            f"initPosition may not switch {sensor} to {map_id!r}: "
                            "mqtt.init_position_rooms is 'configured' "
                            f"(its configured room is {allowed or 'none'})"
                        )
                await self.svc.activate_room(sensor, str(map_id))
        await self.svc.set_initial_pose(sensor, x, y, theta)
