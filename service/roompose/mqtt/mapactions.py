"""VDA 5050 map distribution in the bridge: ``downloadMap`` / ``enableMap`` / ``deleteMap``
run against a :class:`MapHandler` (the service's room store), each step reported as the spec's
sequence says.

- ``downloadMap``: INITIALIZING (connecting to the map server) → RUNNING (downloading) →
  FINISHED once the room is stored and listed in ``maps`` (DISABLED), or FAILED.
- ``enableMap`` / ``deleteMap``: FINISHED or FAILED (instant transitions, no intermediate state).
- A failure adds one ``errors`` entry (WARNING; ``DUPLICATE_MAP``, ``UNKNOWN_MAP_ID``,
  ``MAP_DOWNLOAD_FAILED``, ``MAP_IN_USE``, …) with the action id and map as references; map
  errors last until the next map action is accepted.

Map actions of one sensor run one after the other in arrival order (a download and the
enable that follows it in the same message must not race); an initPosition that names a
``mapId`` queues behind them, since it may name the map just downloaded.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Protocol

from roompose.errors import MapActionError, NotFound, RoomposeError
from roompose.mqtt.actions import MapAction
from roompose.mqtt.vda import VdaVehicle
from roompose.mqtt.vda_common import ActionState, MapEntry, VdaError

log = logging.getLogger("roompose.mqtt")


class MapHandler(Protocol):
    """What the bridge needs from the room store (implemented by the service)."""

    async def download_map(self, sensor: str, action: MapAction) -> None:
        """Fetch, validate and store ``action.ref``; raise :class:`MapActionError` on failure."""

    async def enable_map(self, sensor: str, map_id: str, map_version: str) -> None:
        """Activate ``map_id@map_version`` for the sensor (the atomic room switch)."""

    async def delete_map(self, sensor: str, map_id: str, map_version: str) -> None:
        """Delete that stored version; refuse the active one."""

    async def maps(self, sensor: str) -> list[MapEntry]:
        """The stored versions this sensor may use, the active one ENABLED."""


Notify = Callable[[VdaVehicle, ActionState], Awaitable[None]]


def _error_type(exc: BaseException) -> str:
    if isinstance(exc, MapActionError):
        return exc.error_type
    if isinstance(exc, NotFound):
        return "UNKNOWN_MAP_ID"
    return "MAP_ACTION_FAILED"


class MapActionRunner:
    def __init__(self, handler: MapHandler | None, notify: Notify) -> None:
        self.handler = handler
        self.notify = notify
        self.actions = 0
        self.failures = 0
        self._locks: dict[str, asyncio.Lock] = {}

    @property
    def enabled(self) -> bool:
        return self.handler is not None

    async def refresh(self, vehicle: VdaVehicle) -> None:
        if self.handler is None:
            return
        try:
            vehicle.maps = await self.handler.maps(vehicle.sensor)
        except Exception:  # the store being away must not stop the bridge
            log.exception("MQTT: could not list the maps of %s", vehicle.sensor)

    def lock(self, sensor: str) -> asyncio.Lock:
        """The sensor's FIFO of map actions (an initPosition naming a map queues here too)."""
        return self._locks.setdefault(sensor, asyncio.Lock())

    async def run(self, vehicle: VdaVehicle, action: MapAction) -> None:
        async with self.lock(vehicle.sensor):
            await self._run(vehicle, action)

    async def _step(self, vehicle: VdaVehicle, action: MapAction, status: str, text: str = "") -> None:
        await self.notify(vehicle, ActionState(action.action_id, status, text, action.action_type))

    async def _run(self, vehicle: VdaVehicle, action: MapAction) -> None:
        self.actions += 1
        vehicle.map_errors = []  # "until a new map related instantAction was accepted"
        log.info(
            "MQTT: %s %s for %s: %s", action.action_type, action.action_id or "?",
            vehicle.sensor, action.ref,
        )
        try:
            if self.handler is None:
                raise MapActionError("MAP_ACTION_FAILED", "map distribution is not available")
            if action.action_type == "downloadMap":
                await self._step(vehicle, action, "INITIALIZING")
                await self._step(vehicle, action, "RUNNING")
                await self.handler.download_map(vehicle.sensor, action)
            elif action.action_type == "enableMap":
                await self.handler.enable_map(vehicle.sensor, action.map_id, action.map_version)
            else:
                await self.handler.delete_map(vehicle.sensor, action.map_id, action.map_version)
        except Exception as exc:
            self.failures += 1
            reason = str(exc) if isinstance(exc, RoomposeError) else f"{type(exc).__name__}: {exc}"
            log.warning(
                "MQTT: %s %s for %s failed: %s", action.action_type, action.ref, vehicle.sensor, reason
            )
            vehicle.map_errors = [
                VdaError(
                    _error_type(exc),
                    "WARNING",
                    reason,
                    (
                        ("actionId", action.action_id),
                        ("mapId", action.map_id),
                        ("mapVersion", action.map_version),
                    ),
                )
            ]
            await self.refresh(vehicle)
            await self._step(vehicle, action, "FAILED", reason)
            return
        # the map list first, so the FINISHED state already shows the result
        await self.refresh(vehicle)
        await self._step(vehicle, action, "FINISHED")


__all__ = ["MapActionRunner", "MapHandler"]
