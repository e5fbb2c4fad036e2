"""One instance's part in a cluster: wires ownership and pose sharing to the service.

The service calls :meth:`ClusterNode.start` instead of starting the sensor sessions itself;
from then on the sessions run exactly while this instance holds their leases.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from roompose.cluster.config import ClusterSettings
from roompose.cluster.leases import LeaseStore
from roompose.cluster.ownership import Ownership
from roompose.cluster.poseshare import PoseShare, age_s
from roompose.errors import NotFound
from roompose.poses import PoseMessage
from roompose.runtime.pipeline import RESUME_SIGMA_THETA, RESUME_SIGMA_XY, ActiveRoom
from roompose.runtime.sensor import SensorClient
from roompose.runtime.service import sensor_config

if TYPE_CHECKING:
    from roompose.runtime.pipeline import SensorPipeline
    from roompose.runtime.service import Service

log = logging.getLogger("roompose.cluster")


class ClusterNode:
    def __init__(self, service: Service, cfg: ClusterSettings, advertise_url: str) -> None:
        self.service = service
        self.cfg = cfg
        self.me = cfg.instance_id
        self.url = advertise_url
        self.leases = LeaseStore(service.store.engine, self.me, advertise_url,
                                 lease_s=cfg.lease_s, margin_s=cfg.fence_margin_s)
        self.ownership = Ownership(self.leases, list(service.pipelines), self,
                                   every_s=cfg.renew_every_s)
        self.share = PoseShare(service.settings.database.url, self.me, self._adopt)
        self._sessions: dict[str, asyncio.Task[None]] = {}
        self._tasks: list[asyncio.Task[Any]] = []
        self._tg: asyncio.TaskGroup | None = None
        self.sessions_started = 0

    async def start(self, tg: asyncio.TaskGroup) -> None:
        self._tg = tg
        await self.leases.create()
        self._tasks.append(tg.create_task(self.ownership.run(), name="cluster:ownership"))
        self._tasks.append(tg.create_task(self.share.run(), name="cluster:poses"))
        self._tasks.append(tg.create_task(self._forward_own(), name="cluster:forward"))

    async def stop(self) -> None:
        """Stop sessions, release leases at once (the next owner needs not wait them out)."""
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.ownership.leave(), 5)

    # --- the service hook -----------------------------------------------------------------

    async def start_session(self, sensor: str, fence: int) -> None:
        """Returns at once: loading the room into a worker can take seconds under load, and
        the lease loop must keep renewing meanwhile."""
        p = self.service.pipelines[sensor]
        p.owner = self.me
        assert self._tg is not None
        self._sessions[sensor] = self._tg.create_task(self._session(p), name=f"sensor:{sensor}")
        self.sessions_started += 1

    async def _session(self, p: SensorPipeline) -> None:
        try:
            await self._resume(p)
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("sensor %s: could not resume from the stored state", p.id)
        c = p.cfg
        # The same session settings as a single instance (its timeouts, remission).
        p.source = SensorClient(sensor_config(c), p.on_frame, may_send=self.ownership.fence(p.id))
        await p.run_source()

    async def stop_session(self, sensor: str) -> None:
        """Stop the session, then let the outputs say the sensor is gone from here (the
        caller releases the lease after this returns)."""
        task = self._sessions.pop(sensor, None)
        p = self.service.pipelines[sensor]
        if p.owner == self.me:
            p.owner = None
        if task is None:
            return
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await asyncio.wait_for(task, 3)
        await self.service.released(sensor)

    def owners_seen(self, owners: Mapping[str, str]) -> None:
        for sid, p in self.service.pipelines.items():
            p.owner = self.me if self.ownership.owns(sid) else owners.get(sid)

    # --- resume and sharing ---------------------------------------------------------------

    async def _resume(self, p: SensorPipeline) -> None:
        """The room active in the database and the freshest pose known (shared or saved)."""
        store = self.service.store
        rec = await store.sensor_record(p.id)
        room = p.room
        if rec is not None and rec.room_id is not None:
            try:
                info, doc = await store.get_room(rec.room_id, rec.room_version)
            except NotFound:
                info = None
            if info is not None and (room is None or room.ref != info.ref):
                room = ActiveRoom(info.id, info.version, info.checksum, doc)
        if room is None:
            return
        best: tuple[float, tuple[float, float, float]] | None = None
        if rec is not None and rec.pose is not None and rec.pose_room == room.ref:
            best = (rec.pose_stamp.timestamp() if rec.pose_stamp else 0.0, rec.pose)
        shared = p.last_good
        pose = None if shared is None else shared.position()
        if shared is not None and pose is not None and shared.room_id == room.ref:
            now = time.time()
            stamp = now - age_s(shared, now)
            if best is None or stamp > best[0]:
                best = (stamp, pose)
        initial = None if best is None else (*best[1], RESUME_SIGMA_XY, RESUME_SIGMA_THETA)
        if room is p.room and initial is not None:
            # The room is loaded already (every instance loads every sensor's room at start):
            # only the prior changes, which spares a room load in the worker on failover.
            await p.set_initial_pose(*initial)
        else:
            await p.set_room(room, initial=initial)
        if best is not None:
            p.resumed_from = best[1]

    def _adopt(self, owner: str, msg: PoseMessage, age_s: float) -> None:
        p = self.service.pipelines.get(msg.sensor)
        if p is None or self.ownership.owns(p.id):
            return
        p.owner = owner
        p.adopt_remote(msg, age_s)

    async def _forward_own(self) -> None:
        with self.service.bus.subscribe() as sub:
            async for msg in sub:
                if self.ownership.owns(msg.sensor):
                    self.share.offer(msg)

    # --- views ----------------------------------------------------------------------------

    def owner_of(self, sensor: str) -> str | None:
        return self.ownership.owner_of(sensor)

    def status(self) -> dict[str, Any]:
        o = self.ownership
        return {
            "instance": self.me,
            "url": self.url,
            "live": [i.id for i in o.live],
            "owned": sorted(o.held),
            "lease_rounds": o.ticks,
            "lease_failures": o.failures,
            "last_error": o.last_error,
            "poses_shared": self.share.sent,
            "poses_received": self.share.received,
            "sharing_connected": self.share.connected,
        }
