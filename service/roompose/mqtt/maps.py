"""VDA 5050 map distribution on the room store: the MQTT bridge's ``MapHandler``.

A VDA 5050 map is a stored room version: ``mapId`` = room id, ``mapVersion`` = its version,
kept in the store as ``mapId@mapVersion``. ``downloadMap`` validates exactly as
``POST /api/v1/rooms`` does; ``enableMap`` is the same atomic switch as
``PUT /api/v1/sensors/{id}/room``; ``deleteMap`` refuses the version a sensor has active.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import TYPE_CHECKING

from roompose.core.roomjson import decode_room_json
from roompose.errors import Conflict, MapActionError, NotFound, RoomValidationError
from roompose.mqtt.actions import MapAction
from roompose.mqtt.vda_common import MapEntry
from roompose.runtime.mapfetch import fetch

if TYPE_CHECKING:
    from roompose.runtime.service import Service

log = logging.getLogger("roompose.maps")

DUPLICATE_MAP = "DUPLICATE_MAP"
UNKNOWN_MAP_ID = "UNKNOWN_MAP_ID"
INVALID_MAP = "INVALID_MAP"
MAP_IN_USE = "MAP_IN_USE"
#: ``maps[]`` lists at most this many stored versions.
MAX_MAPS = 1000
#: The version list is shared by every sensor's refresh within this many seconds (one query
#: per refresh round, not one per sensor); map actions invalidate it at once.
VERSIONS_TTL_S = 1.0


class MapDistribution:
    def __init__(self, service: Service) -> None:
        self.svc = service
        self._versions: tuple[float, list[tuple[str, int]]] | None = None

    async def _all_versions(self) -> list[tuple[str, int]]:
        now = time.monotonic()
        if self._versions is None or now - self._versions[0] > VERSIONS_TTL_S:
            self._versions = (now, await self.svc.store.all_room_versions(MAX_MAPS))
        return self._versions[1]

    def _active_ref(self, sensor: str) -> str | None:
        p = self.svc.pipeline(sensor)
        return p.room.ref if p.room is not None else None

    async def _exists(self, map_id: str, version: int) -> bool:
        try:
            await self.svc.store.get_room(map_id, version)
        except NotFound:
            return False
        return True

    async def download_map(self, sensor: str, action: MapAction) -> None:
        self.svc.pipeline(sensor)  # unknown sensor: NotFound
        mqtt = self.svc.settings.mqtt
        assert mqtt is not None
        version = int(action.map_version)
        # "shall reject the download of a map … already on the mobile robot": before fetching
        if await self._exists(action.map_id, version):
            raise MapActionError(DUPLICATE_MAP, f"map {action.ref} is stored already; delete it first")
        assert action.download_link is not None
        raw = await fetch(
            action.download_link,
            max_bytes=mqtt.map_download_max_bytes,
            timeout_s=mqtt.map_download_timeout_s,
            map_hash=action.map_hash,
        )
        try:
            # the same decoding (flood limits) and validation as POST /api/v1/rooms; decoded
            # off the event loop, a map may be megabytes
            doc = await asyncio.to_thread(decode_room_json, raw)
            stored = await self.svc.store.put_room_version(
                doc, room_id=action.map_id, version=version, source="vda5050"
            )
        except RoomValidationError as exc:
            raise MapActionError(INVALID_MAP, f"the map is not a room document: {exc}") from None
        except Conflict as exc:
            raise MapActionError(DUPLICATE_MAP, str(exc)) from None
        self._versions = None
        log.info("sensor %s: map %s downloaded (%d bytes)", sensor, stored.ref, len(raw))

    async def enable_map(self, sensor: str, map_id: str, map_version: str) -> None:
        try:
            await self.svc.activate_room(sensor, f"{map_id}@{int(map_version)}")
        except NotFound as exc:
            raise MapActionError(UNKNOWN_MAP_ID, str(exc)) from None

    async def delete_map(self, sensor: str, map_id: str, map_version: str) -> None:
        ref = f"{map_id}@{int(map_version)}"
        users = sorted(
            p.id for p in self.svc.pipelines.values() if p.room is not None and p.room.ref == ref
        )
        if users:
            raise MapActionError(MAP_IN_USE, f"map {ref} is active for sensor(s) {', '.join(users)}")
        try:
            await self.svc.store.delete_room_version(map_id, int(map_version))
        except NotFound as exc:
            raise MapActionError(UNKNOWN_MAP_ID, str(exc)) from None
        except Conflict as exc:
            raise MapActionError(MAP_IN_USE, str(exc)) from None
        finally:
            # after the store changed, so no refresh in between caches the old list
            self._versions = None

    async def maps(self, sensor: str) -> list[MapEntry]:
        """Every stored room version (any may be enabled for any sensor); the active one ENABLED."""
        active = self._active_ref(sensor) if sensor in self.svc.pipelines else None
        return [
            MapEntry(rid, str(ver), f"{rid}@{ver}" == active)
            for rid, ver in await self._all_versions()
        ]


__all__ = ["MapDistribution"]
